// kamen's fragment shader for surfaces lit per vertex (skinned.vert's VERTEX_LIGHTING): the
// base colour, times its texture, times the diffuse light, plus the specular light and the
// emission, then the tone and colour mapping three-d's physical material ends with (ACES and
// sRGB, as surface.rs builds them into that shader; "none" when three-d asks for it). The
// surface.rs text before it defines USE_ALBEDO_TEXTURE and ALPHACUT as three-d's does,
// TWO_SIDED for double-sided surfaces (lit from both sides, see skinned.vert), and srgb_curve.
uniform vec4 albedo;
uniform vec4 emissive;
#ifdef USE_ALBEDO_TEXTURE
uniform sampler2D albedoTexture;
uniform mat3 albedoTexTransform;
#endif
#ifdef ALPHACUT
uniform float acut;
#endif
uniform uint toneMappingType;
uniform uint ColorMappingType;

in vec2 uvs;
in vec3 frontDiffuse;
in vec3 frontSpecular;
#ifdef TWO_SIDED
in vec3 backDiffuse;
in vec3 backSpecular;
#else
// Single-sided: only front faces are drawn.
#define backDiffuse frontDiffuse
#define backSpecular frontSpecular
#endif

layout (location = 0) out vec4 outColor;

void main() {
    vec4 surface_color = albedo;
#ifdef USE_ALBEDO_TEXTURE
    vec4 c = texture(albedoTexture, (albedoTexTransform * vec3(uvs, 1.0)).xy);
#ifdef ALPHACUT
    if (c.a < acut) discard;
#endif
    surface_color *= c;
#endif
    vec3 color = emissive.rgb + surface_color.rgb * (gl_FrontFacing ? frontDiffuse : backDiffuse)
        + (gl_FrontFacing ? frontSpecular : backSpecular);
    if (toneMappingType != 0u) {
        color = clamp(color * (2.51 * color + .03) / (color * (2.43 * color + .59) + .14), 0.0, 1.0);
    }
    if (ColorMappingType != 0u) {
        color = mix(color * 12.92, srgb_curve(color), step(vec3(0.0031308), color));
    }
    outColor = vec4(color, surface_color.a);
}
