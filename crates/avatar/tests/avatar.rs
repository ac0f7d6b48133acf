//! Loading, skinning matrices, morphs and default mappings, on a hand-built glTF, Khronos
//! samples (Debian's assimp-testmodels) and the shared real avatars.

mod common;

use std::collections::HashMap;
use std::f32::consts::FRAC_PI_2;
use std::path::Path;

use glam::{Mat4, Quat, Vec3};
use kamen_avatar::{
    Avatar, CopyRing, Face, Format, LoadError, Morpher, Pose, Rig, Role, external_uris, find_bone,
    joint_matrices, world_matrices,
};

const SAMPLES: &str = "/usr/share/assimp/models/glTF2";

fn load_file(path: &Path) -> Result<Avatar, LoadError> {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut resources = HashMap::new();
    for uri in external_uris(&bytes).unwrap() {
        let file = path.parent().unwrap().join(&uri);
        resources.insert(uri, std::fs::read(file).unwrap());
    }
    Avatar::load(&bytes, &resources)
}

fn assert_mat_eq(a: Mat4, b: Mat4, what: &str) {
    assert!(
        a.abs_diff_eq(b, 1e-5),
        "{what}:\n got      {a:?}\n expected {b:?}"
    );
}

fn face() -> Face {
    Face::default()
}

#[test]
fn tiny_gltf_joint_matrices_match_hand_computed() {
    let avatar = Avatar::load(&common::tiny_gltf(), &HashMap::new()).unwrap();
    assert_eq!(avatar.nodes.len(), 4);
    assert_eq!(avatar.nodes[2].parent, Some(1));
    let mut pose = Pose::rest(&avatar);
    let world = world_matrices(&avatar, &pose.rotations, Mat4::IDENTITY);

    // By hand: Armature = T(0,1,0)·Ry(90°); Neck = Armature·T(0,0.5,0); Head = Neck·T(0,0.2,0)·Rx(90°).
    let armature = Mat4::from_translation(Vec3::Y) * Mat4::from_rotation_y(FRAC_PI_2);
    let neck = armature * Mat4::from_translation(Vec3::new(0.0, 0.5, 0.0));
    let head =
        neck * Mat4::from_translation(Vec3::new(0.0, 0.2, 0.0)) * Mat4::from_rotation_x(FRAC_PI_2);
    assert_mat_eq(world[0], armature, "armature world");
    assert_mat_eq(world[2], head, "head world");
    // At rest the skin is in its bind pose: every joint matrix is the identity.
    for (i, j) in joint_matrices(&avatar, 3, &world).iter().enumerate() {
        assert_mat_eq(*j, Mat4::IDENTITY, &format!("rest joint {i}"));
    }

    // Turn the neck by 30° about its local Z: joint matrix of the head =
    // inverse(world(Body)) · world(Head) · IBM(Head), all by hand.
    let turn = Quat::from_rotation_z(30f32.to_radians());
    pose.rotations[1] = turn;
    let world = world_matrices(&avatar, &pose.rotations, Mat4::IDENTITY);
    let neck_posed =
        armature * Mat4::from_translation(Vec3::new(0.0, 0.5, 0.0)) * Mat4::from_quat(turn);
    let head_posed = neck_posed
        * Mat4::from_translation(Vec3::new(0.0, 0.2, 0.0))
        * Mat4::from_rotation_x(FRAC_PI_2);
    let body = armature; // Body has no transform of its own
    let head_ibm = (Mat4::from_translation(Vec3::new(0.0, 0.7, 0.0))
        * Mat4::from_rotation_x(FRAC_PI_2))
    .inverse();
    let neck_ibm = Mat4::from_translation(Vec3::new(0.0, 0.5, 0.0)).inverse();
    let joints = joint_matrices(&avatar, 3, &world);
    assert_mat_eq(
        joints[0],
        body.inverse() * neck_posed * neck_ibm,
        "neck joint",
    );
    assert_mat_eq(
        joints[1],
        body.inverse() * head_posed * head_ibm,
        "head joint",
    );
    // The neck-bound vertex sits on the neck pivot and does not move; the head vertex swings.
    let skinned = kamen_avatar::skeleton::skin_positions(
        &avatar,
        3,
        0,
        &avatar.meshes[0].primitives[0].positions,
        &world,
    );
    assert!(skinned[0].abs_diff_eq(body.transform_point3(Vec3::new(0.0, 0.5, 0.0)), 1e-5));
    let expected = world[3] * joints[1];
    assert!(skinned[1].abs_diff_eq(expected.transform_point3(Vec3::new(0.0, 0.8, 0.1)), 1e-5));
}

