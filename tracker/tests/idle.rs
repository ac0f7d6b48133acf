//! The generated idle face (`--idle`) through the real binary: its JSONL, the real relay in both
//! wire formats, VMC, Ctrl-C.

mod common;

use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use common::*;
use kamen_protocol::{Legacy, RecordedFrame};
use rosc::{OscPacket, OscType};

const FRAME_US: f64 = 1e6 / 30.0;

fn now_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_micros() as u64
}

fn idle() -> std::process::Command {
    let mut cmd = tracker();
    cmd.arg("--idle");
    cmd
}

fn range(values: impl Iterator<Item = f32>) -> f32 {
    let (low, high) = values.fold((f32::MAX, f32::MIN), |(l, h), v| (l.min(v), h.max(v)));
    high - low
}

#[test]
fn four_seconds_of_idle_face_at_thirty_frames_a_second_blinking_and_moving() {
    let started_us = now_us();
    let output = succeeds(idle().args(["--no-publish", "--jsonl", "-", "--idle-seconds", "4"]));
    let stderr = String::from_utf8_lossy(&output.stderr);
    let records = recorded_lines(&output.stdout);
    // 120 frames; one or two may be skipped on a busy machine (the motion keeps to the clock).
    assert!(
        (114..=120).contains(&records.len()),
        "{} frames; {stderr}",
        records.len()
    );
    assert!(records.last().unwrap().frame < 120);
    for (i, r) in records.iter().enumerate() {
        let p = &r.params;
        assert_eq!(p.seq, i as u64, "seq counts every frame sent");
        p.validate()
            .unwrap_or_else(|e| panic!("frame {}: {e}", r.frame));
        assert!(r.face && p.face && r.landmarks.is_none());
        assert_eq!(r.t_us, p.t_us);
        assert!(r.t_us >= started_us, "real time stamps");
        assert_eq!(p.source, "idle");
        assert!(p.head.is_some() && p.eyes.is_some() && p.brows.is_some());
        assert!(p.legacy.is_some() && p.shapes.len() == 26);
        let mouth = p.mouth.unwrap();
        assert_eq!(mouth.visemes, Default::default());
    }
    for pair in records.windows(2) {
        assert!(pair[1].frame > pair[0].frame);
        assert!(pair[1].t_us > pair[0].t_us);
    }
    let (first, last) = (&records[0], records.last().unwrap());
    let per_frame = (last.t_us - first.t_us) as f64 / (last.frame - first.frame) as f64;
    assert!(
        (per_frame - FRAME_US).abs() < 2000.0,
        "{per_frame} µs per frame"
    );

    // A full blink: open, both lids shut, open again.
    let blinks: Vec<(f32, f32)> = records
        .iter()
        .map(|r| {
            let e = r.params.eyes.unwrap();
            (e.blink_l, e.blink_r)
        })
        .collect();
    let shut = blinks
        .iter()
        .position(|&(l, r)| l > 0.8 && r > 0.8)
        .expect("a blink");
    assert!(blinks[..shut].iter().any(|&(l, r)| l < 0.2 && r < 0.2));
    assert!(blinks[shut..].iter().any(|&(l, r)| l < 0.2 && r < 0.2));
    // The thesis's animator would blink too.
    let legacy = |i: usize| records[i].params.legacy.unwrap();
    assert!(legacy(shut).blink_l < Legacy::BLINK_THRESHOLD);
    assert!(legacy(0).blink_l > Legacy::BLINK_THRESHOLD);

    // The head moves: degrees of turn, millimetres of sway.
    let heads: Vec<_> = records.iter().map(|r| r.params.head.unwrap()).collect();
    let turned = range(heads.iter().map(|h| h.yaw))
        + range(heads.iter().map(|h| h.pitch))
        + range(heads.iter().map(|h| h.roll));
    assert!(turned.to_degrees() > 1.0, "{}°", turned.to_degrees());
    let moved = range(heads.iter().map(|h| h.x))
        + range(heads.iter().map(|h| h.y))
        + range(heads.iter().map(|h| h.z));
    assert!(moved > 0.002, "{moved} m");
    assert!(
        stderr.contains(&format!("done: {} frames", records.len())),
        "{stderr}"
    );
}

