// MToon, as three-vrm 3.5's mtoon.frag computes it (three.js r171 lighting, no shadows), in
// world space: UV animation, lit and shade colours and textures, toon shading with shift and
// toony, normal map (tangent frame from derivatives), rim (parametric, lighting mix, multiply
// texture), MatCap, emission, the outline pass's colour; linear light, sRGB out (srgb.glsl's
// curve, prepended by mtoon.rs).
// Textures are sampled in glTF's UV convention (v down, no flip); colour textures are sRGB
// textures decoded by the GPU before filtering, as three.js's are.

uniform vec3 litFactor;
uniform float opacity;
uniform float alphaCutoff;
uniform vec3 shadeColorFactor;
uniform float shadingShiftFactor;
uniform float shadingToonyFactor;
uniform float shadingShiftTextureScale;
uniform vec3 parametricRimColorFactor;
uniform float rimLightingMixFactor;
uniform float parametricRimFresnelPowerFactor;
uniform float parametricRimLiftFactor;
uniform vec3 matcapFactor;
uniform vec3 emissive;
uniform vec3 outlineColorFactor;
uniform float outlineLightingMixFactor;
uniform float normalScale;
uniform float uvAnimationScrollXOffset;
uniform float uvAnimationScrollYOffset;
uniform float uvAnimationRotationPhase;

uniform mat3 mapUvTransform;
uniform mat3 shadeMultiplyTextureUvTransform;
uniform mat3 shadingShiftTextureUvTransform;
uniform mat3 matcapTextureUvTransform;
uniform mat3 rimMultiplyTextureUvTransform;
uniform mat3 normalMapUvTransform;
uniform mat3 emissiveMapUvTransform;
uniform mat3 uvAnimationMaskTextureUvTransform;

#ifdef USE_MAP
uniform sampler2D map;
#endif
#ifdef USE_SHADEMULTIPLYTEXTURE
uniform sampler2D shadeMultiplyTexture;
#endif
#ifdef USE_SHADINGSHIFTTEXTURE
uniform sampler2D shadingShiftTexture;
#endif
#ifdef USE_MATCAPTEXTURE
uniform sampler2D matcapTexture;
#endif
#ifdef USE_RIMMULTIPLYTEXTURE
uniform sampler2D rimMultiplyTexture;
#endif
#ifdef USE_NORMALMAP
uniform sampler2D normalMap;
#endif
#ifdef USE_EMISSIVEMAP
uniform sampler2D emissiveMap;
#endif
#ifdef USE_UVANIMATIONMASKTEXTURE
uniform sampler2D uvAnimationMaskTexture;
#endif

// Lights, linear colour × intensity; directions point towards the light (world space).
#define MAX_DIRECTIONAL_LIGHTS 4
uniform vec3 ambientLightColor;
uniform int directionalLightCount;
uniform vec3 directionalLightDirections[MAX_DIRECTIONAL_LIGHTS];
uniform vec3 directionalLightColors[MAX_DIRECTIONAL_LIGHTS];

uniform vec3 cameraPosition;
uniform mat4 viewMatrix;

in vec3 pos;
in vec3 nor;
in vec2 uvs;

layout (location = 0) out vec4 outColor;

const float PI = 3.141592653589793;
const float RECIPROCAL_PI = 0.3183098861837907;

float linearstep(float a, float b, float t) {
    return clamp((t - a) / (b - a), 0.0, 1.0);
}

vec3 transformed(mat3 m, vec2 uv) {
    return m * vec3(uv, 1.0);
}

// three.js's getTangentFrame: the tangent frame from screen-space derivatives.
mat3 tangentFrame(vec3 eyePos, vec3 surfNorm, vec2 uv) {
    vec3 q0 = dFdx(eyePos);
    vec3 q1 = dFdy(eyePos);
    vec2 st0 = dFdx(uv);
    vec2 st1 = dFdy(uv);
    vec3 N = surfNorm;
    vec3 q1perp = cross(q1, N);
    vec3 q0perp = cross(N, q0);
    vec3 T = q1perp * st0.x + q0perp * st1.x;
    vec3 B = q1perp * st0.y + q0perp * st1.y;
    float det = max(dot(T, T), dot(B, B));
    float scale = (det == 0.0) ? 0.0 : inversesqrt(det);
    return mat3(T * scale, B * scale, N);
}

vec3 srgbEncode(vec3 c) {
    return mix(srgb_curve(c), c * 12.92, vec3(lessThanEqual(c, vec3(0.0031308))));
}

