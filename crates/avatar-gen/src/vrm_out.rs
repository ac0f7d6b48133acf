//! Writes the avatar as VRM 1.0 (`kamen.vrm`): the glTF of [`crate::gltf_out`] plus
//! `VRMC_vrm` (humanoid, preset expressions and the 52 ARKit shapes as custom expressions,
//! lookAt of type bone), `VRMC_springBone` (the fringe, side locks, ahoge and drawstrings
//! swinging, held off the head, neck and chest by colliders) and `VRMC_materials_mtoon` (toon
//! skin, outlined hair, hoodie and mask).

use glam::Vec3;
use serde_json::{Value, json};

use crate::anatomy::HEAD_CENTRE;
use crate::expressions::Target;
use crate::image::srgb_to_linear;
use crate::model::{Avatar, Joint, Material, Strand, StrandKind, TextureKind};

/// The arms and legs VRM 1.0's humanoid requires (the avatar is a bust: they carry no
/// vertices), T-pose: `(bone, parent bone, position)`.
const LIMBS: [(&str, &str, [f32; 3]); 12] = [
    ("leftUpperArm", "chest", [0.17, 1.40, -0.022]),
    ("leftLowerArm", "leftUpperArm", [0.43, 1.40, -0.022]),
    ("leftHand", "leftLowerArm", [0.68, 1.40, -0.022]),
    ("rightUpperArm", "chest", [-0.17, 1.40, -0.022]),
    ("rightLowerArm", "rightUpperArm", [-0.43, 1.40, -0.022]),
    ("rightHand", "rightLowerArm", [-0.68, 1.40, -0.022]),
    ("leftUpperLeg", "hips", [0.09, 0.95, -0.02]),
    ("leftLowerLeg", "leftUpperLeg", [0.09, 0.52, -0.02]),
    ("leftFoot", "leftLowerLeg", [0.09, 0.08, -0.02]),
    ("rightUpperLeg", "hips", [-0.09, 0.95, -0.02]),
    ("rightLowerLeg", "rightUpperLeg", [-0.09, 0.52, -0.02]),
    ("rightFoot", "rightLowerLeg", [-0.09, 0.08, -0.02]),
];

/// The body joints' humanoid bone names.
fn human_bone(joint: Joint) -> Option<&'static str> {
    Some(match joint {
        Joint::Hips => "hips",
        Joint::Spine => "spine",
        Joint::Chest => "chest",
        Joint::Neck => "neck",
        Joint::Head => "head",
        Joint::Jaw => "jaw",
        Joint::LeftEye => "leftEye",
        Joint::RightEye => "rightEye",
        Joint::LeftEyelid | Joint::RightEyelid => return None,
    })
}

/// Degrees of eye rotation a lookAt input of so many degrees gives (bone lookAt): ±30° of gaze
/// turns the eyes ±20° sideways, ±20° of gaze ±15° up or down, as kamen's own config does.
const LOOK_HORIZONTAL: (f32, f32) = (30.0, 20.0);
const LOOK_VERTICAL: (f32, f32) = (20.0, 15.0);

fn linear(srgb: [u8; 3]) -> [f32; 3] {
    srgb.map(|c| srgb_to_linear(c as f32 / 255.0))
}

fn scale(c: [f32; 3], s: f32) -> [f32; 3] {
    c.map(|x| x * s)
}

/// How a material is toon shaded.
struct Toon {
    /// The shade colour as a fraction of the lit one, tinted.
    shade: f32,
    tint: [f32; 3],
    toony: f32,
    shift: f32,
    /// Outline width (metres) and colour (sRGB).
    outline: Option<(f32, [u8; 3])>,
}

