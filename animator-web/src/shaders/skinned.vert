// kamen's avatar vertex shader: linear blend skinning with joint matrices read from a float
// texture (4 texels per joint, jointsPerRow joints per row), over CPU-morphed positions and
// normals.
// Outputs what three-d's materials read (pos, nor, uvs, col).
uniform mat4 viewProjection;
uniform mat4 modelMatrix;

in vec3 position;
in vec3 normal;
in vec2 uv_coordinates;

#ifdef USE_SKIN
in vec4 joint_indices;
in vec4 joint_weights;
uniform sampler2D jointTexture;
uniform int jointsPerRow;

mat4 jointMatrix(float index) {
    int joint = int(index + 0.5);
    ivec2 at = ivec2((joint % jointsPerRow) * 4, joint / jointsPerRow);
    return mat4(
        texelFetch(jointTexture, at, 0),
        texelFetch(jointTexture, at + ivec2(1, 0), 0),
        texelFetch(jointTexture, at + ivec2(2, 0), 0),
        texelFetch(jointTexture, at + ivec2(3, 0), 0));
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

void main() {
    mat4 local2World = modelMatrix;
    mat4 skin = mat4(1.0);
#ifdef USE_SKIN
    skin = joint_weights.x * jointMatrix(joint_indices.x)
         + joint_weights.y * jointMatrix(joint_indices.y)
         + joint_weights.z * jointMatrix(joint_indices.z)
         + joint_weights.w * jointMatrix(joint_indices.w);
    local2World = modelMatrix * skin;
#endif
    vec4 worldPosition = local2World * vec4(position, 1.0);
    gl_Position = viewProjection * worldPosition;
#ifdef OUTLINE
    vec3 objectNormal = normalize(mat3(skin) * normal);
    vec4 skinned = skin * vec4(position, 1.0);
    mat4 modelView = viewMatrix * modelMatrix;
    float worldNormalLength = length(transpose(inverse(mat3(modelView))) * objectNormal);
    vec3 outlineOffset = outlineWidthFactor * worldNormalLength * objectNormal;
    if (outlineWidthTextured != 0) {
        vec2 gltfUv = vec2(uv_coordinates.x, 1.0 - uv_coordinates.y);
        outlineOffset *= texture(outlineWidthMultiplyTexture, (outlineWidthMultiplyTextureUvTransform * vec3(gltfUv, 1.0)).xy).g;
    }
    if (outlineWidthMode == 2) {
        outlineOffset *= -(modelView * skinned).z / projectionMatrix[1].y;
    }
    gl_Position = projectionMatrix * modelView * vec4(outlineOffset + skinned.xyz, 1.0);
    gl_Position.z += 1E-6 * gl_Position.w; // keeps the hull just behind the surface it grows from
#endif
    pos = worldPosition.xyz / worldPosition.w;
    nor = normalize(transpose(inverse(mat3(local2World))) * normal);
    uvs = uv_coordinates;
    col = vec4(1.0);
    instance_id = 0;
}
