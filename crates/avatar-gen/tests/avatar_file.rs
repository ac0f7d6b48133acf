//! The committed avatar, read back from the .glb: every morph target is a visible deformation
//! of the right region, and every joint moves the vertices it should (CPU skinning).

mod support;

use glam::{Quat, Vec3};
use kamen_protocol::ARKIT_BLENDSHAPES;
use support::{Model, load};

/// Landmarks found in the file itself.
struct Landmarks {
    left_eye: Vec3,
    right_eye: Vec3,
    /// Middle of the mouth line.
    mouth: Vec3,
    /// The lowest point of the chin on the mid-line.
    chin: Vec3,
}

fn landmarks(model: &Model) -> Landmarks {
    let teeth: Vec<Vec3> = model
        .primitives_of("Teeth")
        .flat_map(|p| p.positions.iter().copied())
        .collect();
    let mouth_y = teeth.iter().map(|p| p.y).sum::<f32>() / teeth.len() as f32;
    let skin = &model
        .primitives_of("Skin")
        .next()
        .expect("face skin")
        .positions;
    let mouth = skin
        .iter()
        .filter(|p| p.x.abs() < 0.002 && (p.y - mouth_y).abs() < 0.004)
        .copied()
        .max_by(|a, b| a.z.total_cmp(&b.z))
        .expect("lips on the mid-line");
    let chin = skin
        .iter()
        .filter(|p| p.x.abs() < 0.003 && p.z > mouth.z - 0.03)
        .copied()
        .min_by(|a, b| a.y.total_cmp(&b.y))
        .expect("chin");
    Landmarks {
        left_eye: model.node_position("LeftEye"),
        right_eye: model.node_position("RightEye"),
        mouth: Vec3::new(0.0, mouth_y, mouth.z),
        chin,
    }
}

fn face(model: &Model) -> impl Iterator<Item = &support::Primitive> {
    model.primitives.iter().filter(|p| p.mesh == "Face")
}

/// What a target must do: where the vertices it moves are, which way they go on average.
struct Expectation {
    target: &'static str,
    /// Every vertex displaced by more than 0.5 mm lies here.
    region: fn(&Landmarks, Vec3) -> bool,
    /// The displacement-weighted mean motion points this way (within 60°).
    direction: Vec3,
    /// The largest displacement is at least this (metres).
    at_least: f32,
}