#[test]
fn tiny_gltf_sparse_morph_is_read_and_mapped_by_name() {
    let avatar = Avatar::load(&common::tiny_gltf(), &HashMap::new()).unwrap();
    let mesh = &avatar.meshes[0];
    assert_eq!(mesh.target_names, ["h_expressions.MouthOpen_h"]);
    let target = &mesh.primitives[0].targets[0];
    assert_eq!(
        target.vertices,
        [1],
        "only the vertex the sparse accessor moves"
    );
    assert_eq!(target.positions, [Vec3::new(0.0, -0.1, 0.0)]);

    let rig = Rig::new(&avatar, None).unwrap();
    let mut pose = Pose::rest(&avatar);
    let mut f = face();
    f.mouth.open = 0.75;
    rig.apply(&avatar, &f, &mut pose);
    assert_eq!(pose.weights[0], [0.75]);
    // A shape in the frame wins over the derived value.
    f.shapes.insert("jawOpen".into(), 0.2);
    rig.apply(&avatar, &f, &mut pose);
    assert_eq!(pose.weights[0], [0.2]);

    let prim = &mesh.primitives[0];
    let mut morpher = Morpher::new(prim);
    // Only vertex 1 moves: the range to upload again is that vertex.
    assert_eq!(morpher.update(prim, &[0.5]), Some(1..2));
    assert!(morpher.positions[1].abs_diff_eq(Vec3::new(0.0, 0.75, 0.1), 1e-6));
    assert_eq!(morpher.positions[0], prim.positions[0]);
    assert_eq!(
        morpher.update(prim, &[0.5]),
        None,
        "same weights: nothing to do"
    );
    assert_eq!(morpher.update(prim, &[0.0]), Some(1..2), "restored");
    assert_eq!(morpher.positions[..], prim.positions[..], "back to rest");
}

#[test]
fn default_head_mapping_turns_the_head_about_the_avatars_own_axes() {
    let avatar = Avatar::load(&common::tiny_gltf(), &HashMap::new()).unwrap();
    let rig = Rig::new(&avatar, None).unwrap();
    assert_eq!(find_bone(&avatar, Role::Head), Some(2));
    assert_eq!(find_bone(&avatar, Role::Neck), Some(1));
    let mut pose = Pose::rest(&avatar);
    let mut f = face();
    f.head.yaw = 0.4;
    rig.apply(&avatar, &f, &mut pose);
    let rest = world_matrices(&avatar, &Pose::rest(&avatar).rotations, Mat4::IDENTITY);
    let posed = world_matrices(&avatar, &pose.rotations, Mat4::IDENTITY);
    // World rotation of the head = Ry(0.4) · rest world rotation, whatever the bones' frames.
    let (_, rest_rot, _) = rest[2].to_scale_rotation_translation();
    let (_, posed_rot, _) = posed[2].to_scale_rotation_translation();
    let expected = Quat::from_rotation_y(0.4) * rest_rot;
    assert!(
        posed_rot.dot(expected).abs() > 0.9999,
        "{posed_rot:?} vs {expected:?}"
    );
}

#[test]
fn simple_skin_joint_matrices_match_hand_computed() {
    let avatar = load_file(&Path::new(SAMPLES).join("simple_skin/simple_skin.gltf")).unwrap();
    assert_eq!(avatar.skins[0].joints, [1, 2]);
    let ibm = Mat4::from_translation(Vec3::new(-0.5, -1.0, 0.0));
    assert_mat_eq(
        avatar.skins[0].inverse_bind_matrices[1],
        ibm,
        "IBM from the file",
    );
    let mut pose = Pose::rest(&avatar);
    let angle = 50f32.to_radians();
    pose.rotations[2] = Quat::from_rotation_z(angle);
    let world = world_matrices(&avatar, &pose.rotations, Mat4::IDENTITY);
    let joints = joint_matrices(&avatar, 0, &world);
    // Mesh node at the origin, joint 1 at (0,1,0), joint 2 its child rotated about Z.
    let j1 = Mat4::from_translation(Vec3::Y) * ibm;
    let j2 = Mat4::from_translation(Vec3::Y) * Mat4::from_rotation_z(angle) * ibm;
    assert_mat_eq(joints[0], j1, "joint 1");
    assert_mat_eq(joints[1], j2, "joint 2");
    // Vertex 9 = (1, 2, 0) is weighted to joint 2 only (the top of the strip).
    let prim = &avatar.meshes[0].primitives[0];
    assert_eq!(prim.positions[9], Vec3::new(1.0, 2.0, 0.0));
    let skinned = kamen_avatar::skeleton::skin_positions(&avatar, 0, 0, &prim.positions, &world);
    let w = prim.weights[9];
    let by_hand = (j1 * w[0] + j2 * w[1]).transform_point3(prim.positions[9]);
    assert!(
        skinned[9].abs_diff_eq(by_hand, 1e-5),
        "{:?} vs {by_hand:?}",
        skinned[9]
    );
    assert!(
        skinned[9].distance(prim.positions[9]) > 0.3,
        "the top of the strip bends"
    );
}

