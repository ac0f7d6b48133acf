//! The tracker binary on real faces: JSONL output, images, calibration, VMC, the preview, live
//! sources.

mod common;

use std::io::Write;
use std::process::Command;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use common::*;
use kamen_protocol::RecordedFrame;
use rosc::{OscPacket, OscType};

const LIMIT: Duration = Duration::from_secs(120);

/// Frames at least `margin` frames away from every labelled one.
fn far_from(labelled: &[usize], frames: usize, margin: usize) -> Vec<usize> {
    (0..frames)
        .filter(|&i| labelled.iter().all(|&l| i.abs_diff(l) > margin))
        .collect()
}

fn assert_blinks_visible(blink: impl Fn(usize) -> (f32, f32), clip: &kamen_testdata::GridClip) {
    let closed = &clip.labels.eyes_closed_frames;
    assert!(!closed.is_empty());
    let shut = closed
        .iter()
        .filter(|&&i| {
            let (l, r) = blink(i);
            l > 0.5 && r > 0.5
        })
        .count();
    assert!(
        shut * 5 >= closed.len() * 4,
        "only {shut} of {} labelled closed-eye frames have both blinks > 0.5",
        closed.len()
    );
    let open = far_from(closed, clip.labels.frames, 2);
    let open_ok = open
        .iter()
        .filter(|&&i| {
            let (l, r) = blink(i);
            l < 0.5 && r < 0.5
        })
        .count();
    assert!(
        open_ok * 20 >= open.len() * 19,
        "only {open_ok} of {} open-eye frames have both blinks < 0.5",
        open.len()
    );
}

#[test]
fn a_grid_clip_gives_one_line_per_frame_with_a_face_and_the_labelled_blinks() {
    let clip = clip();
    let output =
        succeeds(
            tracker()
                .arg(&clip.path)
                .args(["--no-preview", "--no-publish", "--jsonl", "-"]),
        );
    let stderr = String::from_utf8_lossy(&output.stderr);
    let frames = recorded_lines(&output.stdout);
    assert_eq!(frames.len(), 75);
    assert_eq!(frames.len(), clip.labels.frames);
    for (i, f) in frames.iter().enumerate() {
        assert_eq!(f.frame, i as u64);
        assert_eq!(f.params.seq, i as u64);
        assert!(f.face && f.params.face, "no face on frame {i}");
        assert_eq!(f.landmarks.as_ref().map(Vec::len), Some(478));
        assert_eq!(f.t_us, f.params.t_us);
        assert_eq!(f.params.source, clip.name);
        f.params.validate().expect("valid face frame");
        let points = f.landmarks.as_ref().unwrap();
        let [w, h] = clip.labels.size;
        assert!(
            points
                .iter()
                .all(|p| p[0] > 0.0 && p[0] < w as f32 && p[1] > 0.0 && p[1] < h as f32),
            "landmarks in pixels inside the frame"
        );
    }
    // The file's own clock: 25 fps, whatever the processing speed.
    for pair in frames.windows(2) {
        let dt = pair[1].t_us - pair[0].t_us;
        assert!(dt.abs_diff(40_000) <= 1, "frames {dt} µs apart");
    }
    assert_blinks_visible(
        |i| {
            let e = frames[i].params.eyes.unwrap();
            (e.blink_l, e.blink_r)
        },
        &clip,
    );
    let mean_open = |idx: &[usize]| {
        idx.iter()
            .map(|&i| frames[i].params.mouth.unwrap().open)
            .sum::<f32>()
            / idx.len() as f32
    };
    let (open, closed) = (
        mean_open(&clip.labels.mouth_open_frames),
        mean_open(&clip.labels.mouth_closed_frames),
    );
    assert!(open > closed + 0.1, "mouth.open {open} vs closed {closed}");
    // The Face Landmarker's own scores, raw, beside the wire's: those are read against their
    // rest levels and smoothed, so never above the model's score by more than smoothing lag.
    let jaw = |idx: &[usize]| {
        idx.iter()
            .map(|&i| frames[i].blendshapes.unwrap().get("jawOpen").unwrap())
            .sum::<f32>()
            / idx.len() as f32
    };
    let (jaw_open, jaw_closed) = (
        jaw(&clip.labels.mouth_open_frames),
        jaw(&clip.labels.mouth_closed_frames),
    );
    assert!(
        jaw_open > jaw_closed + 0.1,
        "jawOpen {jaw_open} vs {jaw_closed}"
    );
    for f in &frames {
        let raw = f
            .blendshapes
            .expect("the model's scores on every face line");
        assert!(raw.0.iter().all(|v| (0.0..=1.0).contains(v)), "{raw:?}");
        assert_eq!(
            f.params.shapes.len(),
            kamen_protocol::ARKIT_BLENDSHAPES.len()
        );
        let squint = raw.get("eyeSquintLeft").unwrap();
        assert!(
            f.params.shapes["eyeSquintLeft"] < squint.max(0.05),
            "{squint}"
        );
    }
    assert!(
        stderr.contains("done: 75 frames, 75 with a face"),
        "{stderr}"
    );
}