fn expectations() -> Vec<Expectation> {
    let e = |target, region, direction, at_least| Expectation {
        target,
        region,
        direction,
        at_least,
    };
    let lower_face: fn(&Landmarks, Vec3) -> bool = |l, p| p.y < l.left_eye.y - 0.015;
    let near_mouth: fn(&Landmarks, Vec3) -> bool = |l, p| (p - l.mouth).length() < 0.035;
    let near_left_eye: fn(&Landmarks, Vec3) -> bool = |l, p| (p - l.left_eye).length() < 0.03;
    let near_right_eye: fn(&Landmarks, Vec3) -> bool = |l, p| (p - l.right_eye).length() < 0.03;
    // A squint rolls the lower lid up over the front of the eyeball.
    let squint = Vec3::new(0.0, 0.5, 1.0).normalize();
    // The left (+X) or right half of the lower face, a little over the mid-line.
    let left_lower: fn(&Landmarks, Vec3) -> bool =
        |l, p| p.x > -0.012 && p.y < l.left_eye.y - 0.015;
    let right_lower: fn(&Landmarks, Vec3) -> bool =
        |l, p| p.x < 0.012 && p.y < l.left_eye.y - 0.015;
    let left_mouth: fn(&Landmarks, Vec3) -> bool =
        |l, p| p.x > -0.012 && (p - l.mouth).length() < 0.035;
    let right_mouth: fn(&Landmarks, Vec3) -> bool =
        |l, p| p.x < 0.012 && (p - l.mouth).length() < 0.035;
    // The cheek and the lower lid above it, on one side.
    let left_cheek: fn(&Landmarks, Vec3) -> bool =
        |l, p| p.x > 0.005 && p.y < l.left_eye.y + 0.005 && p.y > l.mouth.y;
    let right_cheek: fn(&Landmarks, Vec3) -> bool =
        |l, p| p.x < -0.005 && p.y < l.right_eye.y + 0.005 && p.y > l.mouth.y;
    let left_nose: fn(&Landmarks, Vec3) -> bool =
        |l, p| p.x > -0.008 && p.x < 0.035 && p.y > l.mouth.y && p.y < l.left_eye.y;
    let right_nose: fn(&Landmarks, Vec3) -> bool =
        |l, p| p.x < 0.008 && p.x > -0.035 && p.y > l.mouth.y && p.y < l.right_eye.y;
    vec![
        e("eyeBlinkLeft", near_left_eye, Vec3::NEG_Y, 0.006),
        e("eyeLookDownLeft", near_left_eye, Vec3::NEG_Y, 0.002),
        e("eyeLookInLeft", near_left_eye, Vec3::NEG_X, 0.001),
        e("eyeLookOutLeft", near_left_eye, Vec3::X, 0.001),
        e("eyeLookUpLeft", near_left_eye, Vec3::Y, 0.0015),
        e("eyeSquintLeft", near_left_eye, squint, 0.002),
        e(
            "eyeWideLeft",
            |l, p| (p - l.left_eye).length() < 0.035,
            Vec3::Y,
            0.002,
        ),
        e("eyeBlinkRight", near_right_eye, Vec3::NEG_Y, 0.006),
        e("eyeLookDownRight", near_right_eye, Vec3::NEG_Y, 0.002),
        e("eyeLookInRight", near_right_eye, Vec3::X, 0.001),
        e("eyeLookOutRight", near_right_eye, Vec3::NEG_X, 0.001),
        e("eyeLookUpRight", near_right_eye, Vec3::Y, 0.0015),
        e("eyeSquintRight", near_right_eye, squint, 0.002),
        e(
            "eyeWideRight",
            |l, p| (p - l.right_eye).length() < 0.035,
            Vec3::Y,
            0.002,
        ),
        e("jawForward", lower_face, Vec3::Z, 0.004),
        e("jawLeft", lower_face, Vec3::X, 0.004),
        e("jawRight", lower_face, Vec3::NEG_X, 0.004),
        e("jawOpen", lower_face, Vec3::NEG_Y, 0.01),
        e("mouthClose", near_mouth, Vec3::Y, 0.005),
        e("mouthFunnel", near_mouth, Vec3::Z, 0.004),
        e("mouthPucker", near_mouth, Vec3::Z, 0.004),
        e("mouthLeft", near_mouth, Vec3::X, 0.003),
        e("mouthRight", near_mouth, Vec3::NEG_X, 0.003),
        e(
            "mouthSmileLeft",
            |l, p| p.x > -0.012 && p.y < l.left_eye.y,
            Vec3::Y,
            0.004,
        ),
        e(
            "mouthSmileRight",
            |l, p| p.x < 0.012 && p.y < l.right_eye.y,
            Vec3::Y,
            0.004,
        ),
        e("mouthFrownLeft", left_lower, Vec3::NEG_Y, 0.003),
        e("mouthFrownRight", right_lower, Vec3::NEG_Y, 0.003),
        e("mouthDimpleLeft", left_lower, Vec3::NEG_Z, 0.002),
        e("mouthDimpleRight", right_lower, Vec3::NEG_Z, 0.002),
        e("mouthStretchLeft", left_lower, Vec3::X, 0.003),
        e("mouthStretchRight", right_lower, Vec3::NEG_X, 0.003),
        e("mouthRollLower", near_mouth, Vec3::NEG_Z, 0.002),
        e("mouthRollUpper", near_mouth, Vec3::NEG_Z, 0.002),
        e("mouthShrugLower", lower_face, Vec3::Y, 0.002),
        e("mouthShrugUpper", near_mouth, Vec3::Y, 0.002),
        e("mouthPressLeft", left_mouth, Vec3::NEG_Z, 0.0015),
        e("mouthPressRight", right_mouth, Vec3::NEG_Z, 0.0015),
        e("mouthLowerDownLeft", left_lower, Vec3::NEG_Y, 0.003),
        e("mouthLowerDownRight", right_lower, Vec3::NEG_Y, 0.003),
        e("mouthUpperUpLeft", left_mouth, Vec3::Y, 0.003),
        e("mouthUpperUpRight", right_mouth, Vec3::Y, 0.003),
        e(
            "browDownLeft",
            |l, p| p.x > -0.003 && p.y > l.left_eye.y - 0.012,
            Vec3::NEG_Y,
            0.0025,
        ),
        e(
            "browDownRight",
            |l, p| p.x < 0.003 && p.y > l.right_eye.y - 0.012,
            Vec3::NEG_Y,
            0.0025,
        ),
        e(
            "browInnerUp",
            |l, p| p.y > l.left_eye.y - 0.005 && p.x.abs() < 0.04,
            Vec3::Y,
            0.003,
        ),
        e(
            "browOuterUpLeft",
            |l, p| p.x > 0.015 && p.y > l.left_eye.y - 0.01,
            Vec3::Y,
            0.003,
        ),
        e(
            "browOuterUpRight",
            |l, p| p.x < -0.015 && p.y > l.right_eye.y - 0.01,
            Vec3::Y,
            0.003,
        ),
        e(
            "cheekPuff",
            |l, p| p.y < l.left_eye.y && p.y > l.chin.y,
            Vec3::Z,
            0.004,
        ),
        e("cheekSquintLeft", left_cheek, Vec3::Y, 0.002),
        e("cheekSquintRight", right_cheek, Vec3::Y, 0.002),
        e("noseSneerLeft", left_nose, Vec3::Y, 0.002),
        e("noseSneerRight", right_nose, Vec3::Y, 0.002),
        e(
            "tongueOut",
            |l, p| (p - l.mouth).length() < 0.05,
            Vec3::Z,
            0.015,
        ),
        e("aa", lower_face, Vec3::NEG_Y, 0.008),
        e("ih", lower_face, Vec3::NEG_Y, 0.003),
        e("ou", lower_face, Vec3::Z, 0.004),
        e("ee", lower_face, Vec3::NEG_Y, 0.003),
        e("oh", lower_face, Vec3::NEG_Y, 0.005),
    ]
}