#[test]
fn animated_morph_cube_with_external_bin() {
    let path =
        Path::new(SAMPLES).join("glTF-Sample-Models/AnimatedMorphCube-glTF/AnimatedMorphCube.gltf");
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(external_uris(&bytes).unwrap(), ["AnimatedMorphCube.bin"]);
    assert!(matches!(
        Avatar::load(&bytes, &HashMap::new()),
        Err(LoadError::MissingResource(uri)) if uri == "AnimatedMorphCube.bin"
    ));
    let avatar = load_file(&path).unwrap();
    // This copy has no `extras.targetNames`: the targets get positional names.
    assert_eq!(avatar.meshes[0].target_names, ["target0", "target1"]);
    let prim = &avatar.meshes[0].primitives[0];
    assert_eq!(prim.targets.len(), 2);
    assert!(prim.targets.iter().all(|t| !t.vertices.is_empty()));
}

#[test]
fn valid_plain_avatars_load_with_65_mapped_morphs() {
    for name in [
        "valid_white_m_1_casual.plain.glb",
        "valid_asian_f_1_default.plain.glb",
    ] {
        let avatar = load_file(&kamen_testdata::avatar_path(name)).unwrap();
        let (mi, head) = avatar
            .meshes
            .iter()
            .enumerate()
            .find(|(_, m)| m.name == "H_DDS_HighRes")
            .expect("head mesh");
        assert_eq!(head.target_names.len(), 65, "{name}");
        assert!(
            avatar
                .images
                .iter()
                .all(|i| i.width > 0 && i.rgba.len() == (i.width * i.height * 4) as usize)
        );
        assert!(!avatar.images.is_empty(), "WebP textures decoded");
        assert!(avatar.skins.iter().all(|s| s.joints.len() >= 84));
        let rig = Rig::new(&avatar, None).unwrap();
        let target = |n: &str| head.target_names.iter().position(|t| t == n).unwrap();
        let open = target("h_expressions.MouthOpen_h");
        let blink_l = target("h_expressions.LeyeClose_h");
        let blink_r = target("h_expressions.ReyeClose_h");
        let mut pose = Pose::rest(&avatar);
        let mut f = face();
        f.mouth.open = 0.8;
        f.eyes.blink_l = 1.0;
        rig.apply(&avatar, &f, &mut pose);
        assert_eq!(pose.weights[mi][open], 0.8, "{name}");
        assert_eq!(pose.weights[mi][blink_l], 1.0);
        assert_eq!(pose.weights[mi][blink_r], 0.0);
        assert!(
            rig.summary.iter().any(|s| s.contains("LbrowUp_h")),
            "{:?}",
            rig.summary
        );
        // Head turns, through the conjugated rest frame of a bone under a scaled, rotated Hips.
        let head_node = find_bone(&avatar, Role::Head).unwrap();
        assert_eq!(avatar.nodes[head_node].name, "Head");
        assert_eq!(
            avatar.nodes[find_bone(&avatar, Role::LeftEye).unwrap()].name,
            "LeftEye"
        );
        f.head.yaw = 0.5;
        rig.apply(&avatar, &f, &mut pose);
        assert!(
            pose.rotations[head_node]
                .dot(avatar.nodes[head_node].rotation)
                .abs()
                < 0.999
        );
        // The morph moves real vertices: the sparse open-mouth target is a few thousand.
        let prim = &head.primitives[0];
        let moved = prim.targets[open].vertices.len();
        assert!(moved > 500 && moved < prim.positions.len(), "{moved}");
        let mut morpher = Morpher::new(prim);
        let range = morpher.update(prim, &pose.weights[mi]).unwrap();
        assert!(
            range.len() >= moved && range.len() < prim.positions.len(),
            "{range:?}"
        );
        let changed = morpher
            .positions
            .iter()
            .zip(prim.positions.iter())
            .filter(|(a, b)| a != b)
            .count();
        assert!(changed >= moved / 2, "{changed}");
    }
}