#[test]
fn the_facemesh_model_gives_landmarks_and_the_geometric_shapes_only() {
    let clip = clip();
    let output = succeeds(tracker().arg(&clip.path).args([
        "--no-preview",
        "--no-publish",
        "--fast",
        "--model",
        "facemesh",
        "--jsonl",
        "-",
    ]));
    let frames = recorded_lines(&output.stdout);
    assert_eq!(frames.len(), 75);
    for f in &frames {
        assert_eq!(f.landmarks.as_ref().map(Vec::len), Some(478));
        assert!(f.blendshapes.is_none(), "FaceMesh scores no shapes");
        // The shapes the rig measures on the landmarks alone.
        let shapes = &f.params.shapes;
        assert!(
            shapes.len() < kamen_protocol::ARKIT_BLENDSHAPES.len(),
            "{shapes:?}"
        );
        assert!(
            ["jawOpen", "eyeBlinkLeft", "mouthSmileLeft"]
                .iter()
                .all(|n| shapes.contains_key(*n))
        );
        assert!(!shapes.contains_key("cheekPuff"), "a learned-only shape");
    }
    assert_blinks_visible(
        |i| {
            let e = frames[i].params.eyes.unwrap();
            (e.blink_l, e.blink_r)
        },
        &clip,
    );
}

#[test]
fn an_image_is_tracked_once_in_static_mode() {
    let photo = kamen_testdata::photo_path("astronaut.png");
    let output =
        succeeds(
            tracker()
                .arg(&photo)
                .args(["--no-preview", "--no-publish", "--jsonl", "-"]),
        );
    let frames = recorded_lines(&output.stdout);
    assert_eq!(frames.len(), 1);
    assert!(frames[0].face);
    assert_eq!(frames[0].landmarks.as_ref().map(Vec::len), Some(478));
    assert_eq!(frames[0].params.source, "astronaut");
}

#[test]
fn calibration_saves_a_profile_that_later_runs_load() {
    let dir = tempfile::tempdir().unwrap();
    let profile = dir.path().join("me/profile.json");
    let clip = clip();
    let output = succeeds(
        tracker()
            .arg(&clip.path)
            .args(["--no-preview", "--no-publish", "--calibrate", "--profile"])
            .arg(&profile),
    );
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("calibration saved to"), "{stderr}");
    let saved = kamen_rig::Profile::from_json(&std::fs::read_to_string(&profile).unwrap())
        .expect("a valid profile");
    assert!(
        !saved.neutral_face.is_empty(),
        "the user's own neutral face"
    );

    let output = succeeds(
        tracker()
            .arg(&clip.path)
            .args(["--no-preview", "--no-publish", "--jsonl", "-", "--profile"])
            .arg(&profile),
    );
    assert_eq!(recorded_lines(&output.stdout).len(), 75);
}

fn message_parts(packet: &OscPacket) -> Vec<(String, Vec<OscType>)> {
    let OscPacket::Bundle(bundle) = packet else {
        panic!("each datagram is one bundle")
    };
    bundle
        .content
        .iter()
        .map(|p| match p {
            OscPacket::Message(m) => (m.addr.clone(), m.args.clone()),
            OscPacket::Bundle(_) => panic!("no nested bundles"),
        })
        .collect()
}