#[test]
fn the_first_targets_are_the_52_arkit_blendshapes_in_order() {
    let model = load();
    assert_eq!(&model.target_names[..52], &ARKIT_BLENDSHAPES[..]);
    assert_eq!(&model.target_names[52..], ["aa", "ih", "ou", "ee", "oh"]);
}

#[test]
fn face_mesh_has_every_target_and_other_meshes_none() {
    let model = load();
    let expected: Vec<&str> = expectations().iter().map(|e| e.target).collect();
    assert_eq!(model.target_names, expected, "targetNames in mesh.extras");
    for prim in &model.primitives {
        let targets = if prim.mesh == "Face" {
            expected.len()
        } else {
            0
        };
        assert_eq!(
            prim.targets.len(),
            targets,
            "{} / {}",
            prim.mesh,
            prim.material
        );
    }
}

#[test]
fn every_morph_target_is_a_visible_deformation_of_its_region() {
    let model = load();
    let l = landmarks(&model);
    let mut report = Vec::new();
    for e in expectations() {
        let t = model.target_index(e.target);
        let mut largest = 0.0_f32;
        let mut mean = Vec3::ZERO;
        let mut moved = 0;
        for prim in face(&model) {
            for (p, d) in prim.positions.iter().zip(&prim.targets[t]) {
                let len = d.length();
                largest = largest.max(len);
                if len > 0.0005 {
                    moved += 1;
                    mean += *d;
                    assert!(
                        (e.region)(&l, *p),
                        "{} moves {:.1} mm a vertex outside its region: {p} ({})",
                        e.target,
                        len * 1e3,
                        prim.material
                    );
                }
            }
        }
        assert!(
            largest >= e.at_least,
            "{}: largest displacement {:.2} mm < {:.2} mm",
            e.target,
            largest * 1e3,
            e.at_least * 1e3
        );
        let cos = mean.normalize().dot(e.direction);
        assert!(
            cos > 0.5,
            "{}: mean motion {mean} is not along {}",
            e.target,
            e.direction
        );
        report.push(format!("{} {:.1}mm/{moved}", e.target, largest * 1e3));
    }
    println!(
        "largest displacement / vertices moved: {}",
        report.join(", ")
    );
}