/// Three copies of the VALID head's vertices written in turn, each with only what its ring says
/// is stale, hold the blended vertices whenever drawn from: a first frame with nothing new, the
/// mouth opening and closing while the eyes blink, the brows alone (another span of vertices),
/// then everything back at rest.
#[test]
fn copies_written_in_turn_hold_the_blended_vertices() {
    let avatar = load_file(&kamen_testdata::avatar_path(
        "valid_white_m_1_casual.plain.glb",
    ))
    .unwrap();
    let head = avatar
        .meshes
        .iter()
        .find(|m| m.name == "H_DDS_HighRes")
        .unwrap();
    let prim = &head.primitives[0];
    let target = |n: &str| head.target_names.iter().position(|t| t == n).unwrap();
    let (open, blink, brow) = (
        target("h_expressions.MouthOpen_h"),
        target("h_expressions.LeyeClose_h"),
        target("h_expressions.LbrowUp_h"),
    );
    let mut morpher = Morpher::new(prim);
    let mut ring = CopyRing::new(3);
    let mut copies = vec![prim.positions.to_vec(); 3];
    let mut written = Vec::new();
    for frame in 0..12 {
        let mut weights = vec![0.0; prim.targets.len()];
        if frame < 8 {
            weights[open] = (frame as f32 * 0.7).sin().abs();
            weights[blink] = (frame % 2) as f32;
        } else if frame < 11 {
            weights[brow] = 0.3 * frame as f32 - 2.0;
        }
        if let Some(changed) = morpher.update(prim, &weights) {
            let stale = ring.advance(changed.clone());
            assert!(stale.start <= changed.start && stale.end >= changed.end);
            let copy = &mut copies[ring.current()];
            copy[stale.clone()].copy_from_slice(&morpher.positions[stale.clone()]);
            written.push(stale.len());
        }
        assert_eq!(copies[ring.current()], morpher.positions, "frame {frame}");
    }
    // Each write is a part of the head, not all of it.
    assert!(
        written.iter().all(|&n| n > 0 && n < prim.positions.len()),
        "{written:?}"
    );
    // A copy left behind for frames takes every change since: the first copy's second write.
    let mut lagging = CopyRing::new(2);
    assert_eq!(lagging.advance(10..20), 10..20);
    assert_eq!(lagging.advance(30..40), 10..40);
    assert_eq!(lagging.advance(0..5), 0..40);
    // Nothing moved: the next copy takes only what it lacked.
    assert_eq!(lagging.advance(7..7), 0..5);
}

/// The weight of the target named `name` (in whichever mesh has it).
/// `(mesh, target)` of the morph target `name`.
fn target(avatar: &Avatar, name: &str) -> (usize, usize) {
    avatar
        .meshes
        .iter()
        .enumerate()
        .find_map(|(mi, m)| {
            m.target_names
                .iter()
                .position(|t| t == name)
                .map(|ti| (mi, ti))
        })
        .unwrap_or_else(|| panic!("no morph target {name}"))
}

fn weight(avatar: &Avatar, pose: &Pose, name: &str) -> f32 {
    let (mi, ti) = target(avatar, name);
    pose.weights[mi][ti]
}

/// Drives each ARKit shape alone at 0.7 and returns, per shape, the targets that moved.
fn targets_each_shape_moves(avatar: &Avatar) -> Vec<(&'static str, Vec<String>)> {
    let rig = Rig::new(avatar, None).unwrap();
    kamen_protocol::ARKIT_BLENDSHAPES
        .iter()
        .map(|&shape| {
            let mut f = face();
            f.shapes.insert(shape.into(), 0.7);
            let mut pose = Pose::rest(avatar);
            rig.apply(avatar, &f, &mut pose);
            let moved = avatar
                .meshes
                .iter()
                .zip(&pose.weights)
                .flat_map(|(m, w)| {
                    m.target_names
                        .iter()
                        .zip(w)
                        .filter(|(_, w)| **w != 0.0)
                        .map(|(n, w)| format!("{n}={w}"))
                })
                .collect();
            (shape, moved)
        })
        .collect()
}

#[test]
fn every_arkit_shape_drives_its_own_target_on_kamen_and_its_counterpart_on_valid() {
    let path = kamen_testdata::workspace_root().join("assets/avatars/kamen.glb");
    let kamen = load_file(&path).unwrap();
    for (shape, moved) in targets_each_shape_moves(&kamen) {
        assert_eq!(moved, [format!("{shape}=0.7")], "{shape}");
    }
    let valid = load_file(&kamen_testdata::avatar_path(
        "valid_white_m_1_casual.plain.glb",
    ))
    .unwrap();
    let moved = targets_each_shape_moves(&valid);
    let by_shape = |shape: &str| &moved.iter().find(|(s, _)| *s == shape).unwrap().1;
    for (shape, expected) in [
        (
            "browInnerUp",
            &["h_expressions.RbrowUp_h=0.7", "h_expressions.LbrowUp_h=0.7"][..],
        ),
        ("browOuterUpLeft", &["h_expressions.LLbrowUp_h=0.7"]),
        ("jawLeft", &["h_expressions.Ljaw_h=0.7"]),
        (
            "cheekPuff",
            &["h_expressions.Rblow_h=0.7", "h_expressions.Lblow_h=0.7"],
        ),
        ("tongueOut", &["h_teeth.OutMiddle_tg_h=0.7"]),
    ] {
        assert_eq!(by_shape(shape), expected, "{shape}");
    }
    // VALID has no counterpart for these (its eyes turn on bones; its visemes follow kamen's).
    let unmapped: Vec<&str> = moved
        .iter()
        .filter(|(_, m)| m.is_empty())
        .map(|(s, _)| *s)
        .collect();
    assert_eq!(
        unmapped,
        [
            "eyeLookDownLeft",
            "eyeLookInLeft",
            "eyeLookOutLeft",
            "eyeLookUpLeft",
            "eyeLookDownRight",
            "eyeLookInRight",
            "eyeLookOutRight",
            "eyeLookUpRight",
            "mouthClose",
            "mouthFunnel",
            "mouthStretchLeft",
            "mouthStretchRight",
            "mouthShrugUpper",
            "mouthPressLeft",
            "mouthPressRight",
            "cheekSquintLeft",
            "cheekSquintRight",
        ]
    );
}