/// The bundles a tracker sends over VMC while tracking `path`, read while it runs: a frame's
/// bundle is ~3 KB, so a whole clip's worth would overflow the socket's receive buffer.
fn vmc_bundles(path: &std::path::Path) -> Vec<Vec<(String, Vec<OscType>)>> {
    let (socket, port) = udp_receiver();
    let tracker_done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let receiver = std::thread::spawn({
        let tracker_done = tracker_done.clone();
        move || {
            let mut buf = [0u8; 65536];
            let mut bundles = Vec::new();
            loop {
                match socket.recv(&mut buf) {
                    Ok(n) => {
                        let (rest, packet) =
                            rosc::decoder::decode_udp(&buf[..n]).expect("valid OSC");
                        assert!(rest.is_empty());
                        bundles.push(message_parts(&packet));
                    }
                    // A read timing out only ends the stream once the tracker has exited.
                    Err(_) if tracker_done.load(std::sync::atomic::Ordering::SeqCst) => break,
                    Err(_) => {}
                }
            }
            bundles
        }
    });
    succeeds(
        tracker()
            .arg(path)
            .args(["--no-preview", "--no-publish", "--fast", "--vmc"])
            .arg(format!("127.0.0.1:{port}")),
    );
    tracker_done.store(true, std::sync::atomic::Ordering::SeqCst);
    receiver.join().expect("the receiver")
}

#[test]
fn vmc_receivers_get_bones_then_blend_values_and_perfect_sync_then_apply() {
    let clip = clip();
    let bundles = vmc_bundles(&clip.path);
    assert_eq!(bundles.len(), 75, "one bundle per frame");
    let blend_names = [
        "Blink_L", "Blink_R", "A", "I", "U", "E", "O", "Joy", "Angry", "Sorrow", "Fun",
    ];
    // VSeeFace's perfect sync clip names: the 52 ARKit names, first letter capitalized.
    let mut perfect_sync: Vec<String> = kamen_protocol::ARKIT_BLENDSHAPES
        .iter()
        .map(|n| n[..1].to_uppercase() + &n[1..])
        .collect();
    perfect_sync.sort_by_key(|n| n.to_lowercase());
    let mut last_time = -1.0;
    let mut blinks = Vec::new();
    for messages in &bundles {
        let addrs: Vec<&str> = messages.iter().map(|(a, _)| a.as_str()).collect();
        assert_eq!(addrs[0], "/VMC/Ext/OK");
        assert_eq!(messages[0].1[0], OscType::Int(1), "avatar loaded");
        assert_eq!(messages[0].1[3], OscType::Int(1), "tracking a face");
        assert_eq!(addrs[1], "/VMC/Ext/T");
        let OscType::Float(time) = messages[1].1[0] else {
            panic!("T is a float")
        };
        assert!(time >= last_time);
        last_time = time;
        let bones: Vec<&str> = messages[2..6]
            .iter()
            .map(|(addr, args)| {
                assert_eq!(addr, "/VMC/Ext/Bone/Pos");
                assert_eq!(args.len(), 8, "name, position, quaternion");
                assert!(
                    args[1..]
                        .iter()
                        .all(|a| matches!(a, OscType::Float(f) if f.is_finite()))
                );
                let q: Vec<f32> = args[4..]
                    .iter()
                    .map(|a| if let OscType::Float(f) = a { *f } else { 0.0 })
                    .collect();
                let norm = q.iter().map(|v| v * v).sum::<f32>().sqrt();
                assert!((norm - 1.0).abs() < 1e-3, "unit quaternion");
                match &args[0] {
                    OscType::String(name) => name.as_str(),
                    other => panic!("bone name {other:?}"),
                }
            })
            .collect();
        assert_eq!(bones, ["Neck", "Head", "LeftEye", "RightEye"]);
        let value = |args: &[OscType]| {
            let OscType::Float(v) = args[1] else {
                panic!("blend value is a float")
            };
            assert!((0.0..=1.0).contains(&v));
            v
        };
        let mut values = Vec::new();
        for ((addr, args), name) in messages[6..17].iter().zip(blend_names) {
            assert_eq!(addr, "/VMC/Ext/Blend/Val");
            assert_eq!(args[0], OscType::String(name.into()));
            values.push(value(args));
        }
        let shapes: Vec<String> = messages[17..69]
            .iter()
            .map(|(addr, args)| {
                assert_eq!(addr, "/VMC/Ext/Blend/Val");
                value(args);
                match &args[0] {
                    OscType::String(name) => name.clone(),
                    other => panic!("shape name {other:?}"),
                }
            })
            .collect();
        assert_eq!(
            shapes, perfect_sync,
            "all 52 under their perfect sync names"
        );
        assert_eq!(messages[69], ("/VMC/Ext/Blend/Apply".into(), vec![]));
        assert_eq!(messages.len(), 70);
        blinks.push((values[0], values[1]));
    }
    assert_blinks_visible(|i| blinks[i], &clip);
}