/// Largest displacement of `target` among the vertices `select` picks.
fn largest_where(
    model: &Model,
    target: &str,
    select: impl Fn(&support::Primitive, Vec3) -> bool,
) -> f32 {
    let t = model.target_index(target);
    face(model)
        .flat_map(|prim| {
            prim.positions
                .iter()
                .zip(&prim.targets[t])
                .filter(|(p, _)| select(prim, **p))
                .map(|(_, d)| d.length())
                .collect::<Vec<_>>()
        })
        .fold(0.0, f32::max)
}

#[test]
fn one_sided_targets_leave_the_other_side_alone() {
    let model = load();
    for (target, sign) in [
        ("eyeBlinkLeft", 1.0),
        ("eyeBlinkRight", -1.0),
        ("eyeWideLeft", 1.0),
        ("eyeWideRight", -1.0),
        ("browOuterUpLeft", 1.0),
        ("browOuterUpRight", -1.0),
        ("mouthSmileLeft", 1.0),
        ("mouthSmileRight", -1.0),
        ("eyeLookDownLeft", 1.0),
        ("eyeLookDownRight", -1.0),
        ("eyeLookUpLeft", 1.0),
        ("eyeLookUpRight", -1.0),
        ("eyeLookInLeft", 1.0),
        ("eyeLookInRight", -1.0),
        ("eyeLookOutLeft", 1.0),
        ("eyeLookOutRight", -1.0),
        ("eyeSquintLeft", 1.0),
        ("eyeSquintRight", -1.0),
        ("mouthFrownLeft", 1.0),
        ("mouthFrownRight", -1.0),
        ("mouthDimpleLeft", 1.0),
        ("mouthDimpleRight", -1.0),
        ("mouthPressLeft", 1.0),
        ("mouthPressRight", -1.0),
        ("mouthLowerDownLeft", 1.0),
        ("mouthLowerDownRight", -1.0),
        ("mouthUpperUpLeft", 1.0),
        ("mouthUpperUpRight", -1.0),
        ("cheekSquintLeft", 1.0),
        ("cheekSquintRight", -1.0),
        ("noseSneerLeft", 1.0),
        ("noseSneerRight", -1.0),
    ] {
        let own = largest_where(&model, target, |_, p| p.x * sign > 0.012);
        let other = largest_where(&model, target, |_, p| p.x * sign < -0.012);
        assert!(
            other < 0.2 * own,
            "{target}: {:.2} mm on the other side vs {:.2} mm on its own",
            other * 1e3,
            own * 1e3
        );
    }
}

