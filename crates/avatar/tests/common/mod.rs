//! A tiny skinned, morphed glTF built in code, so expected matrices can be worked out by hand.

mod gltf_buffer;

use gltf_buffer::{GltfBuffer, f32_bytes};
use serde_json::json;

/// Nodes: 0 `Armature` (translation (0, 1, 0), 90° about Y) → 1 `Neck` (translation
/// (0, 0.5, 0)) → 2 `Head` (translation (0, 0.2, 0), 90° about X); 3 `Body` (the mesh, skin
/// of Neck and Head, child of the Armature). The mesh is one triangle: vertex 0 on the neck,
/// 1 on the head, 2 half/half. Morph target `h_expressions.MouthOpen_h` moves vertex 1 by
/// (0, −0.1, 0), stored sparse. Inverse bind matrices: inverses of the joints' rest world
/// transforms relative to the Armature.
pub fn tiny_gltf() -> Vec<u8> {
    let positions = [0.0, 0.5, 0.0, 0.0, 0.8, 0.1, 0.1, 0.7, 0.0];
    let joints: [u8; 12] = [0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0];
    let weights = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.5, 0.5, 0.0, 0.0];
    let indices: [u16; 4] = [0, 1, 2, 0]; // 3 indices + padding
    // IBM of Neck: inverse(T(0,0.5,0)); of Head: inverse(T(0,0.7,0)·Rx(90°)).
    let neck_ibm = glam::Mat4::from_translation(glam::Vec3::new(0.0, 0.5, 0.0)).inverse();
    let head_ibm = (glam::Mat4::from_translation(glam::Vec3::new(0.0, 0.7, 0.0))
        * glam::Mat4::from_rotation_x(std::f32::consts::FRAC_PI_2))
    .inverse();
    let sparse_index: [u16; 2] = [1, 0];
    let sparse_value = [0.0, -0.1, 0.0];

    let mut buffer = GltfBuffer::default();
    let mut push = |data: Vec<u8>| buffer.push(data);
    let v_pos = push(f32_bytes(&positions));
    let v_joints = push(joints.to_vec());
    let v_weights = push(f32_bytes(&weights));
    let v_indices = push(indices.iter().flat_map(|i| i.to_le_bytes()).collect());
    let mut ibm = neck_ibm.to_cols_array().to_vec();
    ibm.extend(head_ibm.to_cols_array());
    let v_ibm = push(f32_bytes(&ibm));
    let v_sparse_index = push(sparse_index.iter().flat_map(|i| i.to_le_bytes()).collect());
    let v_sparse_value = push(f32_bytes(&sparse_value));
    let (buffers, views) = buffer.into_json();
    let s = std::f32::consts::FRAC_1_SQRT_2;
    let doc = json!({
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [
            {"name": "Armature", "translation": [0, 1, 0], "rotation": [0, s, 0, s], "children": [1, 3]},
            {"name": "Neck", "translation": [0, 0.5, 0], "children": [2]},
            {"name": "Head", "translation": [0, 0.2, 0], "rotation": [s, 0, 0, s]},
            {"name": "Body", "mesh": 0, "skin": 0}
        ],
        "skins": [{"joints": [1, 2], "inverseBindMatrices": 4}],
        "meshes": [{
            "name": "Face",
            "extras": {"targetNames": ["h_expressions.MouthOpen_h"]},
            "primitives": [{
                "attributes": {"POSITION": 0, "JOINTS_0": 1, "WEIGHTS_0": 2},
                "indices": 3,
                "targets": [{"POSITION": 5}]
            }]
        }],
        "buffers": buffers,
        "bufferViews": views,
        "accessors": [
            {"bufferView": v_pos, "componentType": 5126, "count": 3, "type": "VEC3",
             "min": [0, 0.5, 0], "max": [0.1, 0.8, 0.1]},
            {"bufferView": v_joints, "componentType": 5121, "count": 3, "type": "VEC4"},
            {"bufferView": v_weights, "componentType": 5126, "count": 3, "type": "VEC4"},
            {"bufferView": v_indices, "componentType": 5123, "count": 3, "type": "SCALAR"},
            {"bufferView": v_ibm, "componentType": 5126, "count": 2, "type": "MAT4"},
            {"componentType": 5126, "count": 3, "type": "VEC3", "min": [0, -0.1, 0], "max": [0, 0, 0],
             "sparse": {"count": 1,
                        "indices": {"bufferView": v_sparse_index, "componentType": 5123},
                        "values": {"bufferView": v_sparse_value}}}
        ]
    });
    serde_json::to_vec(&doc).unwrap()
}
