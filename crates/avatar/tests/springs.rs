//! Spring bones against the reference: the same file, the same scripted head motion (a yaw
//! step, then a nod) at the same fixed step, simulated by kamen-avatar and by three-vrm's
//! `VRMSpringBoneManager` (tests/vrm/springs.mjs, in Node): every node within 1 mm at every
//! step, for VRM 1.0 and 0.x files built here (chains with rest rotations, center space, sphere,
//! capsule, plane and inside colliders, a branching VRM 0.x group) and for kamen.vrm.

#[path = "common/reference.rs"]
mod reference;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use glam::{Mat4, Quat, Vec3};
use kamen_avatar::Avatar;
use kamen_avatar::spring::{STEP, SpringState};
use reference::{ScratchFile, run_reference};
use serde_json::{Value, json};

/// A file of this test's in the temporary directory (removed when dropped).
fn scratch(name: &str) -> ScratchFile {
    ScratchFile::new("springs", name)
}

fn quat(axis: Vec3, angle: f32) -> [f32; 4] {
    Quat::from_axis_angle(axis.normalize(), angle).to_array()
}

/// Hips → Neck → Head with four hair chains on the head: a side lock (rest rotations on its
/// joints), a strand over the ear with a tilted gravity, a back strand in the Head's space
/// (center) against a plane, and a limp strand sticking out of the crown that gravity drapes
/// over the head collider; a neck capsule and an inside sphere around the head.
fn vrm1_file() -> Value {
    let node = |name: &str, t: [f32; 3], children: &[usize]| json!({"name": name, "translation": t, "children": children});
    let mut nodes = vec![
        node("Hips", [0.0, 1.0, 0.0], &[1]),
        node("Neck", [0.0, 0.42, 0.0], &[2]),
        node("Head", [0.0, 0.1, 0.0], &[3, 7, 10, 13]),
        node("LockA", [0.07, 0.12, 0.05], &[4]),
        node("LockA1", [0.0, -0.05, 0.01], &[5]),
        node("LockA2", [0.0, -0.05, 0.0], &[6]),
        node("LockA3", [0.0, -0.045, 0.0], &[]),
        node("EarB", [-0.085, 0.06, 0.0], &[8]),
        node("EarB1", [0.0, -0.06, 0.0], &[9]),
        node("EarB2", [0.0, -0.06, 0.0], &[]),
        node("BackC", [0.0, 0.05, -0.09], &[11]),
        node("BackC1", [0.0, -0.07, -0.01], &[12]),
        node("BackC2", [0.0, -0.07, 0.0], &[]),
        node("Top", [0.0, 0.145, 0.0], &[14]),
        node("Top1", [0.05, 0.0, 0.0], &[15]),
        node("Top2", [0.05, 0.0, 0.0], &[16]),
        node("Top3", [0.05, 0.0, 0.0], &[]),
    ];
    nodes[3]["rotation"] = json!(quat(Vec3::Z, 0.5));
    nodes[4]["rotation"] = json!(quat(Vec3::X, -0.3));
    nodes[8]["rotation"] = json!(quat(Vec3::new(1.0, 0.0, 1.0), 0.4));
    let joint = |n: usize, stiffness: f32, gravity: f32, drag: f32, radius: f32| {
        json!({"node": n, "stiffness": stiffness, "gravityPower": gravity, "dragForce": drag,
               "hitRadius": radius, "gravityDir": [0, -1, 0]})
    };
    let mut ear = vec![
        joint(7, 0.8, 0.6, 0.3, 0.01),
        joint(8, 0.6, 0.6, 0.3, 0.01),
        json!({"node": 9}),
    ];
    ear[1]["gravityDir"] = json!([0.3, -0.9, 0.2]);
    json!({
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": nodes,
        "extensionsUsed": ["VRMC_springBone", "VRMC_springBone_extended_collider"],
        "extensions": {"VRMC_springBone": {
            "specVersion": "1.0",
            "colliders": [
                {"node": 2, "shape": {"sphere": {"offset": [0, 0.05, 0], "radius": 0.085}}},
                {"node": 1, "shape": {"capsule": {"offset": [0, 0, 0], "tail": [0, 0.09, 0], "radius": 0.05}}},
                {"node": 0, "shape": {"sphere": {"offset": [0, 0.3, 0], "radius": 0.01}},
                 "extensions": {"VRMC_springBone_extended_collider": {"specVersion": "1.0",
                    "shape": {"plane": {"offset": [0, 0.4, -0.1], "normal": [0, 0.3, -1]}}}}},
                {"node": 2, "shape": {"sphere": {"offset": [0, 0, 0], "radius": 0.3}},
                 "extensions": {"VRMC_springBone_extended_collider": {"specVersion": "1.0",
                    "shape": {"sphere": {"offset": [0, 0.0, 0], "radius": 0.3, "inside": true}}}}}
            ],
            "colliderGroups": [
                {"name": "head", "colliders": [0, 3]},
                {"name": "neck", "colliders": [1]},
                {"name": "back", "colliders": [2]}
            ],
            "springs": [
                {"name": "lock", "joints": [joint(3, 1.0, 0.5, 0.4, 0.012), joint(4, 0.7, 0.5, 0.4, 0.012),
                    joint(5, 0.5, 0.5, 0.4, 0.012), json!({"node": 6})], "colliderGroups": [0, 1]},
                {"name": "ear", "joints": ear, "colliderGroups": [0, 1]},
                {"name": "back", "joints": [joint(10, 1.2, 0.3, 0.5, 0.01), joint(11, 0.9, 0.3, 0.5, 0.01),
                    json!({"node": 12})], "colliderGroups": [1, 2], "center": 2},
                {"name": "top", "joints": [joint(13, 0.1, 1.0, 0.4, 0.01), joint(14, 0.1, 1.0, 0.4, 0.01),
                    joint(15, 0.1, 1.0, 0.4, 0.01), json!({"node": 16})], "colliderGroups": [0]}
            ]
        }}
    })
}