/// A preset expression: its name, the ARKit targets it mixes and its override rules.
type Preset = (&'static str, Vec<(Target, f32)>, Value);

/// MToon for each material: the lit colour (glTF's base colour and texture) over a darker shade
/// of itself; an inverted-hull outline on the hair, hoodie and mask.
fn mtoon(material: Material, texture: Option<usize>) -> Value {
    let info = material.info();
    let lit = linear(info.srgb);
    let toon = |shade, tint, toony, shift, outline| Toon {
        shade,
        tint,
        toony,
        shift,
        outline,
    };
    let Toon {
        shade,
        tint: shade_tint,
        toony,
        shift,
        outline,
    } = match material {
        Material::Skin => toon(0.82, [1.0, 0.78, 0.80], 0.92, -0.05, None),
        Material::Hair => toon(
            0.6,
            [0.85, 0.85, 1.0],
            0.9,
            0.0,
            Some((0.0012, [24, 20, 46])),
        ),
        Material::Hoodie => toon(
            0.62,
            [0.9, 0.92, 1.0],
            0.85,
            0.0,
            Some((0.0016, [18, 20, 28])),
        ),
        Material::Accent => toon(
            0.7,
            [1.0, 0.9, 0.9],
            0.85,
            0.0,
            Some((0.0008, [70, 30, 24])),
        ),
        Material::Mask => toon(
            0.78,
            [0.9, 0.9, 1.0],
            0.9,
            0.0,
            Some((0.0010, [40, 30, 36])),
        ),
        _ => toon(0.85, [1.0, 1.0, 1.0], 0.9, 0.0, None),
    };
    let shade_color: Vec<f32> = (0..3)
        .map(|i| (lit[i] * shade * shade_tint[i] * 1e4).round() / 1e4)
        .collect();
    let mut ext = json!({
        "specVersion": "1.0",
        "transparentWithZWrite": false,
        "renderQueueOffsetNumber": 0,
        "shadeColorFactor": shade_color,
        "shadingShiftFactor": shift,
        "shadingToonyFactor": toony,
        "giEqualizationFactor": 0.9,
        "matcapFactor": [0.0, 0.0, 0.0],
        "parametricRimColorFactor": scale(lit, 0.12).map(|c| (c * 1e4).round() / 1e4),
        "rimLightingMixFactor": 1.0,
        "parametricRimFresnelPowerFactor": 4.0,
        "parametricRimLiftFactor": 0.0,
        "outlineWidthMode": "none",
        "outlineWidthFactor": 0.0,
        "outlineColorFactor": [0.0, 0.0, 0.0],
        "outlineLightingMixFactor": 1.0,
        "uvAnimationScrollXSpeedFactor": 0.0,
        "uvAnimationScrollYSpeedFactor": 0.0,
        "uvAnimationRotationSpeedFactor": 0.0,
    });
    if let Some(t) = texture {
        ext["shadeMultiplyTexture"] = json!({ "index": t });
    }
    if let Some((width, colour)) = outline {
        ext["outlineWidthMode"] = json!("worldCoordinates");
        ext["outlineWidthFactor"] = json!(width);
        ext["outlineColorFactor"] = json!(linear(colour).map(|c| (c * 1e4).round() / 1e4));
    }
    ext
}

/// Preset expressions as mixtures of the ARKit targets: `(name, binds, overrides)`.
fn presets() -> Vec<Preset> {
    use Target::*;
    let blend_blink = json!({"overrideBlink": "blend"});
    let none = json!({});
    vec![
        (
            "happy",
            vec![
                (MouthSmileLeft, 1.0),
                (MouthSmileRight, 1.0),
                (CheekSquintLeft, 0.6),
                (CheekSquintRight, 0.6),
                (EyeSquintLeft, 0.4),
                (EyeSquintRight, 0.4),
            ],
            blend_blink.clone(),
        ),
        (
            "angry",
            vec![
                (BrowDownLeft, 1.0),
                (BrowDownRight, 1.0),
                (MouthFrownLeft, 0.5),
                (MouthFrownRight, 0.5),
                (NoseSneerLeft, 0.4),
                (NoseSneerRight, 0.4),
                (EyeSquintLeft, 0.3),
                (EyeSquintRight, 0.3),
            ],
            blend_blink.clone(),
        ),
        (
            "sad",
            vec![
                (BrowInnerUp, 1.0),
                (MouthFrownLeft, 0.7),
                (MouthFrownRight, 0.7),
                (MouthShrugLower, 0.3),
            ],
            blend_blink.clone(),
        ),
        (
            "relaxed",
            vec![
                (MouthSmileLeft, 0.5),
                (MouthSmileRight, 0.5),
                (EyeBlinkLeft, 0.35),
                (EyeBlinkRight, 0.35),
            ],
            blend_blink.clone(),
        ),
        (
            "surprised",
            vec![
                (EyeWideLeft, 1.0),
                (EyeWideRight, 1.0),
                (BrowInnerUp, 0.8),
                (BrowOuterUpLeft, 0.8),
                (BrowOuterUpRight, 0.8),
                (JawOpen, 0.3),
            ],
            json!({"overrideBlink": "block", "overrideMouth": "blend"}),
        ),
        ("aa", vec![(VisemeAa, 1.0)], none.clone()),
        ("ih", vec![(VisemeIh, 1.0)], none.clone()),
        ("ou", vec![(VisemeOu, 1.0)], none.clone()),
        ("ee", vec![(VisemeEe, 1.0)], none.clone()),
        ("oh", vec![(VisemeOh, 1.0)], none.clone()),
        (
            "blink",
            vec![(EyeBlinkLeft, 1.0), (EyeBlinkRight, 1.0)],
            none.clone(),
        ),
        ("blinkLeft", vec![(EyeBlinkLeft, 1.0)], none.clone()),
        ("blinkRight", vec![(EyeBlinkRight, 1.0)], none.clone()),
        // The lids follow the gaze (the lookAt turns the eye bones).
        (
            "lookUp",
            vec![(EyeLookUpLeft, 1.0), (EyeLookUpRight, 1.0)],
            none.clone(),
        ),
        (
            "lookDown",
            vec![(EyeLookDownLeft, 1.0), (EyeLookDownRight, 1.0)],
            none.clone(),
        ),
        (
            "lookLeft",
            vec![(EyeLookOutLeft, 1.0), (EyeLookInRight, 1.0)],
            none.clone(),
        ),
        (
            "lookRight",
            vec![(EyeLookInLeft, 1.0), (EyeLookOutRight, 1.0)],
            none.clone(),
        ),
        ("neutral", Vec::new(), none),
    ]
}

/// One spring joint's settings: `(stiffness, gravity power, drag, hit radius)` for joint `k`
/// of a strand.
fn joint_settings(kind: StrandKind, k: usize) -> (f32, f32, f32, f32) {
    // Stiffer at the root, limper towards the tip (in tenths, so the file reads 1.2, not 1.1999).
    let k = k as f32;
    let tenths = |x: f32| (x * 10.0).round() / 10.0;
    match kind {
        StrandKind::Fringe => (tenths(1.4 - 0.2 * k), 0.08, 0.5, 0.006),
        StrandKind::SideLock => (tenths(1.3 - 0.1 * k), 0.1, 0.45, 0.008),
        StrandKind::Ahoge => (2.2, 0.0, 0.3, 0.004),
        StrandKind::Drawstring => (0.8, 0.25, 0.35, 0.004),
    }
}

/// A collider before its radius is fitted: its node, shape centre (and capsule tail) in world
/// space, and the largest radius wanted.
struct ColliderSpec {
    node: Joint,
    centre: Vec3,
    tail: Option<Vec3>,
    radius: f32,
}

/// Distance from `p` to the collider's centre (or segment).
fn distance(c: &ColliderSpec, p: Vec3) -> f32 {
    match c.tail {
        None => (p - c.centre).length(),
        Some(tail) => {
            let along = tail - c.centre;
            let t = ((p - c.centre).dot(along) / along.length_squared()).clamp(0.0, 1.0);
            (p - (c.centre + along * t)).length()
        }
    }
}

/// The avatar as VRM 1.0.
pub fn to_vrm(avatar: &Avatar) -> Vec<u8> {
    let (json, bin) = crate::gltf_out::to_gltf(avatar);
    let mut doc: Value = serde_json::from_slice(&json).expect("the generator's JSON");
    let joints = &avatar.skeleton.joints;
    let mesh_node = |name: &str| {
        joints.len()
            + avatar
                .meshes
                .iter()
                .position(|m| m.name == name)
                .expect("a mesh of the avatar")
    };

    // Humanoid: the body joints, and arms and legs added for VRM.
    let mut human_bones = serde_json::Map::new();
    for joint in Joint::ALL {
        if let Some(bone) = human_bone(joint) {
            human_bones.insert(bone.into(), json!({ "node": joint.index() }));
        }
    }
    let nodes = doc["nodes"].as_array_mut().expect("nodes");
    for (bone, parent, at) in LIMBS {
        let parent_node = human_bones[parent]["node"].as_u64().expect("parent bone") as usize;
        let parent_position = node_world(nodes, parent_node);
        let index = nodes.len();
        let local: Vec<f32> = (0..3)
            .map(|i| ((at[i] - parent_position[i]) * 1e5).round() / 1e5)
            .collect();
        nodes.push(json!({ "name": capitalized(bone), "translation": local }));
        let children = nodes[parent_node]
            .as_object_mut()
            .expect("a node")
            .entry("children")
            .or_insert(json!([]));
        children
            .as_array_mut()
            .expect("children")
            .push(json!(index));
        human_bones.insert(bone.into(), json!({ "node": index }));
    }

    // Materials: MToon on each, over its glTF base colour.
    let texture_index = |kind: TextureKind| avatar.textures.iter().position(|t| t.kind == kind);
    for (i, material) in Material::ALL.iter().enumerate() {
        let texture = material.info().texture.and_then(texture_index);
        doc["materials"][i]["extensions"] =
            json!({ "VRMC_materials_mtoon": mtoon(*material, texture) });
    }

    // Expressions: presets from the ARKit targets, and every ARKit target as its own.
    let face = mesh_node("Face");
    let bind = |target: Target, weight: f32| json!({"node": face, "index": target as usize, "weight": weight});
    let mut preset = serde_json::Map::new();
    for (name, binds, overrides) in presets() {
        let mut e = json!({
            "morphTargetBinds": binds.iter().map(|&(t, w)| bind(t, w)).collect::<Vec<_>>(),
            "isBinary": false,
            "overrideBlink": "none",
            "overrideLookAt": "none",
            "overrideMouth": "none",
        });
        for (k, v) in overrides.as_object().into_iter().flatten() {
            e[k] = v.clone();
        }
        preset.insert(name.into(), e);
    }
    let mut custom = serde_json::Map::new();
    for target in Target::ALL.iter().take(52) {
        custom.insert(
            target.name().into(),
            json!({"morphTargetBinds": [bind(*target, 1.0)], "isBinary": false,
                   "overrideBlink": "none", "overrideLookAt": "none", "overrideMouth": "none"}),
        );
    }

    let eyes =
        (avatar.joint_position(Joint::LeftEye) + avatar.joint_position(Joint::RightEye)) * 0.5;
    let look_offset = rounded(eyes - avatar.joint_position(Joint::Head));
    let range =
        |(input, output): (f32, f32)| json!({"inputMaxValue": input, "outputScale": output});
    doc["extensions"] = json!({
        "VRMC_vrm": {
            "specVersion": "1.0",
            "meta": {
                "name": "kamen",
                "version": "1",
                "authors": ["kamen contributors"],
                "copyrightInformation": "kamen contributors; MIT OR Apache-2.0",
                "licenseUrl": "https://vrm.dev/licenses/1.0/",
                "avatarPermission": "everyone",
                "allowExcessivelyViolentUsage": false,
                "allowExcessivelySexualUsage": false,
                "commercialUsage": "corporation",
                "allowPoliticalOrReligiousUsage": false,
                "allowAntisocialOrHateUsage": false,
                "creditNotation": "unnecessary",
                "allowRedistribution": true,
                "modification": "allowModificationRedistribution",
                "otherLicenseUrl": "https://opensource.org/license/mit"
            },
            "humanoid": { "humanBones": human_bones },
            "expressions": { "preset": preset, "custom": custom },
            "lookAt": {
                "type": "bone",
                "offsetFromHeadBone": look_offset,
                "rangeMapHorizontalInner": range(LOOK_HORIZONTAL),
                "rangeMapHorizontalOuter": range(LOOK_HORIZONTAL),
                "rangeMapVerticalDown": range(LOOK_VERTICAL),
                "rangeMapVerticalUp": range(LOOK_VERTICAL)
            }
        },
        "VRMC_springBone": spring_bones(avatar)
    });
    doc["extensionsUsed"] = json!(["VRMC_materials_mtoon", "VRMC_springBone", "VRMC_vrm"]);
    tidy_floats(&mut doc);
    let json = serde_json::to_vec(&doc).expect("VRM JSON serialises");
    crate::gltf_out::glb(json, bin)
}

/// Numbers that are `f32` values written as the shortest decimal that reads back as that
/// `f32` (`0.087`, not `0.08699999749660492`), as glTF's own fields are.
fn tidy_floats(value: &mut Value) {
    match value {
        Value::Number(n) if n.is_f64() => {
            let x = n.as_f64().expect("a float");
            let single = x as f32;
            if f64::from(single) == x
                && let Ok(short) = single.to_string().parse::<f64>()
                && let Some(tidy) = serde_json::Number::from_f64(short)
            {
                *n = tidy;
            }
        }
        Value::Array(items) => items.iter_mut().for_each(tidy_floats),
        Value::Object(map) => map.values_mut().for_each(tidy_floats),
        _ => {}
    }
}

fn capitalized(bone: &str) -> String {
    let mut c = bone.chars();
    c.next()
        .map(|f| f.to_uppercase().chain(c).collect())
        .unwrap_or_default()
}

fn rounded(v: Vec3) -> [f32; 3] {
    (v * 1e5).round().to_array().map(|x| x / 1e5)
}

/// A node's world position (every rest rotation is identity: the translations add up).
fn node_world(nodes: &[Value], node: usize) -> [f32; 3] {
    let mut at = [0.0_f32; 3];
    let mut n = Some(node);
    while let Some(i) = n {
        for (k, a) in at.iter_mut().enumerate() {
            *a += nodes[i]["translation"][k].as_f64().unwrap_or(0.0) as f32;
        }
        n = nodes.iter().position(|p| {
            p["children"]
                .as_array()
                .is_some_and(|c| c.iter().any(|x| x.as_u64() == Some(i as u64)))
        });
    }
    at
}

/// `VRMC_springBone`: one spring per strand, colliders on the head, neck and chest, each as
/// large as it can be without touching any joint it guards at rest.
fn spring_bones(avatar: &Avatar) -> Value {
    let head = avatar.joint_position(Joint::Head);
    let colliders = [
        // The cranium, the face under the fringe and the back of the head.
        ColliderSpec {
            node: Joint::Head,
            centre: HEAD_CENTRE + Vec3::new(0.0, 0.012, -0.012),
            tail: None,
            radius: 0.085,
        },
        ColliderSpec {
            node: Joint::Head,
            centre: HEAD_CENTRE + Vec3::new(0.0, -0.02, 0.02),
            tail: None,
            radius: 0.07,
        },
        ColliderSpec {
            node: Joint::Head,
            centre: HEAD_CENTRE + Vec3::new(0.0, -0.01, -0.035),
            tail: None,
            radius: 0.075,
        },
        ColliderSpec {
            node: Joint::Neck,
            centre: avatar.joint_position(Joint::Neck),
            tail: Some(head + Vec3::new(0.0, 0.02, 0.0)),
            radius: 0.036,
        },
        ColliderSpec {
            node: Joint::Chest,
            centre: avatar.joint_position(Joint::Chest) + Vec3::new(0.0, 0.06, -0.01),
            tail: None,
            radius: 0.14,
        },
    ];
    // Which colliders guard which strands: the hair against the head and neck, the
    // drawstrings against the chest and neck.
    let groups: [(&str, &[usize]); 3] = [("head", &[0, 1, 2]), ("neck", &[3]), ("chest", &[4])];
    let strand_groups = |kind: StrandKind| -> Vec<usize> {
        match kind {
            StrandKind::Ahoge => vec![0],
            StrandKind::Fringe | StrandKind::SideLock => vec![0, 1],
            StrandKind::Drawstring => vec![2, 1],
        }
    };
    let guarded = |c: usize| -> Vec<(&Strand, usize)> {
        avatar
            .strands
            .iter()
            .filter(|s| {
                strand_groups(s.kind)
                    .iter()
                    .any(|&g| groups[g].1.contains(&c))
            })
            .flat_map(|s| (1..s.joints.len()).map(move |k| (s, k)))
            .collect()
    };
    let colliders_json: Vec<Value> = colliders
        .iter()
        .enumerate()
        .map(|(c, spec)| {
            // Clear of every joint it guards by that joint's hit radius and half a millimetre.
            let fit = guarded(c)
                .into_iter()
                .map(|(s, k)| {
                    // A tail collides with the hit radius of the joint before it.
                    let hit = joint_settings(s.kind, k - 1).3;
                    distance(spec, avatar.joint_position(s.joints[k])) - hit - 0.0005
                })
                .fold(spec.radius, f32::min);
            let radius = (fit * 1e4).floor() / 1e4;
            let origin = avatar.joint_position(spec.node);
            let offset = rounded(spec.centre - origin);
            let shape = match spec.tail {
                None => json!({"sphere": {"offset": offset, "radius": radius}}),
                Some(tail) => json!({"capsule": {"offset": offset, "tail": rounded(tail - origin), "radius": radius}}),
            };
            json!({"node": spec.node.index(), "shape": shape})
        })
        .collect();
    let springs: Vec<Value> = avatar
        .strands
        .iter()
        .map(|s| {
            let name = avatar.skeleton.joints[s.joints[0] as usize]
                .name
                .trim_end_matches("_0")
                .to_string();
            let joints: Vec<Value> = s
                .joints
                .iter()
                .enumerate()
                .map(|(k, &j)| {
                    if k + 1 == s.joints.len() {
                        return json!({"node": j});
                    }
                    let (stiffness, gravity, drag, hit) = joint_settings(s.kind, k);
                    json!({"node": j, "hitRadius": hit, "stiffness": stiffness, "gravityPower": gravity,
                           "gravityDir": [0.0, -1.0, 0.0], "dragForce": drag})
                })
                .collect();
            json!({"name": name, "joints": joints, "colliderGroups": strand_groups(s.kind)})
        })
        .collect();
    json!({
        "specVersion": "1.0",
        "colliders": colliders_json,
        "colliderGroups": groups.iter().map(|(name, c)| json!({"name": name, "colliders": c})).collect::<Vec<_>>(),
        "springs": springs
    })
}