void main() {
    // The skinned geometry's texture coordinates are three-d's (v up): back to glTF's.
    vec2 uv = vec2(uvs.x, 1.0 - uvs.y);

    float uvAnimMask = 1.0;
#ifdef USE_UVANIMATIONMASKTEXTURE
    uvAnimMask = texture(uvAnimationMaskTexture, transformed(uvAnimationMaskTextureUvTransform, uv).xy).b;
#endif
    float uvRotCos = cos(uvAnimationRotationPhase * uvAnimMask);
    float uvRotSin = sin(uvAnimationRotationPhase * uvAnimMask);
    uv = mat2(uvRotCos, -uvRotSin, uvRotSin, uvRotCos) * (uv - 0.5) + 0.5;
    uv = uv + vec2(uvAnimationScrollXOffset, uvAnimationScrollYOffset) * uvAnimMask;

    vec4 diffuseColor = vec4(litFactor, opacity);
#ifdef USE_MAP
    diffuseColor *= texture(map, transformed(mapUvTransform, uv).xy);
#endif
#ifdef ALPHA_CUTOFF
    if (diffuseColor.a < alphaCutoff) discard;
#endif

    float faceDirection = gl_FrontFacing ? 1.0 : -1.0;
    vec3 normal = normalize(nor);
#ifdef DOUBLE_SIDED
    normal *= faceDirection;
#endif
#ifdef USE_NORMALMAP
    vec2 normalMapUv = transformed(normalMapUvTransform, uv).xy;
    mat3 tbn = tangentFrame(pos, normal, normalMapUv);
#ifdef DOUBLE_SIDED
    tbn[0] *= faceDirection;
    tbn[1] *= faceDirection;
#endif
#endif
#ifdef OUTLINE
    normal *= -1.0;
#endif
#ifdef USE_NORMALMAP
    vec3 mapN = texture(normalMap, normalMapUv).xyz * 2.0 - 1.0;
    mapN.xy *= normalScale;
    normal = normalize(tbn * mapN);
#endif

    vec3 totalEmissiveRadiance = emissive;
#ifdef USE_EMISSIVEMAP
    totalEmissiveRadiance *= texture(emissiveMap, transformed(emissiveMapUvTransform, uv).xy).rgb;
#endif

    vec3 shadeColor = shadeColorFactor;
#ifdef USE_SHADEMULTIPLYTEXTURE
    shadeColor *= texture(shadeMultiplyTexture, transformed(shadeMultiplyTextureUvTransform, uv).xy).rgb;
#endif
    float shadingShift = shadingShiftFactor;
#ifdef USE_SHADINGSHIFTTEXTURE
    shadingShift += texture(shadingShiftTexture, transformed(shadingShiftTextureUvTransform, uv).xy).r * shadingShiftTextureScale;
#endif

    vec3 directDiffuse = vec3(0.0);
    vec3 directSpecular = vec3(0.0);
    for (int i = 0; i < MAX_DIRECTIONAL_LIGHTS; i++) {
        if (i >= directionalLightCount) break;
        vec3 lightColor = directionalLightColors[i];
        float dotNL = clamp(dot(normal, directionalLightDirections[i]), -1.0, 1.0);
        // Used for the rim's lighting mix, not as a specular.
        directSpecular += lightColor;
        float shading = linearstep(-1.0 + shadingToonyFactor, 1.0 - shadingToonyFactor, dotNL + shadingShift);
        directDiffuse += lightColor * RECIPROCAL_PI * mix(shadeColor, diffuseColor.rgb, shading);
    }
    vec3 indirectDiffuse = ambientLightColor * RECIPROCAL_PI * diffuseColor.rgb;
    directSpecular += ambientLightColor;

    vec3 col = directDiffuse + indirectDiffuse;

    vec3 viewDir = normalize(cameraPosition - pos);
    directSpecular /= PI;
    vec3 rimMix = mix(vec3(1.0), directSpecular, rimLightingMixFactor);
    vec3 rim = parametricRimColorFactor
        * pow(clamp(1.0 - dot(viewDir, normal) + parametricRimLiftFactor, 0.0, 1.0), parametricRimFresnelPowerFactor);
#ifdef USE_MATCAPTEXTURE
    {
        // In view space, as three-vrm: the sphere map's axes follow the view direction.
        vec3 v = normalize(mat3(viewMatrix) * viewDir);
        vec3 n = normalize(mat3(viewMatrix) * normal);
        vec3 x = normalize(vec3(v.z, 0.0, -v.x));
        vec3 y = cross(v, x);
        vec2 sphereUv = 0.5 + 0.5 * vec2(dot(x, n), -dot(y, n));
        sphereUv = transformed(matcapTextureUvTransform, sphereUv).xy;
        rim += matcapFactor * texture(matcapTexture, sphereUv).rgb;
    }
#endif
#ifdef USE_RIMMULTIPLYTEXTURE
    rim *= texture(rimMultiplyTexture, transformed(rimMultiplyTextureUvTransform, uv).xy).rgb;
#endif
    col += rimMix * rim;
    col += totalEmissiveRadiance;

#ifdef OUTLINE
    col = outlineColorFactor * mix(vec3(1.0), col, outlineLightingMixFactor);
#endif
#ifdef OPAQUE
    diffuseColor.a = 1.0;
#endif
    outColor = vec4(srgbEncode(col), diffuseColor.a);
}