/// The VRM 0.x equivalent: bone groups (every node under a group's root sways, the last
/// towards a virtual tail; one group branches), collider groups with mirrored z offsets.
fn vrm0_file() -> Value {
    let node = |name: &str, t: [f32; 3], children: &[usize]| json!({"name": name, "translation": t, "children": children});
    let mut nodes = vec![
        node("Hips", [0.0, 1.0, 0.0], &[1]),
        node("Neck", [0.0, 0.42, 0.0], &[2]),
        node("Head", [0.0, 0.1, 0.0], &[3, 6]),
        node("Tail", [0.05, 0.11, -0.06], &[4]),
        node("Tail1", [0.0, -0.05, -0.01], &[5]),
        node("Tail2", [0.0, -0.05, 0.0], &[]),
        node("Fork", [-0.06, 0.1, -0.05], &[7, 8]),
        node("ForkL", [0.01, -0.06, 0.0], &[]),
        node("ForkR", [-0.02, -0.05, -0.01], &[]),
    ];
    nodes[3]["rotation"] = json!(quat(Vec3::X, 0.4));
    nodes[6]["rotation"] = json!(quat(Vec3::new(0.0, 1.0, 1.0), -0.3));
    json!({
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": nodes,
        "extensionsUsed": ["VRM"],
        "extensions": {"VRM": {
            "specVersion": "0.0",
            "humanoid": {"humanBones": [{"bone": "head", "node": 2}, {"bone": "neck", "node": 1},
                {"bone": "hips", "node": 0}]},
            "secondaryAnimation": {
                "boneGroups": [
                    {"stiffiness": 0.8, "gravityPower": 0.6, "gravityDir": {"x": 0, "y": -1, "z": 0},
                     "dragForce": 0.35, "center": -1, "hitRadius": 0.015, "bones": [3], "colliderGroups": [0, 1]},
                    {"stiffiness": 1.5, "gravityPower": 0.2, "gravityDir": {"x": 0.2, "y": -1, "z": 0},
                     "dragForce": 0.5, "center": 2, "hitRadius": 0.01, "bones": [6], "colliderGroups": [0]}
                ],
                "colliderGroups": [
                    {"node": 2, "colliders": [{"offset": {"x": 0, "y": 0.05, "z": 0.01}, "radius": 0.085}]},
                    {"node": 1, "colliders": [{"offset": {"x": 0, "y": 0.02, "z": 0}, "radius": 0.05},
                        {"offset": {"x": 0, "y": 0.07, "z": 0}, "radius": 0.05}]}
                ]
            }
        }}
    })
}

/// A yaw step of 0.7 rad after 0.25 s, a nod (pitch ±0.5 rad over 0.8 s) from 1.25 s, then
/// still until 3 s: the head's local rotation per step.
fn head_motion(rest: Quat) -> Vec<Quat> {
    (0..(3.0 / STEP).round() as usize)
        .map(|i| {
            let t = (i + 1) as f32 * STEP;
            let yaw = if t >= 0.25 { 0.7 } else { 0.0 };
            let nod = if (1.25..2.05).contains(&t) {
                0.5 * (std::f32::consts::TAU * (t - 1.25) / 0.8).sin()
            } else {
                0.0
            };
            rest * Quat::from_rotation_y(yaw) * Quat::from_rotation_x(nod)
        })
        .collect()
}