#[test]
fn jaw_open_drops_the_chin_and_lower_lip_not_the_upper_lip() {
    let model = load();
    let l = landmarks(&model);
    let t = model.target_index("jawOpen");
    let skin = model.primitives_of("Skin").next().expect("face skin");
    let delta_near = |point: Vec3| {
        let (i, _) = skin
            .positions
            .iter()
            .enumerate()
            .min_by(|a, b| (*a.1 - point).length().total_cmp(&(*b.1 - point).length()))
            .expect("vertices");
        skin.targets[t][i]
    };
    let chin = delta_near(l.chin);
    assert!(chin.y < -0.008, "chin moves {chin}");
    let lower_lip = delta_near(l.mouth - Vec3::Y * 0.004);
    assert!(lower_lip.y < -0.008, "lower lip moves {lower_lip}");
    let upper_lip = delta_near(l.mouth + Vec3::Y * 0.004);
    assert!(upper_lip.length() < 0.001, "upper lip moves {upper_lip}");
    // The blink of the upper lid really covers the eye: its edge comes down past the eye centre.
    let blink = model.target_index("eyeBlinkLeft");
    let lowest_closed_lid = face(&model)
        .flat_map(|p| p.positions.iter().zip(&p.targets[blink]))
        .filter(|(_, d)| d.length() > 0.004)
        .map(|(p, d)| (*p + *d).y)
        .fold(f32::MAX, f32::min);
    assert!(
        lowest_closed_lid < l.left_eye.y,
        "closed lid edge at {lowest_closed_lid}"
    );
}

/// Distances each vertex moves when `joint` turns by `rotation`.
fn joint_motion(model: &Model, joint: &str, rotation: Quat) -> Vec<Vec<f32>> {
    model
        .skinned(joint, rotation)
        .iter()
        .zip(&model.primitives)
        .map(|(posed, prim)| {
            posed
                .iter()
                .zip(&prim.positions)
                .map(|(a, b)| (*a - *b).length())
                .collect()
        })
        .collect()
}

/// Motions of the vertices `select` picks (mesh, material, rest position).
fn motions_of(
    model: &Model,
    motion: &[Vec<f32>],
    select: impl Fn(&str, &str, Vec3) -> bool,
) -> Vec<f32> {
    model
        .primitives
        .iter()
        .zip(motion)
        .flat_map(|(prim, m)| {
            prim.positions
                .iter()
                .zip(m)
                .filter(|(p, _)| select(&prim.mesh, &prim.material, **p))
                .map(|(_, d)| *d)
                .collect::<Vec<_>>()
        })
        .collect()
}

fn largest_motion(
    model: &Model,
    motion: &[Vec<f32>],
    select: impl Fn(&str, &str, Vec3) -> bool,
) -> f32 {
    motions_of(model, motion, select)
        .into_iter()
        .fold(0.0, f32::max)
}

fn smallest_motion(
    model: &Model,
    motion: &[Vec<f32>],
    select: impl Fn(&str, &str, Vec3) -> bool,
) -> f32 {
    let motions = motions_of(model, motion, select);
    assert!(!motions.is_empty(), "the selection picks some vertices");
    motions.into_iter().fold(f32::MAX, f32::min)
}

#[test]
fn skin_weights_are_normalised_and_bind_pose_is_rest() {
    let model = load();
    for prim in &model.primitives {
        for (j, w) in prim.joints.iter().zip(&prim.weights) {
            let sum: f32 = w.iter().sum();
            assert!((sum - 1.0).abs() < 1e-4, "weights sum to {sum}");
            assert!(j.iter().all(|&j| (j as usize) < model.joint_names.len()));
        }
    }
    let still = joint_motion(&model, "Head", Quat::IDENTITY);
    assert!(
        still.iter().flatten().all(|&d| d < 1e-5),
        "rest pose reproduces the mesh"
    );
}

