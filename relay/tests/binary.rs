//! The real `kamen-relay` binary: start-up errors, SIGTERM, memory under slow subscribers.

mod common;

use std::process::Child;
use std::time::{Duration, Instant};

use common::*;

fn rss_kib(child: &Child) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{}/status", child.id())).unwrap();
    let line = status.lines().find(|l| l.starts_with("VmRSS:")).unwrap();
    line.split_whitespace().nth(1).unwrap().parse().unwrap()
}

#[tokio::test]
async fn sigterm_closes_every_client_with_1001_and_exits_0() {
    let mut relay = RelayProcess::start(&[]);
    let addr = relay.addr;
    let mut sub = connect(&ws_url(addr, "/ws/sub/bye")).await.unwrap();
    assert!(next_text(&mut sub).await.contains("welcome"));
    let mut publisher = connect(&ws_url(addr, &format!("/ws/pub/bye?token={TOKEN}")))
        .await
        .unwrap();
    send(&mut publisher, frame(1)).await;
    assert!(next_text(&mut sub).await.contains("publisher_back"));
    assert_eq!(seq_of(&next_text(&mut sub).await), 1);
    relay.terminate();
    for ws in [&mut sub, &mut publisher] {
        let (code, reason, _) = close_frame(ws).await;
        assert_eq!((code, reason.as_str()), (1001, "server shutting down"));
    }
    let status = tokio::task::spawn_blocking(move || relay.wait_for_exit())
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
    let mut relay = RelayProcess::start(&[
        "--max-publish-rate",
        "100000",
        "--slow-subscriber-timeout",
        "60s",
    ]);
    let addr = relay.addr;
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
    let before = rss_kib(&relay.child);
    let started = Instant::now();
    let total = 2000;
    lockstep(400, total).await;
    let per_frame = started.elapsed() / (total - 400) as u32;
    let after = rss_kib(&relay.child);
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
    relay.terminate();
    let status = tokio::task::spawn_blocking(move || relay.wait_for_exit())
        .await
        .unwrap();
    assert_eq!(status.code(), Some(0));
}