#[test]
fn without_a_config_jaw_and_eyelids_follow_morphs_when_the_avatar_has_them_else_bones() {
    // kamen's own avatar has both: Jaw and eyelid joints, and jawOpen / eyeBlink* targets.
    let path = kamen_testdata::workspace_root().join("assets/avatars/kamen.glb");
    let avatar = load_file(&path).unwrap();
    let node = |name: &str| avatar.node_by_name(name).unwrap();
    let driven = |rig: &Rig| -> Vec<String> {
        rig.bones
            .iter()
            .map(|b| avatar.nodes[b.node].name.clone())
            .collect()
    };
    let mut f = face();
    f.mouth.open = 1.0;
    f.eyes.blink_l = 1.0;
    f.eyes.blink_r = 1.0;
    f.head.yaw = 0.4;
    f.eyes.gaze_l = [0.8, 0.0];
    f.eyes.gaze_r = [0.8, 0.0];
    let turned = |pose: &Pose, name: &str| {
        pose.rotations[node(name)].angle_between(avatar.nodes[node(name)].rotation)
    };

    let rig = Rig::new(&avatar, None).unwrap();
    let bones = driven(&rig);
    for name in ["Jaw", "LeftEyelid", "RightEyelid"] {
        assert!(!bones.iter().any(|b| b == name), "{name} driven: {bones:?}");
    }
    let mut pose = Pose::rest(&avatar);
    rig.apply(&avatar, &f, &mut pose);
    for name in ["jawOpen", "eyeBlinkLeft", "eyeBlinkRight"] {
        assert_eq!(weight(&avatar, &pose, name), 1.0, "{name}");
    }
    for name in ["Jaw", "LeftEyelid", "RightEyelid"] {
        assert!(turned(&pose, name) < 1e-6, "{name} moved");
    }
    // Rotation and gaze stay on the bones.
    for name in ["Head", "Neck", "LeftEye", "RightEye"] {
        assert!(turned(&pose, name) > 0.1, "{name} did not turn");
    }

    // The same skeleton without its morph targets: the bones open the jaw and close the lids.
    let mut bare = avatar.clone();
    for mesh in &mut bare.meshes {
        mesh.target_names.clear();
        mesh.default_weights.clear();
        for prim in &mut mesh.primitives {
            prim.targets.clear();
        }
    }
    let rig = Rig::new(&bare, None).unwrap();
    assert!(rig.morphs.is_empty());
    let bones = driven(&rig);
    for name in ["Jaw", "LeftEyelid", "RightEyelid", "Head", "LeftEye"] {
        assert!(
            bones.iter().any(|b| b == name),
            "{name} not driven: {bones:?}"
        );
    }
    let mut pose = Pose::rest(&bare);
    rig.apply(&bare, &f, &mut pose);
    assert!(
        (turned(&pose, "Jaw") - 0.3).abs() < 1e-3,
        "jaw opens 0.3 rad"
    );
    assert!(
        (turned(&pose, "LeftEyelid") - 0.6).abs() < 1e-3,
        "lid closes 0.6 rad"
    );
}