#[test]
fn jaw_moves_the_chin_and_lower_teeth_not_the_forehead() {
    let model = load();
    let l = landmarks(&model);
    let m = joint_motion(&model, "Jaw", Quat::from_rotation_x(0.3));
    let chin = largest_motion(&model, &m, |_, mat, p| {
        mat == "Skin" && (p - l.chin).length() < 0.004
    });
    assert!(chin > 0.01, "chin moves {chin}");
    let forehead = largest_motion(&model, &m, |mesh, _, p| {
        mesh == "Face" && p.y > l.left_eye.y + 0.005
    });
    assert!(forehead < 1e-5, "forehead moves {forehead}");
    let lower_teeth = smallest_motion(&model, &m, |_, mat, p| {
        mat == "Teeth" && p.y < l.mouth.y - 0.001
    });
    let upper_teeth = largest_motion(&model, &m, |_, mat, p| {
        mat == "Teeth" && p.y > l.mouth.y + 0.001
    });
    assert!(
        lower_teeth > 0.005 && upper_teeth < 1e-5,
        "teeth {lower_teeth} / {upper_teeth}"
    );
}

#[test]
fn eye_joints_turn_their_own_eyeball() {
    let model = load();
    for (joint, sign) in [("LeftEye", 1.0), ("RightEye", -1.0)] {
        let centre = model.node_position(joint);
        let m = joint_motion(&model, joint, Quat::from_rotation_y(0.3));
        let iris = smallest_motion(&model, &m, |_, mat, p| {
            mat == "Eye" && p.x * sign > 0.0 && p.z > centre.z + 0.014
        });
        assert!(
            iris > 0.003,
            "{joint}: the front of its eyeball moves {iris}"
        );
        let other = largest_motion(&model, &m, |_, mat, p| mat == "Eye" && p.x * sign < 0.0);
        let skin = largest_motion(&model, &m, |_, mat, _| mat == "Skin");
        assert!(
            other < 1e-6 && skin < 1e-6,
            "{joint} moves the other eye {other} or skin {skin}"
        );
    }
}

#[test]
fn eyelid_joints_move_their_own_upper_lid() {
    let model = load();
    for (joint, sign) in [("LeftEyelid", 1.0), ("RightEyelid", -1.0)] {
        let centre = model.node_position(joint);
        // The lids are shells just outside the eyeball.
        let eyeball = model
            .primitives_of("Eye")
            .flat_map(|p| p.positions.iter())
            .filter(|p| p.x * sign > 0.0)
            .map(|p| (*p - centre).length())
            .fold(0.0, f32::max);
        let on_lid = move |p: Vec3, upper: bool| {
            let r = (p - centre).length();
            let above = if upper {
                p.y > centre.y + 0.004
            } else {
                p.y < centre.y - 0.004
            };
            r > eyeball + 0.0005 && r < eyeball + 0.002 && p.z > centre.z + 0.008 && above
        };
        let m = joint_motion(&model, joint, Quat::from_rotation_x(0.6));
        let upper = largest_motion(&model, &m, |_, mat, p| mat == "Skin" && on_lid(p, true));
        let lashes = smallest_motion(&model, &m, |_, mat, p| mat == "Lash" && p.x * sign > 0.0);
        assert!(
            upper > 0.008 && lashes > 0.004,
            "{joint}: lid {upper}, lashes {lashes}"
        );
        let lower = largest_motion(&model, &m, |_, mat, p| mat == "Skin" && on_lid(p, false));
        let other_side = largest_motion(&model, &m, |_, _, p| p.x * sign < 0.0);
        let eyeball = largest_motion(&model, &m, |_, mat, _| mat == "Eye");
        assert!(
            lower < 1e-6 && other_side < 1e-6 && eyeball < 1e-6,
            "{joint} moves lower lid {lower}, other side {other_side}, eyeball {eyeball}"
        );
    }
}

