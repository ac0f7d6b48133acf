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

out vec3 pos;
out vec3 nor;
out vec2 uvs;
out vec4 col;
flat out int instance_id;

void main() {
    mat4 local2World = modelMatrix;
#ifdef USE_SKIN
    mat4 skin = joint_weights.x * jointMatrix(joint_indices.x)
              + joint_weights.y * jointMatrix(joint_indices.y)
              + joint_weights.z * jointMatrix(joint_indices.z)
              + joint_weights.w * jointMatrix(joint_indices.w);
    local2World = modelMatrix * skin;
#endif
    vec4 worldPosition = local2World * vec4(position, 1.0);
    gl_Position = viewProjection * worldPosition;
    pos = worldPosition.xyz / worldPosition.w;
    nor = normalize(transpose(inverse(mat3(local2World))) * normal);
    uvs = uv_coordinates;
    col = vec4(1.0);
    instance_id = 0;
}