#[test]
fn a_neutral_speaker_reads_no_expression_without_calibration() {
    for clip in kamen_testdata::grid_clips() {
        let bundles = vmc_bundles(&clip.path);
        let mut worst = [0.0f32; 4];
        for messages in &bundles {
            for (k, (_, args)) in messages[13..17].iter().enumerate() {
                let OscType::Float(v) = args[1] else { panic!() };
                worst[k] = worst[k].max(v);
            }
        }
        println!(
            "{}: highest Joy {:.3}, Angry {:.3}, Sorrow {:.3}, Fun {:.3}",
            clip.name, worst[0], worst[1], worst[2], worst[3]
        );
        assert!(
            worst.iter().all(|&v| v <= 0.1),
            "{}: Joy/Angry/Sorrow/Fun up to {worst:?}",
            clip.name
        );
    }
}

#[test]
fn a_smiling_photo_reads_fun_and_joy_and_a_neutral_one_none() {
    let expressions = |photo: &str| -> Vec<f32> {
        let bundles = vmc_bundles(&kamen_testdata::photo_path(photo));
        assert_eq!(bundles.len(), 1, "{photo}: one frame");
        bundles[0][13..17]
            .iter()
            .map(|(_, args)| match args[1] {
                OscType::Float(v) => v,
                _ => panic!("blend value is a float"),
            })
            .collect()
    };
    // Eileen Collins' broad smile with teeth, on its own: no history to learn a rest level from.
    let [joy, angry, sorrow, fun] = expressions("astronaut.png")[..] else {
        unreachable!()
    };
    println!("astronaut: Joy {joy:.3}, Angry {angry:.3}, Sorrow {sorrow:.3}, Fun {fun:.3}");
    assert!(fun > 0.9 && joy > 0.4, "Joy {joy}, Fun {fun}");
    assert!(
        angry < 0.05 && sorrow < 0.05,
        "Angry {angry}, Sorrow {sorrow}"
    );
    let neutral = expressions("grace_hopper.jpg");
    println!("grace_hopper: Joy/Angry/Sorrow/Fun {neutral:?}");
    assert!(neutral.iter().all(|&v| v < 0.05), "{neutral:?}");
}

#[test]
fn no_display_means_no_preview_and_never_an_abort() {
    let clip = clip();
    for (display, expected) in [
        (None, "no display (DISPLAY is not set)"),
        (Some(":93"), "cannot open display :93"),
    ] {
        let mut cmd = tracker();
        cmd.arg(&clip.path).args(["--no-publish", "--fast"]);
        match display {
            Some(d) => cmd.env("DISPLAY", d),
            None => cmd.env_remove("DISPLAY"),
        };
        let output = run_within(&mut cmd, LIMIT);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(output.status.success(), "{stderr}");
        let said: Vec<_> = stderr
            .lines()
            .filter(|l| l.contains("running without a preview"))
            .collect();
        assert_eq!(said.len(), 1, "said once: {stderr}");
        assert!(said[0].contains(expected), "{stderr}");
        assert!(stderr.contains("done: 75 frames"), "{stderr}");
    }
}

#[test]
fn the_preview_runs_under_xvfb() {
    let clip = clip();
    let started = Instant::now();
    let output = succeeds(
        Command::new("xvfb-run")
            .args(["-a", env!("CARGO_BIN_EXE_kamen-tracker")])
            .arg(&clip.path)
            .args(["--no-publish", "--fast"])
            .env(
                "XDG_CONFIG_HOME",
                std::env::temp_dir().join("kamen-no-config"),
            ),
    );
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!stderr.contains("without a preview"), "{stderr}");
    assert!(
        stderr.contains("done: 75 frames, 75 with a face"),
        "{stderr}"
    );
    eprintln!("preview under Xvfb: {:?} wall, {stderr}", started.elapsed());
}