#[test]
fn vrm_look_expressions_take_the_gaze_from_the_eye_bones_and_arkit_eye_looks_follow_it() {
    let path = kamen_testdata::workspace_root().join("assets/avatars/kamen.glb");
    let avatar = load_file(&path).unwrap();
    let target = |name: &str| target(&avatar, name);
    let eye_bones_driven = |rig: &Rig| {
        rig.bones
            .iter()
            .filter(|b| ["LeftEye", "RightEye"].contains(&avatar.nodes[b.node].name.as_str()))
            .count()
    };
    let mut f = face();
    f.eyes.gaze_l = [0.5, -0.3];
    f.eyes.gaze_r = [0.7, -0.5];

    // As a VRM whose lookAt is of type "expression": four look expressions bound to four of
    // kamen.glb's targets (any targets will do: the weights are what is checked).
    let mut vrm = avatar.clone();
    vrm.format = Format::Vrm0;
    let looks = [
        ("lookLeft", "cheekPuff"),
        ("lookRight", "mouthClose"),
        ("lookUp", "browInnerUp"),
        ("lookDown", "mouthPucker"),
    ];
    vrm.expressions = looks
        .iter()
        .map(|&(name, bound)| {
            let (mi, ti) = target(bound);
            kamen_avatar::vrm::Expression {
                name: name.into(),
                binds: vec![(mi, ti, 1.0)],
                ..Default::default()
            }
        })
        .collect();
    let rig = Rig::new(&vrm, None).unwrap();
    assert_eq!(eye_bones_driven(&rig), 0, "{:?}", rig.summary);
    let mut pose = Pose::rest(&vrm);
    rig.apply(&vrm, &f, &mut pose);
    // Mean over the eyes: x 0.6 towards the subject's (and avatar's) left, y 0.4 down.
    let got: Vec<f32> = looks.iter().map(|&(_, t)| weight(&vrm, &pose, t)).collect();
    for (g, want) in got.iter().zip([0.6, 0.0, 0.0, 0.4]) {
        assert!((g - want).abs() < 1e-6, "{looks:?}: {got:?}");
    }

    // The same VRM with look expressions bound to nothing (lookAt type "bone"): the eye bones.
    for e in &mut vrm.expressions {
        e.binds.clear();
    }
    assert_eq!(eye_bones_driven(&Rig::new(&vrm, None).unwrap()), 2);

    // ARKit eyeLook targets without `shapes` in the frame follow the gaze, beside the bones.
    let mut arkit = avatar.clone();
    let renamed = [
        ("eyeWideLeft", "eyeLookOutLeft"),
        ("eyeWideRight", "eyeLookInRight"),
        ("cheekPuff", "eyeLookDownLeft"),
        ("browInnerUp", "eyeLookUpRight"),
    ];
    for (from, to) in renamed {
        let (mi, ti) = target(from);
        arkit.meshes[mi].target_names[ti] = to.into();
    }
    let rig = Rig::new(&arkit, None).unwrap();
    assert_eq!(eye_bones_driven(&rig), 2);
    let mut pose = Pose::rest(&arkit);
    rig.apply(&arkit, &f, &mut pose);
    let got: Vec<f32> = renamed
        .iter()
        .map(|&(_, t)| weight(&arkit, &pose, t))
        .collect();
    for (g, want) in got.iter().zip([0.5, 0.7, 0.3, 0.0]) {
        assert!((g - want).abs() < 1e-6, "{renamed:?}: {got:?}");
    }
}

#[test]
fn texture_transform_and_uv_set_of_the_base_colour_texture() {
    use base64::Engine as _;
    let data_uri = |mime: &str, bytes: &[u8]| {
        format!(
            "data:{mime};base64,{}",
            base64::engine::general_purpose::STANDARD.encode(bytes)
        )
    };
    let mut png = Vec::new();
    image::RgbaImage::from_pixel(2, 1, image::Rgba([255, 0, 0, 255]))
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .unwrap();
    let set1: Vec<u8> = [0.0f32, 0.0, 1.0, 0.0, 0.5, 1.0]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let mut doc: serde_json::Value = serde_json::from_slice(&common::tiny_gltf()).unwrap();
    doc["buffers"].as_array_mut().unwrap().push(
        serde_json::json!({"byteLength": 24, "uri": data_uri("application/octet-stream", &set1)}),
    );
    let views = doc["bufferViews"].as_array_mut().unwrap();
    views.push(serde_json::json!({"buffer": 1, "byteOffset": 0, "byteLength": 24}));
    let view = views.len() - 1;
    let accessors = doc["accessors"].as_array_mut().unwrap();
    accessors.push(
        serde_json::json!({"bufferView": view, "componentType": 5126, "count": 3, "type": "VEC2"}),
    );
    let accessor = accessors.len() - 1;
    let primitive = &mut doc["meshes"][0]["primitives"][0];
    primitive["attributes"]["TEXCOORD_1"] = accessor.into();
    primitive["material"] = 0.into();
    doc["images"] = serde_json::json!([{"uri": data_uri("image/png", &png)}]);
    doc["textures"] = serde_json::json!([{"source": 0}]);
    doc["materials"] = serde_json::json!([{"pbrMetallicRoughness": {"baseColorTexture": {
        "index": 0,
        "extensions": {"KHR_texture_transform":
            {"offset": [0.5, 0.25], "rotation": std::f32::consts::FRAC_PI_2, "scale": [2.0, 3.0], "texCoord": 1}}
    }}}]);
    doc["extensionsUsed"] = serde_json::json!(["KHR_texture_transform"]);
    let avatar = Avatar::load(&serde_json::to_vec(&doc).unwrap(), &HashMap::new()).unwrap();

    let m = &avatar.materials[0];
    assert_eq!(m.base_color_uv_set, 1);
    // The specification's T · R · S on a point: (1, 0) → scaled (2, 0) → rotated a quarter turn
    // (0, 2) → offset (0.5, 2.25).
    let p = m.base_color_transform * Vec3::new(1.0, 0.0, 1.0);
    assert!(
        p.abs_diff_eq(Vec3::new(0.5, 2.25, 1.0), 1e-5),
        "{p:?} {:?}",
        m.base_color_transform
    );
    // The primitive reads TEXCOORD_1.
    let uvs = avatar.meshes[0].primitives[0].uvs.as_ref().unwrap();
    assert_eq!(uvs[..], [[0.0, 0.0], [1.0, 0.0], [0.5, 1.0]]);
}

