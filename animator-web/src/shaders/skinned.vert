// kamen's avatar vertex shader: linear blend skinning of the joint slots the primitive weighs,
// with joint matrices read from a float texture (3 texels per joint, jointsPerRow joints per
// row), over CPU-morphed positions and normals.
// Outputs what three-d's materials read (pos, nor, uvs, col; col is white, and surface.rs
// builds it into their shaders as a constant). Attribute locations are fixed (gl.rs), so each
// of a primitive's vertex arrays serves every program.
uniform mat4 viewProjection;

layout(location = 0) in vec3 position;
layout(location = 1) in vec3 normal;
layout(location = 2) in vec2 uv_coordinates;

#ifndef USE_SKIN
uniform mat4 modelMatrix;
uniform mat3 normalMatrix;
#else
layout(location = 3) in vec4 joint_indices;
layout(location = 4) in vec4 joint_weights;
uniform sampler2D jointTexture;
uniform int jointsPerRow;

// A joint's matrix from the first three of its rows (joints.rs: the fourth is 0 0 0 1).
mat4 jointMatrix(float index) {
    int joint = int(index + 0.5);
    ivec2 at = ivec2((joint % jointsPerRow) * 3, joint / jointsPerRow);
    return transpose(mat4(
        texelFetch(jointTexture, at, 0),
        texelFetch(jointTexture, at + ivec2(1, 0), 0),
        texelFetch(jointTexture, at + ivec2(2, 0), 0),
        vec4(0.0, 0.0, 0.0, 1.0)));
}
#endif

#ifdef OUTLINE
// MToon's outline (an inverted hull): the vertex pushed out along its skinned normal, by a
// width in world units (mode 1) or a fraction of the screen's height (mode 2), scaled by the
// green channel of a width texture when there is one — as three-vrm's mtoon.vert does.
uniform mat4 viewMatrix;
uniform mat4 projectionMatrix;
uniform float outlineWidthFactor;
uniform int outlineWidthMode;
uniform int outlineWidthTextured;
uniform sampler2D outlineWidthMultiplyTexture;
uniform mat3 outlineWidthMultiplyTextureUvTransform;
#endif

out vec3 pos;
out vec3 nor;
out vec2 uvs;
out vec4 col;
flat out int instance_id;

#ifdef VERTEX_LIGHTING
// Lit per vertex, for a primitive drawn so small that a pixel's light differs little from its
// triangle's corners' (gpu.rs): three-d 0.19's physical lighting, Cook-Torrance with GGX,
// Smith-Schlick and Schlick's Fresnel, under the page's lights (ambient, then two directional),
// for a non-metal (kamen's materials are), split into what the surface colour multiplies and
// what it does not, for the normal and, with TWO_SIDED, its opposite (the back faces of
// double-sided surfaces); vertex_lit.frag takes in the colour. Same uniforms as three-d's.
#define PI 3.1415926
uniform vec3 cameraPosition;
uniform float roughness;
uniform vec3 ambientColor;
uniform vec3 color1;
uniform vec3 direction1;
uniform vec3 color2;
uniform vec3 direction2;
out vec3 frontDiffuse;
out vec3 frontSpecular;
#ifdef TWO_SIDED
out vec3 backDiffuse;
out vec3 backSpecular;
#endif

float pow5(float x) { float x2 = x * x; return x2 * x2 * x; }

// One directional light towards L (three-d's calculate_light with F0 = 0.04).
void addLight(vec3 light, vec3 L, vec3 V, vec3 N, inout vec3 diffuse, inout vec3 specular) {
    float NdL = max(0.001, dot(N, L));
    float NdV = max(0.001, dot(N, V));
    vec3 H = normalize(L + V);
    float NdH = max(0.001, dot(N, H));
    float HdV = max(0.001, dot(H, V));
    vec3 F0 = vec3(0.04);
    vec3 F = F0 + (max(vec3(1.0 - roughness), F0) - F0) * pow5(clamp(1.0 - HdV, 0.0, 1.0));
    float alpha = roughness * roughness;
    float alpha2 = alpha * alpha;
    float d = (NdH * alpha2 - NdH) * NdH + 1.0;
    float D = alpha2 / (PI * d * d);
    float k = 0.125 * (alpha + 1.0) * (alpha + 1.0);
    float G = NdV * NdL / ((NdV * (1.0 - k) + k) * (NdL * (1.0 - k) + k));
    diffuse += (1.0 - F) / PI * light * NdL;
    specular += F * G * D / (4.0 * NdV * NdL) * light * NdL;
}

void lightVertex(vec3 position, vec3 normal) {
    vec3 V = normalize(cameraPosition - position);
    vec3 N = normalize(normal);
    frontDiffuse = ambientColor;
    frontSpecular = vec3(0.0);
    addLight(color1, -direction1, V, N, frontDiffuse, frontSpecular);
    addLight(color2, -direction2, V, N, frontDiffuse, frontSpecular);
#ifdef TWO_SIDED
    backDiffuse = ambientColor;
    backSpecular = vec3(0.0);
    addLight(color1, -direction1, V, -N, backDiffuse, backSpecular);
    addLight(color2, -direction2, V, -N, backDiffuse, backSpecular);
#endif
}
#endif

void main() {
#ifdef USE_SKIN
    // Joints place skinned vertices in the world (glTF ignores the mesh node's transform);
    // normals turn with the same matrix (joints are not sheared).
    // Only the slots the primitive weighs (SKIN_INFLUENCES: 1, 2 or 4; see
    // kamen_avatar's Primitive::influences): the others would add 0 · M, exactly nothing.
    mat4 toWorld = joint_weights.x * jointMatrix(joint_indices.x);
#if SKIN_INFLUENCES > 1
    toWorld += joint_weights.y * jointMatrix(joint_indices.y);
#endif
#if SKIN_INFLUENCES > 2
    toWorld += joint_weights.z * jointMatrix(joint_indices.z)
             + joint_weights.w * jointMatrix(joint_indices.w);
#endif
    vec3 worldNormal = mat3(toWorld) * normal;
#else
    mat4 toWorld = modelMatrix;
    vec3 worldNormal = normalMatrix * normal;
#endif
    vec4 worldPosition = toWorld * vec4(position, 1.0);
    gl_Position = viewProjection * worldPosition;
#ifdef OUTLINE
    // three-vrm's width is in world units whatever the model's scale: so is this offset.
    vec3 outlineOffset = outlineWidthFactor * normalize(worldNormal);
    if (outlineWidthTextured != 0) {
        vec2 gltfUv = vec2(uv_coordinates.x, 1.0 - uv_coordinates.y);
        outlineOffset *= texture(outlineWidthMultiplyTexture, (outlineWidthMultiplyTextureUvTransform * vec3(gltfUv, 1.0)).xy).g;
    }
    if (outlineWidthMode == 2) {
        outlineOffset *= -(viewMatrix * worldPosition).z / projectionMatrix[1].y;
    }
    gl_Position = projectionMatrix * viewMatrix * vec4(worldPosition.xyz + outlineOffset, 1.0);
    gl_Position.z += 1E-6 * gl_Position.w; // keeps the hull just behind the surface it grows from
#endif
    pos = worldPosition.xyz / worldPosition.w;
    nor = normalize(worldNormal);
    uvs = uv_coordinates;
    col = vec4(1.0);
    instance_id = 0;
#ifdef VERTEX_LIGHTING
    lightVertex(pos, nor);
#endif
}