#[test]
fn a_recording_replays_as_fast_as_asked_with_renumbered_frames() {
    let dir = tempfile::tempdir().unwrap();
    let (recording, original) = record_clip(dir.path());

    // --loop goes on, seq still counting up, until interrupted.
    let looping = Running::spawn(tracker().args(["--replay"]).arg(&recording).args([
        "--no-publish",
        "--fast",
        "--loop",
        "--jsonl",
        "-",
    ]));
    let mut seqs = Vec::new();
    while seqs.len() < 200 {
        let (_, line) = looping
            .next_line(Duration::from_secs(30))
            .expect("the loop keeps going");
        let frame: RecordedFrame = serde_json::from_str(&line).unwrap();
        assert_eq!(
            frame.frame,
            seqs.len() as u64 % 75,
            "the recording starts again"
        );
        seqs.push(frame.params.seq);
    }
    interrupt(&looping.child);
    let (status, rest, stderr) = looping.finish(Duration::from_secs(10));
    assert!(status.success(), "Ctrl-C is a clean stop: {stderr}");
    seqs.extend(
        rest.iter()
            .map(|(_, l)| serde_json::from_str::<RecordedFrame>(l).unwrap().params.seq),
    );
    assert_eq!(seqs, (0..seqs.len() as u64).collect::<Vec<_>>());

    let output = succeeds(tracker().args(["--replay"]).arg(&recording).args([
        "--no-publish",
        "--fast",
        "--jsonl",
        "-",
        "--source-id",
        "replayed",
    ]));
    let replayed = recorded_lines(&output.stdout);
    assert_eq!(replayed.len(), 75);
    for (i, (a, b)) in original.iter().zip(&replayed).enumerate() {
        assert_eq!(b.params.seq, i as u64);
        assert_eq!(b.params.source, "replayed");
        assert_eq!(a.landmarks, b.landmarks, "lossless");
        let mut restamped = b.params.clone();
        restamped.t_us = a.params.t_us;
        restamped.seq = a.params.seq;
        restamped.source = a.params.source.clone();
        assert_eq!(restamped, a.params);
    }
}

#[test]
fn a_live_source_hands_on_only_the_newest_frames() {
    // A file read as a stream is the camera path without a camera: OpenCV delivers frames as
    // fast as it decodes them, far faster than inference, so most are skipped.
    let url = format!("file://{}", clip().path.display());
    let output = run_within(
        tracker()
            .arg(&url)
            .args(["--no-preview", "--no-publish", "--jsonl", "-"]),
        LIMIT,
    );
    let lines = stderr_lines(&output);
    assert_eq!(output.status.code(), Some(1), "{lines:#?}");
    assert!(
        lines
            .last()
            .unwrap()
            .ends_with("stopped delivering frames (unplugged, or taken by another program?)"),
        "a live source that ends is an error: {lines:#?}"
    );
    let frames = recorded_lines(&output.stdout);
    assert!(!frames.is_empty());
    let seqs: Vec<u64> = frames.iter().map(|f| f.params.seq).collect();
    assert!(seqs.windows(2).all(|w| w[1] > w[0]), "in order: {seqs:?}");
    let skipped = seqs.last().unwrap() + 1 - seqs.len() as u64;
    assert!(skipped > 0, "nothing skipped: {seqs:?}");
    assert!(
        lines
            .iter()
            .any(|l| l.contains(&format!("{skipped} frames of the live source skipped"))),
        "{lines:#?}"
    );
    assert!(frames.iter().all(|f| f.face));
}