#[test]
fn broken_files_are_errors_not_panics() {
    let edited = |edit: &dyn Fn(&mut serde_json::Value)| {
        let mut doc: serde_json::Value = serde_json::from_slice(&common::tiny_gltf()).unwrap();
        edit(&mut doc);
        Avatar::load(&serde_json::to_vec(&doc).unwrap(), &HashMap::new())
    };
    let error = |edit: &dyn Fn(&mut serde_json::Value)| match edited(edit) {
        Ok(_) => panic!("loaded"),
        Err(e) => e.to_string(),
    };
    // A sparse accessor (no data of its own) declaring half a billion elements.
    let e = error(&|d| d["accessors"][5]["count"] = 500_000_000.into());
    assert!(
        e.contains("accessor 5: declares 500000000 elements without their data"),
        "{e}"
    );
    // An accessor whose count runs far past its buffer view (and past usize on wasm32).
    let e = error(&|d| d["accessors"][0]["count"] = 3_000_000_000u64.into());
    assert!(
        e.contains("accessor 0: its data runs past the buffer view"),
        "{e}"
    );
    // A morph target with fewer deltas than the primitive has vertices.
    let e = error(&|d| d["accessors"][5]["count"] = 2.into());
    assert!(
        e.contains("morph target 0 POSITION has 2 elements, POSITION has 3"),
        "{e}"
    );

    // An unweighted joint slot may name a joint the skin does not have: it loads, and the
    // head framing ignores it.
    let mut avatar = edited(&|_| {}).unwrap();
    let prim = &mut avatar.meshes[0].primitives[0];
    let mut joints = prim.joints.to_vec();
    joints[0][3] = 200;
    prim.joints = joints.into();
    let head = avatar.node_by_name("Head");
    let placement = Mat4::IDENTITY;
    assert!(kamen_avatar::head_bounds(&avatar, head, placement).is_some());
}

#[test]
fn valid_meshopt_avatar_names_the_missing_extension() {
    let err = load_file(&kamen_testdata::avatar_path("valid_white_m_1_casual.glb")).unwrap_err();
    let text = err.to_string();
    assert!(text.contains("EXT_meshopt_compression"), "{text}");
    assert!(
        !text.starts_with("unsupported required glTF extensions: EXT_texture_webp"),
        "{text}"
    );
    assert!(
        matches!(err, LoadError::UnsupportedExtensions(ref e) if e == &["EXT_meshopt_compression"])
    );
}

#[test]
fn cryptovoxels_vrm0_humanoid_and_facing() {
    let avatar = load_file(&kamen_testdata::avatar_path("cryptovoxels.vrm")).unwrap();
    assert_eq!(avatar.format, Format::Vrm0);
    let head = avatar.humanoid["head"];
    assert_eq!(avatar.nodes[head].name, "Head");
    assert_eq!(
        find_bone(&avatar, Role::Neck),
        Some(avatar.humanoid["neck"])
    );
    // VRM 0.x models face −Z; turned, the toes point to +Z and the avatar's left is +X.
    let world = world_matrices(&avatar, &Pose::rest(&avatar).rotations, Mat4::IDENTITY);
    let at = |bone: &str| world[avatar.humanoid[bone]].transform_point3(Vec3::ZERO);
    assert!(
        at("leftToes").z > at("leftFoot").z + 0.03,
        "{} {}",
        at("leftToes"),
        at("leftFoot")
    );
    assert!(at("leftUpperLeg").x > 0.0 && at("rightUpperLeg").x < 0.0);
    let rig = Rig::new(&avatar, None).unwrap();
    let mut pose = Pose::rest(&avatar);
    let mut f = face();
    f.head.yaw = 0.3;
    rig.apply(&avatar, &f, &mut pose);
    let posed = world_matrices(&avatar, &pose.rotations, Mat4::IDENTITY);
    let (_, rest_rot, _) = world[head].to_scale_rotation_translation();
    let (_, posed_rot, _) = posed[head].to_scale_rotation_translation();
    // Neck 35 % then head 65 %: the head's world rotation is the full yaw.
    let expected = Quat::from_rotation_y(0.3) * rest_rot;
    assert!(
        posed_rot.dot(expected).abs() > 0.9999,
        "{posed_rot:?} vs {expected:?}"
    );
}