/// Largest distance between where `joint` turning by `rotation` puts the head's vertices
/// (meshes Face, Eyes, Hair) and where a rigid turn about the joint would.
fn head_rigidity_error(model: &Model, joint: &str, rotation: Quat) -> f32 {
    let pivot = model.node_position(joint);
    model
        .skinned(joint, rotation)
        .iter()
        .zip(&model.primitives)
        .filter(|(_, prim)| matches!(prim.mesh.as_str(), "Face" | "Eyes" | "Hair"))
        .flat_map(|(posed, prim)| {
            posed
                .iter()
                .zip(&prim.positions)
                .map(|(a, p)| (*a - (pivot + rotation * (*p - pivot))).length())
                .collect::<Vec<_>>()
        })
        .fold(0.0, f32::max)
}

#[test]
fn head_carries_everything_above_the_neck() {
    let model = load();
    let turn = Quat::from_rotation_y(0.3) * Quat::from_rotation_x(0.2);
    let error = head_rigidity_error(&model, "Head", turn);
    assert!(error < 1e-5, "head parts stray {error} m from a rigid turn");
    let m = joint_motion(&model, "Head", turn);
    let face = largest_motion(&model, &m, |mesh, _, _| mesh == "Face");
    let clothes = largest_motion(&model, &m, |_, mat, _| mat == "Hoodie" || mat == "Accent");
    assert!(
        face > 0.03 && clothes < 1e-6,
        "face moves {face}, hoodie {clothes}"
    );
}

#[test]
fn neck_carries_head_and_neck_not_the_shoulders() {
    let model = load();
    let neck = model.node_position("Neck");
    let turn = Quat::from_rotation_y(0.4);
    let error = head_rigidity_error(&model, "Neck", turn);
    assert!(
        error < 1e-5,
        "head parts stray {error} m from a rigid turn about the neck"
    );
    let m = joint_motion(&model, "Neck", turn);
    let mid_neck = smallest_motion(&model, &m, |mesh, mat, p| {
        mesh == "Body" && mat == "Skin" && (p.y - (neck.y + 0.04)).abs() < 0.01
    });
    assert!(
        mid_neck > 0.005,
        "the neck's skin moves at least {mid_neck}"
    );
    let shoulders = largest_motion(&model, &m, |_, mat, _| mat == "Hoodie" || mat == "Accent");
    assert!(shoulders < 1e-6, "the shoulders move {shoulders}");
}

/// Face-parameter paths a config's `from` may name (the avatar contract).
fn is_face_parameter(path: &str) -> bool {
    const FIXED: [&str; 23] = [
        "head.yaw",
        "head.pitch",
        "head.roll",
        "head.x",
        "head.y",
        "head.z",
        "eyes.blink_l",
        "eyes.blink_r",
        "eyes.gaze_l.x",
        "eyes.gaze_l.y",
        "eyes.gaze_r.x",
        "eyes.gaze_r.y",
        "mouth.open",
        "mouth.wide",
        "mouth.smile_l",
        "mouth.smile_r",
        "mouth.visemes.a",
        "mouth.visemes.i",
        "mouth.visemes.u",
        "mouth.visemes.e",
        "mouth.visemes.o",
        "brows.up_l",
        "brows.up_r",
    ];
    const LEGACY: [&str; 10] = [
        "gap", "rot", "nod", "turn", "blinkL", "blinkR", "eye_L_H", "eye_R_H", "eye_L_V", "eye_R_V",
    ];
    FIXED.contains(&path)
        || path
            .strip_prefix("shapes.")
            .is_some_and(|s| ARKIT_BLENDSHAPES.contains(&s))
        || path
            .strip_prefix("legacy.")
            .is_some_and(|s| LEGACY.contains(&s))
}