#[test]
fn the_idle_face_goes_through_the_real_relay_until_ctrl_c() {
    let relay = Relay::start(free_port(), &[]);
    let subscriber = Subscriber::connect(
        &format!("{}/ws/sub/default", relay.url()),
        Duration::from_secs(5),
    );
    let tracker = Running::spawn(
        idle()
            .args(["--jsonl", "-", "--token", TOKEN])
            .args(["--relay", &relay.url()]),
    );
    let received = subscriber.frames(45, Duration::from_secs(20));
    assert_eq!(received.len(), 45);
    assert_contiguous(&received, "idle through the relay");
    for (_, frame) in &received {
        assert_eq!(frame.source, "idle");
        assert!(frame.face && frame.eyes.is_some() && frame.legacy.is_some());
    }
    let span = received.last().unwrap().0 - received[0].0;
    let mean = span / 44;
    assert!(
        mean > Duration::from_millis(28) && mean < Duration::from_millis(40),
        "{mean:?} between frames"
    );

    interrupt(&tracker.child);
    let interrupted = Instant::now();
    let (status, lines, stderr) = tracker.finish(Duration::from_secs(15));
    assert!(status.success(), "{stderr}");
    assert!(
        interrupted.elapsed() < Duration::from_secs(3),
        "stopped in {:?}",
        interrupted.elapsed()
    );
    assert!(stderr.contains("stopping"), "{stderr}");
    // Everything generated was recorded and published, over one connection.
    let recorded: Vec<RecordedFrame> = lines
        .iter()
        .map(|(_, l)| serde_json::from_str(l).expect("complete lines"))
        .collect();
    let n = recorded.len();
    assert!(
        stderr.contains(&format!("relay: {n} of {n} frames sent over 1 connection")),
        "{n} recorded; {stderr}"
    );
    // The relay saw the publisher leave.
    let rest = subscriber.texts_until_quiet(Duration::from_secs(3));
    assert!(
        rest.iter()
            .any(|(_, t)| is_control(t) && t.contains("publisher_gone")),
        "{:?}",
        rest.last()
    );
}

#[test]
fn the_idle_face_in_the_thesis_format_through_the_legacy_relay() {
    let relay = Relay::start(free_port(), &["--legacy"]);
    let url = format!("{}/", relay.url());
    let listener = Subscriber::connect(&url, Duration::from_secs(5));
    succeeds(idle().args([
        "--idle-seconds",
        "1.5",
        "--format",
        "thesis",
        "--relay",
        &url,
    ]));
    let texts = listener.texts_until_quiet(Duration::from_secs(2));
    assert!((40..=45).contains(&texts.len()), "{} messages", texts.len());
    let mut expected = [
        "gap", "rot", "nod", "turn", "blinkR", "blinkL", "eye_L_H", "eye_R_H", "eye_L_V", "eye_R_V",
    ];
    expected.sort();
    let mut open = 0;
    for (_, text) in &texts {
        let value: serde_json::Value = serde_json::from_str(text).unwrap();
        let mut keys: Vec<&str> = value
            .as_object()
            .expect("flat")
            .keys()
            .map(String::as_str)
            .collect();
        keys.sort();
        assert_eq!(keys, expected, "{text}");
        let legacy: Legacy = serde_json::from_value(value).unwrap();
        legacy.validate().unwrap();
        open += usize::from(legacy.blink_l > Legacy::BLINK_THRESHOLD);
    }
    // Open eyes but for a blink (the first comes within 1.2 s).
    assert!(
        open >= texts.len() - 6 && open < texts.len(),
        "{open} open of {}",
        texts.len()
    );
}

#[test]
fn vmc_receivers_get_the_idle_face() {
    let (socket, port) = udp_receiver();
    let output = succeeds(
        idle()
            .args([
                "--no-publish",
                "--idle-seconds",
                "1",
                "--jsonl",
                "-",
                "--vmc",
            ])
            .arg(format!("127.0.0.1:{port}")),
    );
    let records = recorded_lines(&output.stdout);
    let mut buf = [0u8; 65536];
    let mut blinks = Vec::new();
    while let Ok(n) = socket.recv(&mut buf) {
        let (_, OscPacket::Bundle(bundle)) = rosc::decoder::decode_udp(&buf[..n]).unwrap() else {
            panic!("a bundle per frame")
        };
        let mut bones = 0;
        for packet in &bundle.content {
            let OscPacket::Message(m) = packet else {
                panic!("no nested bundles")
            };
            match (m.addr.as_str(), m.args.as_slice()) {
                ("/VMC/Ext/Bone/Pos", [OscType::String(name), ..]) if name == "Head" => bones += 1,
                ("/VMC/Ext/Blend/Val", [OscType::String(name), OscType::Float(v)])
                    if name == "Blink_L" =>
                {
                    blinks.push(*v)
                }
                _ => {}
            }
        }
        assert_eq!(bones, 1, "the head in every bundle");
    }
    let expected: Vec<f32> = records
        .iter()
        .map(|r| r.params.eyes.unwrap().blink_l)
        .collect();
    assert_eq!(blinks, expected, "one bundle per frame, with its blink");
}