#[test]
fn ctrl_c_does_not_wait_for_a_stalled_stream() {
    // A stream that delivers some video, then nothing while it stays open: OpenCV's read of it
    // blocks until the stream ends.
    let dir = tempfile::tempdir().unwrap();
    let fifo = dir.path().join("stream.mpg");
    assert!(
        Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success()
    );
    let video = std::fs::read(clip().path).unwrap();
    let (done_tx, done) = mpsc::channel::<()>();
    let writer_fifo = fifo.clone();
    // Not joined: it stays blocked opening the pipe if the tracker never opens it.
    std::thread::spawn(move || {
        let mut pipe = std::fs::OpenOptions::new()
            .write(true)
            .open(&writer_fifo)
            .unwrap();
        // Three times the clip: more than FFmpeg reads to probe a stream (5 s of it).
        for _ in 0..3 {
            if pipe.write_all(&video).is_err() {
                return;
            }
        }
        let _ = done.recv();
    });
    let tracker = Running::spawn(tracker().arg(format!("file://{}", fifo.display())).args([
        "--no-preview",
        "--no-publish",
        "--jsonl",
        "-",
    ]));
    assert!(
        tracker.next_line(Duration::from_secs(60)).is_some(),
        "frames are tracked"
    );
    // Until the stream stalls.
    while tracker.next_line(Duration::from_millis(500)).is_some() {}
    interrupt(&tracker.child);
    let interrupted = Instant::now();
    let (status, _, stderr) = tracker.finish(Duration::from_secs(30));
    let stopped_in = interrupted.elapsed();
    drop(done_tx);
    assert!(status.success(), "{stderr}");
    assert!(
        stopped_in < Duration::from_secs(3),
        "stopped in {stopped_in:?}: {stderr}"
    );
    assert!(stderr.contains("not waiting for it"), "{stderr}");
}

#[test]
fn a_clip_whose_container_clock_jumps_back_still_gives_strictly_increasing_times() {
    // Three MPEG-TS pieces of a GRID clip, concatenated as a broken stream would be: frames
    // 0–19 at their own times, 20–39 a second ahead, then the clock restarts near zero.
    let clip = clip();
    let dir = tempfile::tempdir().unwrap();
    let piece = |name: &str, args: &[&str]| {
        let path = dir.path().join(name);
        let status = Command::new("ffmpeg")
            .args(["-loglevel", "error", "-y"])
            .args(args)
            .args(["-an", "-c:v", "mpeg2video", "-q:v", "3", "-f", "mpegts"])
            .arg(&path)
            .status()
            .expect("ffmpeg runs");
        assert!(status.success(), "ffmpeg {args:?}");
        std::fs::read(path).unwrap()
    };
    let input = clip.path.to_str().unwrap();
    let mut stream = piece("a.ts", &["-i", input, "-frames:v", "20"]);
    stream.extend(piece(
        "b.ts",
        &[
            "-ss",
            "0.8",
            "-i",
            input,
            "-frames:v",
            "20",
            "-output_ts_offset",
            "1.2",
        ],
    ));
    stream.extend(piece("c.ts", &["-ss", "1.6", "-i", input]));
    let broken = dir.path().join("broken.ts");
    std::fs::write(&broken, stream).unwrap();

    let output = succeeds(tracker().arg(&broken).args([
        "--no-preview",
        "--no-publish",
        "--fast",
        "--jsonl",
        "-",
    ]));
    let frames = recorded_lines(&output.stdout);
    assert!(frames.len() >= 60, "{} frames", frames.len());
    for pair in frames.windows(2) {
        assert!(
            pair[1].t_us > pair[0].t_us,
            "frame {} at {} µs after frame {} at {} µs",
            pair[1].frame,
            pair[1].t_us,
            pair[0].frame,
            pair[0].t_us
        );
        assert_eq!(pair[1].t_us, pair[1].params.t_us);
    }
    // The container's clock while it increases, the frame rate's (said so) once it goes back.
    let noted: Vec<u64> = frames
        .iter()
        .filter(|f| f.clock == Some(kamen_protocol::ClockNote::FrameRate))
        .map(|f| f.frame)
        .collect();
    assert_eq!(noted.first(), Some(&40), "{noted:?}");
    assert!(frames[..40].iter().all(|f| f.clock.is_none()));
    let jump = frames[20].t_us - frames[19].t_us;
    assert!(jump > 400_000, "the container's own gap is kept: {jump} µs");
    assert_eq!(frames[40].t_us - frames[39].t_us, 40_000);
}
