//! Config formats (kamen and thesis) and the jitter buffer.

mod common;

use std::collections::HashMap;

use glam::{EulerRot, Quat, Vec3};
use kamen_avatar::config::{Axis, Curve};
use kamen_avatar::{Avatar, Config, Face, Param, Pose, Rig, Timeline};
use kamen_protocol::{FaceFrame, Legacy, Mouth};

fn tiny() -> Avatar {
    Avatar::load(&common::tiny_gltf(), &HashMap::new()).unwrap()
}

#[test]
fn kamen_config_parses_and_drives_bones_and_morphs() {
    let text = r#"{
      "kamen_config": 1,
      "camera": { "position": [0, 1.55, 0.75], "target": [0, 1.5, 0] },
      "scale": 2.0,
      "bones": [
        { "node": "Head", "from": "head.yaw", "axis": "y", "gain": 1.0 },
        { "node": "Head", "from": "mouth.open", "axis": "-x", "gain": 0.5, "offset": 0.1, "min": 0.0, "max": 0.3 }
      ],
      "morphs": [
        { "target": "h_expressions.MouthOpen_h", "from": "shapes.jawOpen", "gain": 2.0, "curve": "smoothstep" },
        { "target": "h_expressions.MouthOpen_h", "from": "mouth.visemes.a", "curve": {"pow": 2}, "mesh": "Face" }
      ]
    }"#;
    let config = Config::parse(text).unwrap();
    let Config::Kamen(k) = &config else {
        panic!("kamen format")
    };
    assert_eq!(k.bones[1].axis, Axis::NegX);
    assert_eq!(k.bones[1].max, Some(0.3));
    assert_eq!(k.morphs[0].curve, Curve::Smoothstep);
    assert_eq!(k.morphs[1].curve, Curve::Pow(2.0));
    assert_eq!(k.morphs[0].from, Param::Shape("jawOpen".into()));

    let avatar = tiny();
    let rig = Rig::new(&avatar, Some(&config)).unwrap();
    assert_eq!(rig.scale, Some(2.0));
    let mut face = Face::default();
    face.head.yaw = 0.2;
    face.mouth.open = 1.0; // 0.1 + 0.5 → clamped to 0.3
    face.shapes.insert("jawOpen".into(), 0.25); // smoothstep(0.5) = 0.5
    face.mouth.visemes.a = 0.5; // 0.25
    let mut pose = Pose::rest(&avatar);
    rig.apply(&avatar, &face, &mut pose);
    let rest = avatar.nodes[2].rotation;
    let expected = rest * Quat::from_rotation_y(0.2) * Quat::from_axis_angle(-Vec3::X, 0.3);
    assert!(pose.rotations[2].dot(expected).abs() > 0.99999);
    assert!(
        (pose.weights[0][0] - 0.75).abs() < 1e-6,
        "{:?}",
        pose.weights
    );
    // The neck is untouched: only configured bones move.
    assert_eq!(pose.rotations[1], avatar.nodes[1].rotation);
}

