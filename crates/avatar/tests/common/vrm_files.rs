//! Small VRM files built in code for the VRM tests: a head with two eye bones and a face mesh
//! of two primitives (an MToon and a plain material, both textured) with eleven morph
//! targets, and the expressions, lookAt and constraints given.

#[path = "gltf_buffer.rs"]
mod gltf_buffer;

use base64::Engine as _;
use gltf_buffer::{GltfBuffer, f32_bytes};
use serde_json::{Value, json};

/// A 2×2 PNG as a data URI.
fn png_uri(rgba: [u8; 4]) -> String {
    let image = image::RgbaImage::from_pixel(2, 2, image::Rgba(rgba));
    let mut png = Vec::new();
    image
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .unwrap();
    format!(
        "data:image/png;base64,{}",
        base64::engine::general_purpose::STANDARD.encode(png)
    )
}

/// Morph targets of the face mesh: target `t` moves vertex 0 by `(t + 1) mm` along x.
pub const TARGETS: usize = 11;

pub struct VrmParts {
    /// `VRMC_vrm.expressions` (`{"preset": {...}, "custom": {...}}`).
    pub expressions: Value,
    /// `VRMC_vrm.lookAt`.
    pub look_at: Value,
    /// Extra node properties by node index (e.g. `VRMC_node_constraint`), merged in.
    pub node_extensions: Vec<(usize, Value)>,
    /// Extra nodes appended after the humanoid's limbs (index 19 on), with their parent
    /// (`usize::MAX`: a scene root).
    pub extra_nodes: Vec<(usize, Value)>,
}

