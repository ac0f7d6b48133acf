//! The real `kamen-relay` binary: start-up errors, SIGTERM, memory under slow subscribers.

mod common;

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use common::*;

const BINARY: &str = env!("CARGO_BIN_EXE_kamen-relay");

fn relay_command(args: &[&str]) -> Command {
    let mut command = Command::new(BINARY);
    command
        .args(["--port", "0", "--token", TOKEN])
        .args(args)
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null());
    command
}

/// Starts the binary and reads its banner for the address it listens on.
fn spawn_relay(args: &[&str]) -> (Child, SocketAddr) {
    let mut child = relay_command(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let first = lines.next().expect("a banner").unwrap();
    let addr = first
        .split_once(" listening on ")
        .unwrap_or_else(|| panic!("unexpected banner {first:?}"))
        .1
        .parse()
        .unwrap();
    // Keep draining stdout so the relay can never block on it.
    std::thread::spawn(move || lines.for_each(drop));
    (child, addr)
}

fn wait_for_exit(child: &mut Child) -> ExitStatus {
    let deadline = Instant::now() + WAIT;
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return status;
        }
        assert!(Instant::now() < deadline, "the relay did not exit");
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Runs the binary with exactly `args` to its (quick) exit: status and stderr.
fn run_to_failure(args: &[&str]) -> (ExitStatus, String) {
    let mut child = Command::new(BINARY)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let status = wait_for_exit(&mut child);
    let mut stderr = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut stderr).unwrap();
    (status, stderr)
}

fn terminate(child: &Child) {
    let status = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
}

fn rss_kib(child: &Child) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{}/status", child.id())).unwrap();
    let line = status.lines().find(|l| l.starts_with("VmRSS:")).unwrap();
    line.split_whitespace().nth(1).unwrap().parse().unwrap()
}

#[tokio::test]
async fn sigterm_closes_every_client_with_1001_and_exits_0() {
    let (mut child, addr) = spawn_relay(&[]);
    let mut sub = connect(&ws_url(addr, "/ws/sub/bye")).await.unwrap();
    assert!(next_text(&mut sub).await.contains("welcome"));
    let mut publisher = connect(&ws_url(addr, &format!("/ws/pub/bye?token={TOKEN}")))
        .await
        .unwrap();
    send(&mut publisher, frame(1)).await;
    assert!(next_text(&mut sub).await.contains("publisher_back"));
    assert_eq!(seq_of(&next_text(&mut sub).await), 1);
    terminate(&child);
    for ws in [&mut sub, &mut publisher] {
        let (code, reason, _) = close_frame(ws).await;
        assert_eq!((code, reason.as_str()), (1001, "server shutting down"));
    }
    let status = tokio::task::spawn_blocking(move || wait_for_exit(&mut child))
        .await
        .unwrap();
    assert_eq!(status.code(), Some(0));
}

#[test]
fn start_up_errors_are_one_clear_line_and_a_failure() {
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port().to_string();
    let dir = scratch_dir("errors");
    let garbage = dir.join("garbage.pem");
    std::fs::write(&garbage, "not a certificate\n").unwrap();
    let garbage = garbage.to_str().unwrap();
    let missing = dir.join("missing");
    let missing = missing.to_str().unwrap();
    // A certificate with somebody else's key.
    let (cert, other_key) = (dir.join("cert.pem"), dir.join("other-key.pem"));
    let one = rcgen::generate_simple_self_signed(vec!["localhost".to_owned()]).unwrap();
    let two = rcgen::generate_simple_self_signed(vec!["localhost".to_owned()]).unwrap();
    std::fs::write(&cert, one.cert.pem()).unwrap();
    std::fs::write(&other_key, two.signing_key.serialize_pem()).unwrap();
    let (cert, other_key) = (cert.to_str().unwrap(), other_key.to_str().unwrap());
    let cases: [(&[&str], &str); 8] = [
        (
            &["--port", "0", "--tls-cert", cert, "--tls-key", other_key],
            "does not fit",
        ),
        (&["--port", &port], "already in use"),
        (
            &["--port", "0", "--tls-cert", garbage, "--tls-key", garbage],
            "no certificate in",
        ),
        (
            &["--port", "0", "--tls-cert", missing, "--tls-key", missing],
            "cannot read the TLS certificate",
        ),
        (
            &["--port", "0", "--token-file", missing],
            "cannot read token file",
        ),
        (
            &["--port", "0", "--ping-interval", "0s"],
            "--ping-interval must be longer than 0",
        ),
        (
            &["--port", "0", "--slow-subscriber-timeout", "0ms"],
            "--slow-subscriber-timeout must be longer than 0",
        ),
        (
            &["--port", "0", "--handshake-timeout", "0s"],
            "--handshake-timeout must be longer than 0",
        ),
    ];
    for (args, says) in cases {
        let (status, stderr) = run_to_failure(args);
        assert_eq!(status.code(), Some(1), "{args:?}: {stderr}");
        let lines: Vec<&str> = stderr.lines().collect();
        assert_eq!(lines.len(), 1, "one line: {stderr}");
        assert!(
            lines[0].starts_with("kamen-relay: error: ") && lines[0].contains(says),
            "{stderr}"
        );
    }
    drop(taken);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn subscribers_that_never_read_do_not_grow_the_relays_memory() {
    let (mut child, addr) = spawn_relay(&[
        "--max-publish-rate",
        "100000",
        "--slow-subscriber-timeout",
        "60s",
    ]);
    let mut stalled = Vec::new();
    for _ in 0..4 {
        stalled.push(stalled_subscriber(&addr, "mem").await);
    }
    let (mut reader, _) = subscriber(&addr, "mem").await;
    let mut publisher = publisher(&addr, "mem").await;
    assert!(next_text(&mut reader).await.contains("publisher_back"));
    let frame_bytes = 12_000;
    let mut lockstep = async |from: u64, to: u64| {
        for seq in from..to {
            send(&mut publisher, big_frame(seq, frame_bytes)).await;
            assert_eq!(
                seq_of(&next_text(&mut reader).await),
                seq,
                "the reader lost a frame"
            );
        }
    };
    // Warm up until the stalled sockets are full, then measure.
    lockstep(0, 400).await;
    let before = rss_kib(&child);
    let started = Instant::now();
    let total = 2000;
    lockstep(400, total).await;
    let per_frame = started.elapsed() / (total - 400) as u32;
    let after = rss_kib(&child);
    eprintln!(
        "relay RSS {before} KiB → {after} KiB over {} frames, {per_frame:?} per frame",
        total - 400
    );
    let queued_if_unbounded = (total - 400) * frame_bytes as u64 * 4 / 1024;
    assert!(
        after < before + 8 * 1024,
        "RSS grew from {before} KiB to {after} KiB ({queued_if_unbounded} KiB would be queued)"
    );
    assert!(
        per_frame < Duration::from_millis(5),
        "the reader slowed down: {per_frame:?} per frame"
    );
    // Bounded by design, not by closing them: all four are still connected.
    assert_eq!(
        metric(&addr, "kamen_relay_connections{role=\"subscriber\"}").await,
        5.0
    );
    drop(stalled);
    terminate(&child);
    let status = tokio::task::spawn_blocking(move || wait_for_exit(&mut child))
        .await
        .unwrap();
    assert_eq!(status.code(), Some(0));
}