#[test]
fn kamen_config_errors_name_the_problem() {
    let bad = |text: &str, needle: &str| {
        let avatar = tiny();
        let err = Config::parse(text)
            .and_then(|c| Rig::new(&avatar, Some(&c)))
            .unwrap_err()
            .to_string();
        assert!(err.contains(needle), "{err} should mention {needle}");
    };
    bad(
        r#"{"kamen_config": 1, "bones": [{"node": "Head", "from": "head.wobble", "axis": "y"}]}"#,
        "head.wobble",
    );
    bad(
        r#"{"kamen_config": 1, "bones": [{"node": "Tail", "from": "head.yaw", "axis": "y"}]}"#,
        "Tail",
    );
    bad(
        r#"{"kamen_config": 1, "bones": [{"node": "Head", "from": "head.yaw", "axis": "w"}]}"#,
        "axis",
    );
    bad(
        r#"{"kamen_config": 1, "morphs": [{"target": "smile", "from": "mouth.open"}]}"#,
        "smile",
    );
    bad(r#"{"kamen_config": 2}"#, "kamen_config 2");
    bad(
        r#"{"kamen_config": 1, "morphs": [{"target": "x", "from": "mouth.open", "curve": "cubic"}]}"#,
        "cubic",
    );
    bad(
        r#"{"kamen_config": 1, "morphs": [{"target": "x", "from": "shapes.jawOpn"}]}"#,
        "`shapes.jawOpn` is not an ARKit blendshape",
    );
    bad(
        r#"{"kamen_config": 1, "bones": [{"node": "Head", "from": "head.yaw", "axis": "y", "min": 0.5, "max": -0.5}]}"#,
        "bones[0] (Head): min 0.5 is above max -0.5",
    );
    bad(
        r#"{"bones": {"bone_head": "Head"}, "scale_factor": 0}"#,
        "scale_factor must be a positive number, got 0",
    );
    bad(r#"{"kamen_config": 1, "bonez": []}"#, "bonez");
    bad(r#"[1, 2]"#, "neither");
}

fn thesis_config() -> &'static str {
    r#"{
      "bones": {
        "bone_jaw": "Neck",
        "bone_head": "Head",
        "bone_eye_L": null,
        "bone_eyelid_L": "Armature",
        "multipliers": { "jaw": 2.0, "head_rot": 1.5, "head_nod": 0.01, "head_turn": -0.02 },
        "offsets": { "head_rot": 0.1, "head_nod": 0.0, "head_turn": 0.0 },
        "axis": { "eye_H": "z", "eye_V": "x" }
      },
      "scale_factor": 1.5,
      "camera_position": { "x": 0, "y": 1.6, "z": 1.2 },
      "camera_offsetY": 0.05
    }"#
}

#[test]
fn thesis_config_drives_bones_from_legacy_values() {
    let config = Config::parse(thesis_config()).unwrap();
    let Config::Thesis(t) = &config else {
        panic!("thesis format")
    };
    assert_eq!(t.eye_axes().unwrap(), (2, 0));
    let avatar = tiny();
    let rig = Rig::new(&avatar, Some(&config)).unwrap();
    assert_eq!(rig.scale, Some(1.5));
    assert!(
        matches!(rig.camera, Some(kamen_avatar::mapping::CameraHint::Thesis { offset_y, .. }) if offset_y == 0.05)
    );

    let mut pose = Pose::rest(&avatar);
    // Without any legacy values the thesis bones stay at rest.
    rig.apply(&avatar, &Face::default(), &mut pose);
    assert_eq!(pose.rotations, Pose::rest(&avatar).rotations);

    let mut face = Face::default();
    face.update(&frame_with_legacy(Legacy {
        gap: 0.05,
        rot: 0.2,
        nod: 10.0,
        turn: -5.0,
        blink_l: 0.1, // below 0.27: the lid closes
        blink_r: 0.5,
        ..Legacy::default()
    }));
    rig.apply(&avatar, &face, &mut pose);
    // Jaw (here the Neck): rotation.x = base.x + gap × jaw.
    let (jx, _, _) = pose.rotations[1].to_euler(EulerRot::XYZ);
    assert!((jx - 0.1).abs() < 1e-5, "{jx}");
    // Head: x = nod·0.01, y = turn·(−0.02), z = rot·1.5 + 0.1 (three.js XYZ Euler).
    let expected = Quat::from_euler(EulerRot::XYZ, 0.1, 0.1, 0.4);
    assert!(
        pose.rotations[2].dot(expected).abs() > 0.99999,
        "{:?}",
        pose.rotations[2].to_euler(EulerRot::XYZ)
    );
    // Eyelid (here the Armature): rotation.x = 3.7, the thesis's value for the left lid.
    let (lx, _, _) = pose.rotations[0].to_euler(EulerRot::XYZ);
    assert!(
        (lx - 3.7).abs() < 1e-4 || (lx - (3.7 - std::f32::consts::TAU)).abs() < 1e-4,
        "{lx}"
    );
    face.legacy.blink_l = 0.3;
    rig.apply(&avatar, &face, &mut pose);
    assert_eq!(
        pose.rotations[0], avatar.nodes[0].rotation,
        "open again at rest"
    );
}

#[test]
fn thesis_config_matches_three_js_sanitized_names_and_reports_missing_bones() {
    // three.js drops dots from node names, so thesis configs may name `He.ad` for `Head`.
    let config = Config::parse(&thesis_config().replace("\"Head\"", "\"He.ad\"")).unwrap();
    let rig = Rig::new(&tiny(), Some(&config)).unwrap();
    assert_eq!(rig.head, Some(2));
    let config = Config::parse(&thesis_config().replace("\"Head\"", "\"Tail\"")).unwrap();
    let err = Rig::new(&tiny(), Some(&config)).unwrap_err().to_string();
    assert!(err.contains("bone_head") && err.contains("Tail"), "{err}");
    let bad_axis = thesis_config().replace("\"eye_H\": \"z\"", "\"eye_H\": \"q\"");
    let config = Config::parse(&bad_axis).unwrap();
    assert!(
        Rig::new(&tiny(), Some(&config))
            .unwrap_err()
            .to_string()
            .contains("eye_H")
    );
}

fn frame_with_legacy(legacy: Legacy) -> FaceFrame {
    let mut f = FaceFrame::new(1, 1_000_000, "test");
    f.face = true;
    f.legacy = Some(legacy);
    f
}

fn frame(seq: u64, t_us: u64, open: f32) -> FaceFrame {
    let mut f = FaceFrame::new(seq, t_us, "test");
    f.face = true;
    f.mouth = Some(Mouth {
        open,
        ..Mouth::default()
    });
    f
}

#[test]
fn timeline_interpolates_between_frames_a_frame_interval_behind() {
    let mut timeline = Timeline::default();
    // Sender clock 5 s ahead of ours; frames every 40 ms, arriving 2 ms after capture.
    let sender = 5_000_000u64;
    for i in 0..10u64 {
        let t = sender + i * 40_000;
        timeline.push(&frame(i, t, i as f32 / 10.0), t - sender + 2_000);
    }
    assert!((timeline.delay_us() - 40_000.0).abs() < 1.0);
    // Local 322 ms ↔ sender 320 ms (the 2 ms offset), minus the 40 ms delay → sender 280 ms:
    // exactly frame 7.
    let f = timeline.sample(322_000).unwrap();
    assert!((f.mouth.open - 0.7).abs() < 1e-5, "{}", f.mouth.open);
    assert_eq!(timeline.applied().unwrap().seq, 7);
    // Half-way between frames 8 and 9.
    let f = timeline.sample(362_000 + 20_000).unwrap();
    assert!((f.mouth.open - 0.85).abs() < 1e-4, "{}", f.mouth.open);
    assert_eq!(timeline.applied().unwrap().seq, 8);
    // Later than the newest frame: it holds.
    let f = timeline.sample(2_000_000).unwrap();
    assert!((f.mouth.open - 0.9).abs() < 1e-6);
    assert_eq!(timeline.applied().unwrap().seq, 9);
}

#[test]
fn timeline_without_smoothing_shows_the_newest_frame_and_holds_without_face() {
    let mut timeline = Timeline::default();
    timeline.smoothing = false;
    assert!(timeline.sample(0).is_none());
    timeline.push(&frame(1, 100, 0.3), 1_000);
    timeline.push(&frame(2, 200, 0.6), 1_100);
    assert_eq!(timeline.sample(1_100).unwrap().mouth.open, 0.6);
    let mut lost = FaceFrame::new(3, 300, "test");
    lost.face = false;
    timeline.push(&lost, 1_200);
    assert_eq!(
        timeline.sample(1_200).unwrap().mouth.open,
        0.6,
        "no face: last pose holds"
    );
    assert_eq!(timeline.applied().unwrap().seq, 3);
}

#[test]
fn a_late_frame_changes_nothing() {
    let mut timeline = Timeline::default();
    for i in 0..5u64 {
        let t = 1_000_000 + i * 40_000;
        timeline.push(&frame(i, t, i as f32 / 10.0), t + 2_000);
    }
    // Captured between frames 3 and 4, arriving after 4.
    timeline.push(&frame(9, 1_140_000, 0.99), 1_170_000);
    assert!((timeline.newest().mouth.open - 0.4).abs() < 1e-6);
    let f = timeline.sample(5_000_000).unwrap();
    assert!((f.mouth.open - 0.4).abs() < 1e-6, "{}", f.mouth.open);
    assert_eq!(timeline.applied().unwrap().seq, 4);
}

#[test]
fn thesis_messages_within_one_millisecond_keep_the_buffer() {
    let mut timeline = Timeline::default();
    let message = |gap: f32| Legacy {
        gap,
        ..Legacy::default()
    };
    // Every 40 ms, the last two in the same millisecond (arrival times are whole ms).
    for (i, (at, gap)) in [(0, 0.0), (40_000, 0.1), (80_000, 0.2), (80_000, 0.3)]
        .into_iter()
        .enumerate()
    {
        timeline.push_thesis(&message(gap), i as u64, 1_000_000 + at);
    }
    // Interval ≈ 36 ms after the 1 µs step: sampling at 96 ms shows 60 ms, half-way between
    // the 40 ms and 80 ms messages (had the buffer restarted, only the last would remain).
    let f = timeline.sample(1_096_000).unwrap();
    assert!((f.legacy.gap - 0.15).abs() < 0.01, "{}", f.legacy.gap);
}

#[test]
fn the_timeline_restarts_only_for_a_restarted_sender_or_a_long_pause() {
    let push_all = |timeline: &mut Timeline, frames: &[FaceFrame]| {
        for f in frames {
            timeline.push(f, f.t_us + 2_000);
        }
    };
    let steady: Vec<FaceFrame> = (0..5u64)
        .map(|i| frame(i, 1_000_000 + i * 40_000, i as f32 / 10.0))
        .collect();
    // A clock that repeats (same t_us, next seq): the frame is the newest, the buffer stays.
    let mut timeline = Timeline::default();
    push_all(&mut timeline, &steady);
    timeline.push(&frame(5, 1_160_000, 0.9), 1_170_000);
    assert!((timeline.newest().mouth.open - 0.9).abs() < 1e-6);
    // Half a frame before the newest: still between the earlier frames (a restarted timeline
    // would hold the newest frame alone, 0.9).
    let f = timeline.sample(1_142_000).unwrap();
    assert!(
        f.mouth.open > 0.2 && f.mouth.open < 0.4,
        "interpolated, not restarted: {}",
        f.mouth.open
    );
    // A repeated seq changes nothing.
    timeline.push(&frame(5, 1_200_000, 0.1), 1_210_000);
    assert!((timeline.newest().mouth.open - 0.9).abs() < 1e-6);

    // The sender restarted (seq back to 0), another source, a pause over 2 s: a fresh start,
    // the newest frame alone on the timeline.
    let restarts = [
        frame(0, 1_200_000, 0.7),
        {
            let mut f = frame(7, 1_200_000, 0.7);
            f.source = "another".into();
            f
        },
        frame(7, 4_000_000, 0.7),
    ];
    for restart in restarts {
        let mut timeline = Timeline::default();
        push_all(&mut timeline, &steady);
        timeline.push(&restart, restart.t_us + 2_000);
        let f = timeline.sample(restart.t_us + 2_000 - 20_000).unwrap();
        assert!(
            (f.mouth.open - 0.7).abs() < 1e-6,
            "{} {}: {}",
            restart.seq,
            restart.source,
            f.mouth.open
        );
    }
}