#[test]
fn robot_expressive_bones_and_morphs() {
    let avatar = load_file(&kamen_testdata::avatar_path("robot_expressive.glb")).unwrap();
    assert_eq!(avatar.skins.len(), 4);
    let head = find_bone(&avatar, Role::Head).unwrap();
    assert_eq!(avatar.nodes[head].name, "Head");
    let rig = Rig::new(&avatar, None).unwrap();
    let mut pose = Pose::rest(&avatar);
    let mut f = face();
    f.mouth.open = 1.0;
    rig.apply(&avatar, &f, &mut pose);
    let surprised: Vec<f32> = avatar
        .meshes
        .iter()
        .enumerate()
        .filter_map(|(i, m)| {
            m.target_names
                .iter()
                .position(|t| t == "Surprised")
                .map(|t| pose.weights[i][t])
        })
        .collect();
    assert_eq!(surprised, [1.0, 1.0, 1.0]);
}

#[test]
fn name_normalization() {
    use kamen_avatar::mapping::normalize_bone_name;
    use kamen_avatar::morph_names::normalize_morph_name;
    assert_eq!(normalize_bone_name("mixamorig:Head"), "head");
    assert_eq!(normalize_bone_name("Bip001 Head"), "head");
    assert_eq!(normalize_bone_name("J_Bip_C_Head"), "head");
    assert_eq!(normalize_bone_name("Head_end"), "headend");
    assert_eq!(
        normalize_morph_name("h_expressions.LeyeClose_h"),
        "leyeclose"
    );
    assert_eq!(normalize_morph_name("blendShape1.jawOpen"), "jawopen");
}

/// The joint slots a skinning shader must blend: up to the last one any vertex weighs (a
/// weight in `.y` alone still needs two), on the shared avatars as read from their files.
#[test]
fn influences_count_up_to_the_last_weighted_joint_slot() {
    let kamen =
        load_file(&kamen_testdata::workspace_root().join("assets/avatars/kamen.glb")).unwrap();
    let of = |a: &Avatar| -> Vec<u8> {
        a.meshes
            .iter()
            .flat_map(|m| &m.primitives)
            .map(|p| p.influences())
            .collect()
    };
    let kamen_influences = of(&kamen);
    assert!(
        kamen_influences.iter().all(|&n| n == 1 || n == 2),
        "{kamen_influences:?}"
    );
    assert!(kamen_influences.contains(&2), "{kamen_influences:?}");
    let valid = load_file(&kamen_testdata::avatar_path(
        "valid_white_m_1_casual.plain.glb",
    ))
    .unwrap();
    // The body blends four joints; hair, eyes and brows follow one.
    let valid_influences = of(&valid);
    assert_eq!(
        valid_influences.iter().filter(|&&n| n == 4).count(),
        1,
        "{valid_influences:?}"
    );
    assert!(
        valid_influences.iter().filter(|&&n| n == 1).count() >= 4,
        "{valid_influences:?}"
    );
    // Checked against every vertex: no primitive has a weight past its count.
    for p in valid
        .meshes
        .iter()
        .chain(&kamen.meshes)
        .flat_map(|m| &m.primitives)
    {
        let n = p.influences() as usize;
        assert!(p.weights.iter().all(|w| w[n..].iter().all(|&x| x == 0.0)));
    }
    // A weight in the second slot alone needs two; three rounds up to the shader's four.
    let mut p = kamen.meshes[0].primitives[0].clone();
    let slots =
        |w: [f32; 4]| -> std::sync::Arc<[[f32; 4]]> { vec![[1.0, 0.0, 0.0, 0.0], w].into() };
    p.weights = slots([0.0, 1.0, 0.0, 0.0]);
    assert_eq!(p.influences(), 2);
    p.weights = slots([0.5, 0.0, 0.5, 0.0]);
    assert_eq!(p.influences(), 4);
    p.joints = Vec::new().into();
    assert_eq!(p.influences(), 0);
}