/// Nodes: 0 Hips (0, 1, 0) → 1 Neck (0, 0.45, 0) → 2 Head (0, 0.1, 0), rotated 20° about Y →
/// 3 LeftEye (0.03, 0.05, 0.07) and 4 RightEye (−0.03, 0.05, 0.07), rotated 10° about X and
/// −15° about Z; 5 Face (the mesh) at the scene root; 6–18 the other required humanoid bones
/// (spine, legs, arms). Materials: 0 `Skin` (MToon with every
/// colour set, base texture with a KHR_texture_transform), 1 `Eyes` (plain, textured).
pub fn vrm1(parts: &VrmParts) -> Value {
    let mut buffer = GltfBuffer::default();
    let mut push = |data: Vec<u8>| buffer.push(data);
    let mut accessors = Vec::new();
    let mut primitive = |offset: f32, material: usize| {
        let positions = [offset, 0.0, 0.0, offset + 0.1, 0.0, 0.0, offset, 0.1, 0.0];
        let normals = [0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0];
        let uvs = [0.0, 0.0, 1.0, 0.0, 0.0, 1.0];
        let p = push(f32_bytes(&positions));
        accessors.push(
            json!({"bufferView": p, "componentType": 5126, "count": 3, "type": "VEC3",
            "min": [offset, 0, 0], "max": [offset + 0.1, 0.1, 0]}),
        );
        let n = push(f32_bytes(&normals));
        accessors.push(json!({"bufferView": n, "componentType": 5126, "count": 3, "type": "VEC3"}));
        let u = push(f32_bytes(&uvs));
        accessors.push(json!({"bufferView": u, "componentType": 5126, "count": 3, "type": "VEC2"}));
        let base = accessors.len() - 3;
        let mut targets = Vec::new();
        for t in 0..TARGETS {
            let d = (t + 1) as f32 * 0.001;
            let v = push(f32_bytes(&[d, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]));
            accessors.push(
                json!({"bufferView": v, "componentType": 5126, "count": 3, "type": "VEC3",
                "min": [0, 0, 0], "max": [d, 0, 0]}),
            );
            targets.push(json!({"POSITION": accessors.len() - 1}));
        }
        json!({"attributes": {"POSITION": base, "NORMAL": base + 1, "TEXCOORD_0": base + 2},
               "material": material, "targets": targets})
    };
    let primitives = vec![primitive(0.0, 0), primitive(0.3, 1)];
    let (buffers, views) = buffer.into_json();
    let quat = |axis: glam::Vec3, degrees: f32| {
        glam::Quat::from_axis_angle(axis, degrees.to_radians()).to_array()
    };
    let eye_rest = glam::Quat::from_rotation_x(10f32.to_radians())
        * glam::Quat::from_rotation_z(-15f32.to_radians());
    let mut nodes = vec![
        json!({"name": "Hips", "translation": [0, 1, 0], "children": [1]}),
        json!({"name": "Neck", "translation": [0, 0.45, 0], "children": [2]}),
        json!({"name": "Head", "translation": [0, 0.1, 0], "rotation": quat(glam::Vec3::Y, 20.0), "children": [3, 4]}),
        json!({"name": "LeftEye", "translation": [0.03, 0.05, 0.07], "rotation": eye_rest.to_array()}),
        json!({"name": "RightEye", "translation": [-0.03, 0.05, 0.07], "rotation": eye_rest.to_array()}),
        json!({"name": "Face", "mesh": 0}),
    ];
    // The rest of VRM 1.0's required humanoid bones (nodes 6–18), for three-vrm to load it.
    let limbs: [(&str, usize, [f32; 3]); 13] = [
        ("spine", 0, [0.0, 0.1, 0.0]),
        ("leftUpperLeg", 0, [0.1, -0.05, 0.0]),
        ("leftLowerLeg", 7, [0.0, -0.4, 0.0]),
        ("leftFoot", 8, [0.0, -0.4, 0.0]),
        ("rightUpperLeg", 0, [-0.1, -0.05, 0.0]),
        ("rightLowerLeg", 10, [0.0, -0.4, 0.0]),
        ("rightFoot", 11, [0.0, -0.4, 0.0]),
        ("leftUpperArm", 6, [0.2, 0.25, 0.0]),
        ("leftLowerArm", 13, [0.25, 0.0, 0.0]),
        ("leftHand", 14, [0.25, 0.0, 0.0]),
        ("rightUpperArm", 6, [-0.2, 0.25, 0.0]),
        ("rightLowerArm", 16, [-0.25, 0.0, 0.0]),
        ("rightHand", 17, [-0.25, 0.0, 0.0]),
    ];
    let mut human_bones = json!({"hips": {"node": 0}, "neck": {"node": 1}, "head": {"node": 2},
        "leftEye": {"node": 3}, "rightEye": {"node": 4}});
    for (i, (bone, parent, t)) in limbs.iter().enumerate() {
        let index = 6 + i;
        nodes.push(json!({"name": bone, "translation": t}));
        add_child(&mut nodes, *parent, index);
        human_bones[*bone] = json!({"node": index});
    }
    let mut scene_roots = vec![0, 5];
    for (parent, node) in &parts.extra_nodes {
        let index = nodes.len();
        nodes.push(node.clone());
        if *parent == usize::MAX {
            scene_roots.push(index);
        } else {
            add_child(&mut nodes, *parent, index);
        }
    }
    for (n, extension) in &parts.node_extensions {
        nodes[*n]["extensions"] = extension.clone();
    }
    json!({
        "asset": {"version": "2.0"},
        "extensionsUsed": ["VRMC_vrm", "VRMC_materials_mtoon", "KHR_texture_transform", "VRMC_node_constraint"],
        "scene": 0,
        "scenes": [{"nodes": scene_roots}],
        "nodes": nodes,
        "meshes": [{"name": "Face", "primitives": primitives,
                    "extras": {"targetNames": (0..TARGETS).map(|t| format!("t{t}")).collect::<Vec<_>>()}}],
        "materials": [
            {"name": "Skin",
             "pbrMetallicRoughness": {"baseColorFactor": [0.8, 0.7, 0.6, 1.0],
                "baseColorTexture": {"index": 0, "extensions": {"KHR_texture_transform": {"offset": [0.1, 0.2], "scale": [0.5, 0.5]}}}},
             "emissiveFactor": [0.05, 0.02, 0.0],
             "extensions": {"VRMC_materials_mtoon": {
                "specVersion": "1.0",
                "shadeColorFactor": [0.5, 0.3, 0.3],
                "shadeMultiplyTexture": {"index": 1},
                "shadingShiftFactor": -0.1,
                "shadingToonyFactor": 0.8,
                "matcapFactor": [0.2, 0.2, 0.2],
                "matcapTexture": {"index": 1},
                "parametricRimColorFactor": [0.1, 0.1, 0.3],
                "rimLightingMixFactor": 0.5,
                "parametricRimFresnelPowerFactor": 3.0,
                "parametricRimLiftFactor": 0.1,
                "outlineWidthMode": "worldCoordinates",
                "outlineWidthFactor": 0.002,
                "outlineColorFactor": [0.1, 0.05, 0.05],
                "outlineLightingMixFactor": 0.7,
                "uvAnimationScrollXSpeedFactor": 0.25,
                "uvAnimationRotationSpeedFactor": 0.5,
                "transparentWithZWrite": false,
                "renderQueueOffsetNumber": 0}}},
            {"name": "Eyes", "pbrMetallicRoughness": {"baseColorFactor": [1, 1, 1, 1], "baseColorTexture": {"index": 1}}}
        ],
        "textures": [{"source": 0}, {"source": 1}],
        "images": [{"uri": png_uri([200, 180, 160, 255])}, {"uri": png_uri([255, 255, 255, 255])}],
        "buffers": buffers,
        "bufferViews": views,
        "accessors": accessors,
        "extensions": {"VRMC_vrm": {
            "specVersion": "1.0",
            "meta": {"name": "kamen test", "authors": ["kamen"], "licenseUrl": "https://vrm.dev/licenses/1.0/"},
            "humanoid": {"humanBones": human_bones},
            "expressions": parts.expressions,
            "lookAt": parts.look_at
        }}
    })
}

