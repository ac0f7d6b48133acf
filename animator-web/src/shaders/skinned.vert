// kamen's avatar vertex shader: linear blend skinning with joint matrices read from a float
// texture (4 texels per joint, jointsPerRow joints per row), over CPU-morphed positions and
// normals.
// Outputs what three-d's materials read (pos, nor, uvs, col).
uniform mat4 viewProjection;

in vec3 position;
in vec3 normal;
in vec2 uv_coordinates;

#ifndef USE_SKIN
uniform mat4 modelMatrix;
uniform mat3 normalMatrix;
#else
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

out vec3 pos;
out vec3 nor;
out vec2 uvs;
out vec4 col;
flat out int instance_id;

void main() {
#ifdef USE_SKIN
    // Joints place skinned vertices in the world (glTF ignores the mesh node's transform);
    // normals turn with the same matrix (joints are not sheared).
    mat4 skin = joint_weights.x * jointMatrix(joint_indices.x)
              + joint_weights.y * jointMatrix(joint_indices.y)
              + joint_weights.z * jointMatrix(joint_indices.z)
              + joint_weights.w * jointMatrix(joint_indices.w);
    vec4 worldPosition = skin * vec4(position, 1.0);
    nor = normalize(mat3(skin) * normal);
#else
    vec4 worldPosition = modelMatrix * vec4(position, 1.0);
    nor = normalize(normalMatrix * normal);
#endif
    gl_Position = viewProjection * worldPosition;
    pos = worldPosition.xyz / worldPosition.w;
    uvs = uv_coordinates;
    col = vec4(1.0);
    instance_id = 0;
}