fn read_config(name: &str) -> serde_json::Value {
    let path = support::repo_root().join("configs").join(name);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn kamen_format_configs_name_real_joints_targets_and_parameters() {
    let model = load();
    let mut driven = std::collections::BTreeSet::new();
    for name in ["kamen.json", "kamen.visemes.json"] {
        let config = read_config(name);
        assert_eq!(config["kamen_config"], 1, "{name}");
        for bone in config["bones"].as_array().expect("bones") {
            let node = bone["node"].as_str().expect("node");
            assert!(
                model.joint_names.iter().any(|j| j == node),
                "{name}: no joint {node}"
            );
            let axis = bone["axis"].as_str().expect("axis");
            assert!(
                ["x", "y", "z", "-x", "-y", "-z"].contains(&axis),
                "{name}: axis {axis}"
            );
            let from = bone["from"].as_str().expect("from");
            assert!(is_face_parameter(from), "{name}: unknown parameter {from}");
        }
        for morph in config["morphs"].as_array().expect("morphs") {
            let target = morph["target"].as_str().expect("target");
            model.target_index(target);
            driven.insert(target.to_string());
            let from = morph["from"].as_str().expect("from");
            assert!(is_face_parameter(from), "{name}: unknown parameter {from}");
        }
    }
    let undriven: Vec<&String> = model
        .target_names
        .iter()
        .filter(|t| !driven.contains(*t))
        .collect();
    assert!(
        undriven.is_empty(),
        "targets no config drives: {undriven:?}"
    );
}

#[test]
fn thesis_config_names_real_joints_and_every_value() {
    let model = load();
    let config = read_config("kamen.thesis.json");
    let bones = &config["bones"];
    for key in [
        "bone_jaw",
        "bone_head",
        "bone_eye_L",
        "bone_eye_R",
        "bone_eyelid_L",
        "bone_eyelid_R",
    ] {
        let node = bones[key].as_str().unwrap_or_else(|| panic!("bones.{key}"));
        assert!(
            model.joint_names.iter().any(|j| j == node),
            "bones.{key}: no joint {node}"
        );
    }
    for group in ["multipliers", "offsets"] {
        for key in [
            "jaw",
            "head_rot",
            "head_nod",
            "head_turn",
            "eye_L_V",
            "eye_L_H",
            "eye_R_V",
            "eye_R_H",
        ] {
            assert!(bones[group][key].is_number(), "bones.{group}.{key}");
        }
    }
    assert_eq!(bones["axis"]["eye_H"], "y");
    assert_eq!(bones["axis"]["eye_V"], "x");
    for key in ["x", "y", "z"] {
        assert!(config["camera_position"][key].is_number());
    }
    assert!(config["scale_factor"].is_number() && config["camera_offsetY"].is_number());
}

#[test]
fn every_strand_joint_bends_its_own_lock_or_drawstring_only() {
    let model = load();
    let strands: Vec<&String> = model
        .joint_names
        .iter()
        .filter(|n| n.ends_with("_0"))
        .filter(|n| {
            ["Fringe", "SideLock", "Ahoge", "Drawstring"]
                .iter()
                .any(|p| n.starts_with(p))
        })
        .collect();
    assert_eq!(strands.len(), 9 + 4 + 1 + 2, "{strands:?}");
    for root in strands {
        let name = root.trim_end_matches("_0");
        let material = if name.starts_with("Drawstring") {
            "Accent"
        } else {
            "Hair"
        };
        let pivot = model.node_position(root);
        // Turning the root joint swings the whole strand (at most 0.35 m long) about its root…
        let m = joint_motion(&model, root, Quat::from_rotation_x(0.4));
        let moved = largest_motion(&model, &m, |_, _, _| true);
        assert!(moved > 0.01, "{root} swings its strand {moved}");
        let elsewhere = largest_motion(&model, &m, |_, mat, p| {
            mat != material || (p - pivot).length() > 0.36
        });
        assert!(elsewhere < 1e-6, "{root} moves something else {elsewhere}");
        // …and its second joint only the part of it beyond.
        let second = format!("{name}_1");
        let m = joint_motion(&model, &second, Quat::from_rotation_x(0.4));
        let near_root = largest_motion(&model, &m, |_, mat, p| {
            mat == material && (p - pivot).length() < 0.004
        });
        assert!(
            near_root < 1e-6,
            "{second} moves the strand's root {near_root}"
        );
    }
}