fn add_child(nodes: &mut [Value], parent: usize, child: usize) {
    let children = nodes[parent]
        .as_object_mut()
        .unwrap()
        .entry("children")
        .or_insert(json!([]));
    children.as_array_mut().unwrap().push(json!(child));
}

/// A morph bind onto the face mesh's node.
pub fn morph(index: usize, weight: f32) -> Value {
    json!({"node": 5, "index": index, "weight": weight})
}

/// The same avatar as a VRM 0.x file: `VRM` with `materialProperties` (an MToon that blends
/// with z-write and an unlit transparent one, in two render queues), blend shape groups
/// (`groups`), and a blend-shape lookAt with degree maps.
pub fn vrm0(groups: Value) -> Value {
    let mut doc = vrm1(&VrmParts {
        expressions: json!({}),
        look_at: json!({}),
        node_extensions: Vec::new(),
        extra_nodes: Vec::new(),
    });
    let bones: Vec<Value> = doc["extensions"]["VRMC_vrm"]["humanoid"]["humanBones"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(bone, n)| json!({"bone": bone, "node": n["node"]}))
        .collect();
    for material in doc["materials"].as_array_mut().unwrap() {
        material.as_object_mut().unwrap().remove("extensions");
    }
    doc["extensionsUsed"] = json!(["VRM", "KHR_texture_transform"]);
    let degree =
        |x: f32, y: f32| json!({"curve": [0, 0, 0, 1, 1, 1, 1, 0], "xRange": x, "yRange": y});
    doc["extensions"] = json!({"VRM": {
        "specVersion": "0.0",
        "meta": {"title": "kamen test", "author": "kamen", "version": "1"},
        "humanoid": {"humanBones": bones},
        "firstPerson": {"firstPersonBone": 2, "firstPersonBoneOffset": {"x": 0, "y": 0.06, "z": 0.02},
            "lookAtTypeName": "BlendShape",
            "lookAtHorizontalInner": degree(60.0, 0.6), "lookAtHorizontalOuter": degree(40.0, 0.8),
            "lookAtVerticalDown": degree(30.0, 0.9), "lookAtVerticalUp": degree(25.0, 0.7)},
        "blendShapeMaster": {"blendShapeGroups": groups},
        "materialProperties": [
            {"name": "Skin", "shader": "VRM/MToon", "renderQueue": 3001,
             "floatProperties": {"_Cutoff": 0.5, "_BumpScale": 0.8, "_ShadeShift": 0.1, "_ShadeToony": 0.8,
                "_IndirectLightIntensity": 0.2, "_RimLightingMix": 0.3, "_RimFresnelPower": 2, "_RimLift": 0.05,
                "_OutlineWidth": 0.2, "_OutlineLightingMix": 0.6, "_UvAnimScrollX": 0.1, "_UvAnimScrollY": 0.2,
                "_UvAnimRotation": 0.3, "_BlendMode": 2, "_OutlineWidthMode": 1, "_OutlineColorMode": 1,
                "_CullMode": 0, "_ZWrite": 1},
             "vectorProperties": {"_Color": [0.9, 0.8, 0.7, 0.9], "_ShadeColor": [0.6, 0.4, 0.4, 1],
                "_MainTex": [0.1, 0.2, 0.5, 0.5], "_RimColor": [0.2, 0.2, 0.5, 1], "_OutlineColor": [0.2, 0.1, 0.1, 1],
                "_EmissionColor": [0.1, 0.0, 0.0, 1]},
             "textureProperties": {"_MainTex": 0, "_ShadeTexture": 1, "_SphereAdd": 1, "_BumpMap": 1},
             "keywordMap": {"_ALPHABLEND_ON": true, "_NORMALMAP": true},
             "tagMap": {"RenderType": "Transparent"}},
            {"name": "Eyes", "shader": "VRM/UnlitTransparent", "renderQueue": 3000,
             "floatProperties": {}, "vectorProperties": {"_Color": [1, 1, 1, 0.8], "_MainTex": [0, 0, 1, 1]},
             "textureProperties": {"_MainTex": 1}, "keywordMap": {}, "tagMap": {}}
        ]
    }});
    doc
}

/// A VRM 0.x blend shape bind onto the face mesh (weights are percentages).
pub fn bind0(index: usize, weight: f32) -> Value {
    json!({"mesh": 0, "index": index, "weight": weight})
}
