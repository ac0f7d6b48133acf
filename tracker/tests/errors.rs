//! Every fatal error is one clear line on stderr and a non-zero exit.

mod common;

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use common::*;

const LIMIT: Duration = Duration::from_secs(60);

/// Runs the tracker and returns (exit code, the error line), checking the error is the last
/// line and said once.
fn fails(cmd: &mut Command) -> (i32, String) {
    let output = run_within(cmd, LIMIT);
    let lines = stderr_lines(&output);
    let errors: Vec<_> = lines
        .iter()
        .filter(|l| l.starts_with("kamen-tracker: error: "))
        .collect();
    assert_eq!(errors.len(), 1, "one error line in {lines:#?}");
    assert_eq!(
        lines.last(),
        Some(errors[0]),
        "the error comes last: {lines:#?}"
    );
    assert!(!output.status.success());
    (
        output.status.code().expect("an exit code"),
        errors[0].clone(),
    )
}

#[test]
fn a_camera_that_does_not_exist() {
    let (code, line) = fails(tracker().args(["7", "--no-preview", "--no-publish"]));
    assert_eq!(code, 1);
    assert_eq!(
        line,
        "kamen-tracker: error: camera 7 could not be opened: no such device \
         (/dev/video7 does not exist)"
    );
    let output = run_within(tracker().args(["7", "--no-preview", "--no-publish"]), LIMIT);
    assert_eq!(stderr_lines(&output).len(), 1, "nothing but the error");
}

#[test]
fn a_missing_file() {
    let (code, line) = fails(tracker().args(["/no/such/clip.mp4", "--no-preview"]));
    assert_eq!(code, 1);
    assert_eq!(
        line,
        "kamen-tracker: error: /no/such/clip.mp4: no such file"
    );
    let (_, line) = fails(tracker().args(["--replay", "/no/such/rec.jsonl"]));
    assert_eq!(
        line,
        "kamen-tracker: error: /no/such/rec.jsonl: no such file"
    );
}

fn truncated_copy(dir: &Path, bytes: usize) -> std::path::PathBuf {
    let data = std::fs::read(clip().path).unwrap();
    let path = dir.join(format!("truncated-{bytes}.mpg"));
    std::fs::write(&path, &data[..bytes]).unwrap();
    path
}

#[test]
fn corrupt_videos() {
    let dir = tempfile::tempdir().unwrap();
    // Cut after its first frame: FFmpeg opens it, then decoding breaks off.
    let cut = truncated_copy(dir.path(), 2000);
    let (code, line) = fails(tracker().arg(&cut).args(["--no-preview", "--no-publish"]));
    assert_eq!(code, 1);
    assert!(
        line.ends_with("corrupt or truncated video: decoding stopped after 1 of 3600 frames")
            && line.contains("truncated-2000.mpg"),
        "{line}"
    );
    // The stream without its first 5000 bytes: opens, decodes part of it.
    let data = std::fs::read(clip().path).unwrap();
    let headless = dir.path().join("headless.mpg");
    std::fs::write(&headless, &data[5000..]).unwrap();
    let (_, line) = fails(
        tracker()
            .arg(&headless)
            .args(["--no-preview", "--no-publish"]),
    );
    assert!(line.contains("corrupt or truncated video"), "{line}");
    // Bytes that are no video at all.
    let garbage = dir.path().join("garbage.mp4");
    std::fs::write(
        &garbage,
        (0..100_000u32)
            .map(|i| (i * 7919 % 251) as u8)
            .collect::<Vec<_>>(),
    )
    .unwrap();
    let (code, line) = fails(
        tracker()
            .arg(&garbage)
            .args(["--no-preview", "--no-publish"]),
    );
    assert_eq!(code, 1);
    assert!(
        line.ends_with(
            "garbage.mp4: not a video or image OpenCV can read (unknown format or corrupt file)"
        ),
        "{line}"
    );
}

#[test]
fn an_unreachable_relay_with_no_retry() {
    let port = free_port();
    let (code, line) = fails(
        tracker()
            .arg(clip().path)
            .args(["--no-preview", "--no-retry", "--relay"])
            .arg(format!("ws://127.0.0.1:{port}")),
    );
    assert_eq!(code, 1);
    assert_eq!(
        line,
        format!(
            "kamen-tracker: error: relay ws://127.0.0.1:{port}/ws/pub/default is not reachable: \
             Connection refused (os error 111)"
        )
    );
}

#[test]
fn the_default_relay_absent_is_only_a_warning() {
    // Without --relay the tracker is useful anyway (preview, files): it keeps retrying quietly.
    if std::net::TcpStream::connect("127.0.0.1:8765").is_ok() {
        eprintln!("skipped: something listens on the default relay port of this machine");
        return;
    }
    let output = run_within(
        tracker()
            .arg(clip().path)
            .args(["--no-preview", "--jsonl", "/dev/null"]),
        LIMIT,
    );
    let lines = stderr_lines(&output);
    assert!(output.status.success(), "{lines:#?}");
    let warnings: Vec<_> = lines
        .iter()
        .filter(|l| l.contains("not reachable"))
        .collect();
    assert_eq!(warnings.len(), 1, "said once: {lines:#?}");
    assert!(
        warnings[0].contains("retrying in the background"),
        "{lines:#?}"
    );
    assert!(
        lines
            .iter()
            .any(|l| l.ends_with("relay: 0 of 75 frames sent over 0 connections")),
        "{lines:#?}"
    );
}

#[test]
fn bad_config_and_profile_files() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("tracker.json");
    std::fs::write(
        &config,
        r#"{"rig": {"smoothing": {"blink": {"min_cutof": 1}}}}"#,
    )
    .unwrap();
    let (code, line) = fails(tracker().args(["--no-preview", "--config"]).arg(&config));
    assert_eq!(code, 1);
    assert!(
        line.starts_with(&format!(
            "kamen-tracker: error: config {}: unknown field `min_cutof`",
            config.display()
        )),
        "{line}"
    );

    let profile = dir.path().join("profile.json");
    std::fs::write(&profile, "{\"head_offset\": \"sideways\"}").unwrap();
    let (code, line) = fails(
        tracker()
            .arg(clip().path)
            .args(["--no-preview", "--no-publish", "--profile"])
            .arg(&profile),
    );
    assert_eq!(code, 1);
    assert!(line.contains("not a kamen calibration profile"), "{line}");

    let (_, line) = fails(
        tracker()
            .arg(clip().path)
            .args(["--no-preview", "--no-publish", "--profile"])
            .arg(dir.path().join("none.json")),
    );
    assert!(
        line.ends_with("none.json: no such file (create it with --calibrate)"),
        "{line}"
    );
}

#[test]
fn a_bad_command_line_exits_with_2() {
    let (code, line) = fails(tracker().args(["--channel", "a b", "--no-preview"]));
    assert_eq!(code, 2);
    assert!(line.contains("--channel"), "{line}");
    let output = run_within(tracker().args(["--format", "xml"]), LIMIT);
    assert_eq!(output.status.code(), Some(2), "clap's own usage errors");
}

#[test]
fn a_relay_that_refuses_the_token() {
    let relay = Relay::start(free_port(), &[]);
    let (code, line) = fails(
        tracker()
            .arg(clip().path)
            .args(["--no-preview", "--token", "wrong", "--relay"])
            .arg(relay.url()),
    );
    assert_eq!(code, 1);
    assert!(
        line.contains("refused the tracker: HTTP 401") && line.contains("--token"),
        "{line}"
    );
}