fn repo_root() -> PathBuf {
    kamen_testdata::workspace_root()
}

/// Runs three-vrm on `model` with the head driven through `motion`.
fn three_vrm(model: &Path, head: usize, motion: &[Quat], facing_y: f32) -> Value {
    let rotations: Vec<[f32; 4]> = motion.iter().map(|q| q.to_array()).collect();
    let m = json!({"dt": STEP, "node": head, "rotations": rotations, "facing_y": facing_y});
    run_reference("springs.mjs", model, &m, "springs")
}

fn load(path: &Path) -> Avatar {
    Avatar::load(&std::fs::read(path).unwrap(), &HashMap::new())
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn v3(v: &Value) -> Vec3 {
    Vec3::new(
        v[0].as_f64().unwrap() as f32,
        v[1].as_f64().unwrap() as f32,
        v[2].as_f64().unwrap() as f32,
    )
}

/// Simulates `model` in kamen and three-vrm; returns the largest distance over every node and
/// virtual tail at every step (metres), and how far the hair moved at most (so the motion is
/// known to have swung it).
fn compare(model: &Path, head_name: &str) -> (f32, f32, usize) {
    let avatar = load(model);
    assert!(
        !avatar.springs.is_empty(),
        "{}: no spring bones",
        model.display()
    );
    let head = avatar.node_by_name(head_name).expect("a head node");
    let motion = head_motion(avatar.nodes[head].rotation);
    let facing_y = avatar.facing.to_axis_angle().1 * avatar.facing.to_axis_angle().0.y;
    let reference = three_vrm(model, head, &motion, facing_y);
    let steps = reference["steps"].as_array().unwrap();
    assert_eq!(steps.len(), motion.len());
    assert_eq!(
        reference["joints"].as_u64().unwrap() as usize,
        avatar.springs.joints.len(),
        "the same joints"
    );

    let mut state = SpringState::new(&avatar);
    let rest: Vec<Quat> = avatar.nodes.iter().map(|n| n.rotation).collect();
    let rest_world = kamen_avatar::world_matrices(&avatar, &rest, Mat4::IDENTITY);
    let mut worst = 0.0_f32;
    let mut swing = 0.0_f32;
    for (step, (q, want)) in motion.iter().zip(steps).enumerate() {
        let mut rotations = rest.clone();
        rotations[head] = *q;
        state.step(&avatar, &mut rotations, STEP);
        let world = kamen_avatar::world_matrices(&avatar, &rotations, Mat4::IDENTITY);
        for (n, expected) in want["nodes"].as_array().unwrap().iter().enumerate() {
            let got = world[n].w_axis.truncate();
            let error = (got - v3(expected)).length();
            assert!(
                error < 1e-3,
                "{}: step {step}, node {n} ({}) at {got}, three-vrm {}: {:.2} mm",
                model.display(),
                avatar.nodes[n].name,
                v3(expected),
                error * 1e3
            );
            worst = worst.max(error);
            if state.moves(n) {
                // Relative to the head: the swing itself, not the head's turn.
                let rest_local = rest_world[head]
                    .inverse()
                    .transform_point3(rest_world[n].w_axis.truncate());
                let now_local = world[head].inverse().transform_point3(got);
                swing = swing.max((now_local - rest_local).length());
            }
        }
        for (node, expected) in want["tails"].as_object().unwrap() {
            let n: usize = node.parse().unwrap();
            let tail = world[n].transform_point3(avatar.nodes[n].translation.normalize() * 0.07);
            let error = (tail - v3(expected)).length();
            assert!(
                error < 1e-3,
                "{}: step {step}, virtual tail of node {n}: {:.2} mm",
                model.display(),
                error * 1e3
            );
            worst = worst.max(error);
        }
    }
    (worst, swing, motion.len())
}

fn write(name: &str, doc: &Value) -> ScratchFile {
    let path = scratch(name);
    std::fs::write(&path, doc.to_string()).unwrap();
    path
}

/// Writes `doc`, runs the head motion through kamen and three-vrm, and checks every joint
/// stays within a millimetre of three-vrm's while the hair swings.
fn springs_match_three_vrm(label: &str, file: &str, doc: &Value) {
    let path = write(file, doc);
    let (worst, swing, steps) = compare(&path, "Head");
    println!(
        "{label}: {steps} steps, largest difference from three-vrm {:.4} mm, hair swung up to {:.1} cm",
        worst * 1e3,
        swing * 1e2
    );
    assert!(swing > 0.01, "the motion swings the hair: {swing}");
}

#[test]
fn vrm1_springs_match_three_vrm_within_a_millimetre() {
    springs_match_three_vrm("VRM 1.0 file", "springs_vrm1.gltf", &vrm1_file());
}

#[test]
fn vrm0_springs_match_three_vrm_within_a_millimetre() {
    springs_match_three_vrm("VRM 0.x file", "springs_vrm0.gltf", &vrm0_file());
}

/// The largest depth any node of the limp strand sinks into the head sphere over the motion
/// (negative: it stays that far out).
fn deepest_into_head(avatar: &Avatar) -> f32 {
    let head = avatar.node_by_name("Head").unwrap();
    let motion = head_motion(avatar.nodes[head].rotation);
    let mut state = SpringState::new(avatar);
    let rest: Vec<Quat> = avatar.nodes.iter().map(|n| n.rotation).collect();
    let mut deepest = f32::MIN;
    for q in &motion {
        let mut rotations = rest.clone();
        rotations[head] = *q;
        state.step(avatar, &mut rotations, STEP);
        let world = kamen_avatar::world_matrices(avatar, &rotations, Mat4::IDENTITY);
        let centre = world[head].transform_point3(Vec3::new(0.0, 0.05, 0.0));
        for (n, node) in avatar.nodes.iter().enumerate() {
            if node.name.starts_with("Top") && n != avatar.node_by_name("Top").unwrap() {
                let depth = 0.085 - (world[n].w_axis.truncate() - centre).length();
                deepest = deepest.max(depth);
            }
        }
    }
    deepest
}

#[test]
fn colliders_keep_the_hair_out_of_the_head() {
    let path = write("springs_top.gltf", &vrm1_file());
    let avatar = load(&path);
    let with = deepest_into_head(&avatar);
    let mut without = avatar.clone();
    for joint in &mut without.springs.joints {
        joint.colliders.clear();
    }
    let through = deepest_into_head(&without);
    println!(
        "limp strand: {:.1} mm into the head without colliders, {:.2} mm with (negative: outside)",
        through * 1e3,
        with * 1e3
    );
    assert!(
        through > 0.02,
        "without colliders the strand sinks in: {through}"
    );
    // Its joints (hit radius 1 cm) may graze within their radius when the head turns into
    // them, never inside the head.
    assert!(with < 0.0, "the collider holds the strand out: {with}");
}

#[test]
fn the_simulation_runs_at_its_own_fixed_step_whatever_the_frame_rate() {
    let path = write("springs_rate.gltf", &vrm1_file());
    let avatar = load(&path);
    let head = avatar.node_by_name("Head").unwrap();
    let rest: Vec<Quat> = avatar.nodes.iter().map(|n| n.rotation).collect();
    let turned = |rotations: &mut Vec<Quat>| {
        rotations.clone_from(&rest);
        rotations[head] = rest[head] * Quat::from_rotation_y(0.7);
    };
    // Half a step simulates nothing yet; the other half does one step.
    let mut state = SpringState::new(&avatar);
    let mut rotations = rest.clone();
    turned(&mut rotations);
    state.advance(&avatar, &mut rotations, STEP * 0.5);
    let moved: Vec<bool> = (0..rest.len()).map(|n| state.moves(n)).collect();
    let springs_at_rest =
        |rotations: &[Quat]| (0..rest.len()).all(|n| !moved[n] || rotations[n] == rest[n]);
    assert!(springs_at_rest(&rotations), "half a step simulates nothing");
    turned(&mut rotations);
    state.advance(&avatar, &mut rotations, STEP * 0.5);
    assert!(!springs_at_rest(&rotations), "one step taken");
    // Rendered at 30, 60 or 144 frames a second: the same motion.
    let positions = |fps: u32| {
        let mut state = SpringState::new(&avatar);
        let mut rotations = rest.clone();
        for _ in 0..2 * fps {
            turned(&mut rotations);
            state.advance(&avatar, &mut rotations, 1.0 / fps as f32);
        }
        kamen_avatar::world_matrices(&avatar, &rotations, Mat4::IDENTITY)
            .iter()
            .map(|m| m.w_axis.truncate())
            .collect::<Vec<_>>()
    };
    let reference = positions(60);
    for fps in [30, 144] {
        let other = positions(fps);
        let worst = reference
            .iter()
            .zip(&other)
            .map(|(a, b)| (*a - *b).length())
            .fold(0.0, f32::max);
        assert!(worst < 1e-3, "{fps} fps differs by {:.2} mm", worst * 1e3);
    }
}

fn kamen_vrm() -> PathBuf {
    repo_root().join("assets/avatars/kamen.vrm")
}

#[test]
fn kamen_vrm_springs_match_three_vrm_within_a_millimetre() {
    let (worst, swing, steps) = compare(&kamen_vrm(), "Head");
    println!(
        "kamen.vrm: {steps} steps, largest difference from three-vrm {:.4} mm, hair swung up to {:.1} cm",
        worst * 1e3,
        swing * 1e2
    );
    assert!(swing > 0.005, "the motion swings the hair: {swing}");
}

/// How deep the hair's joints sink into kamen.vrm's head spheres over the head motion (the
/// deepest, negative when they stay out).
fn deepest_into_kamens_head(avatar: &Avatar, spheres: &[(usize, Vec3, f32)]) -> f32 {
    let head = avatar.node_by_name("Head").unwrap();
    let motion = head_motion(avatar.nodes[head].rotation);
    let mut state = SpringState::new(avatar);
    let rest: Vec<Quat> = avatar.nodes.iter().map(|n| n.rotation).collect();
    let hair: Vec<usize> = (0..avatar.nodes.len())
        .filter(|&n| {
            let name = &avatar.nodes[n].name;
            (name.starts_with("Fringe") || name.starts_with("SideLock")) && !name.ends_with("_0")
        })
        .collect();
    assert!(hair.len() >= 40, "{} hair joints", hair.len());
    let mut deepest = f32::MIN;
    for q in &motion {
        let mut rotations = rest.clone();
        rotations[head] = *q;
        state.step(avatar, &mut rotations, STEP);
        let world = kamen_avatar::world_matrices(avatar, &rotations, Mat4::IDENTITY);
        for &(node, offset, radius) in spheres {
            let centre = world[node].transform_point3(offset);
            for &n in &hair {
                deepest = deepest.max(radius - (world[n].w_axis.truncate() - centre).length());
            }
        }
    }
    deepest
}

#[test]
fn kamen_vrm_colliders_keep_the_hair_out_of_the_head() {
    let avatar = load(&kamen_vrm());
    let head = avatar.node_by_name("Head").unwrap();
    let spheres: Vec<(usize, Vec3, f32)> = avatar
        .springs
        .colliders
        .iter()
        .filter(|c| c.node == head)
        .filter_map(|c| match c.shape {
            kamen_avatar::spring::Shape::Sphere { offset, radius, .. } => {
                Some((c.node, offset, radius))
            }
            _ => None,
        })
        .collect();
    assert_eq!(spheres.len(), 3, "cranium, face and back of the head");
    let with = deepest_into_kamens_head(&avatar, &spheres);
    let mut without = avatar.clone();
    for joint in &mut without.springs.joints {
        joint.colliders.clear();
    }
    let through = deepest_into_kamens_head(&without, &spheres);
    println!(
        "kamen.vrm hair: {:.1} mm into the head spheres without colliders, {:.2} mm with (negative: outside)",
        through * 1e3,
        with * 1e3
    );
    assert!(
        through > 0.005,
        "without colliders the hair sinks in: {through}"
    );
    assert!(with <= 0.0, "the colliders hold the hair out: {with}");
}

#[test]
fn kamen_vrm_hair_keeps_its_modelled_shape_when_the_head_is_still() {
    let avatar = load(&kamen_vrm());
    let rest: Vec<Quat> = avatar.nodes.iter().map(|n| n.rotation).collect();
    let at_rest = kamen_avatar::world_matrices(&avatar, &rest, Mat4::IDENTITY);
    let mut state = SpringState::new(&avatar);
    let mut rotations = rest.clone();
    for _ in 0..(3.0 / STEP) as usize {
        rotations.clone_from(&rest);
        state.step(&avatar, &mut rotations, STEP);
    }
    let settled = kamen_avatar::world_matrices(&avatar, &rotations, Mat4::IDENTITY);
    let (worst, node) = (0..avatar.nodes.len())
        .map(|n| {
            (
                (settled[n].w_axis - at_rest[n].w_axis).truncate().length(),
                n,
            )
        })
        .fold((0.0_f32, 0), |a, b| if b.0 > a.0 { b } else { a });
    println!(
        "kamen.vrm at rest: the strands settle within {:.1} mm ({})",
        worst * 1e3,
        avatar.nodes[node].name
    );
    assert!(
        worst < 0.012,
        "{} sags {:.1} mm",
        avatar.nodes[node].name,
        worst * 1e3
    );
}
