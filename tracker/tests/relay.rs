//! Publishing to the real relay binary (and, for the close handshake and a relay that stops
//! reading, to bare websocket servers): order, schema, reconnection (also after a network drop),
//! pacing, the thesis format, replays.

mod common;

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::thread;
use std::time::{Duration, Instant};

use common::*;
use futures_util::{SinkExt, StreamExt};
use kamen_protocol::{FaceFrame, RecordedFrame};
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::protocol::frame::coding::CloseCode;

const LIMIT: Duration = Duration::from_secs(120);
const FRAME: Duration = Duration::from_millis(40);

/// These tests measure pace: one at a time, so that they do not slow each other down.
fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

fn sub_url(relay: &Relay) -> String {
    format!("{}/ws/sub/default", relay.url())
}

#[test]
fn frames_arrive_in_order_and_a_relay_restart_loses_only_the_frames_in_between() {
    let _serial = one_at_a_time();
    let port = free_port();
    let mut relay = Relay::start(port, &[]);
    let first = Subscriber::connect(&sub_url(&relay), Duration::from_secs(5));
    let clip = clip();
    let tracker = Running::spawn(
        tracker()
            .arg(&clip.path)
            .args(["--no-preview", "--loop", "--jsonl", "-", "--token", TOKEN])
            .args(["--relay", &relay.url()]),
    );

    // 30 frames before the restart, 30 after the reconnection.
    let before = first.frames(30, Duration::from_secs(30));
    relay.kill();
    let killed = Instant::now();
    thread::sleep(Duration::from_millis(800));
    let _relay = Relay::start(port, &[]);
    let second = Subscriber::connect(&sub_url(&_relay), Duration::from_secs(5));
    let after = second.frames(30, Duration::from_secs(30));
    interrupt(&tracker.child);
    let (status, lines, stderr) = tracker.finish(Duration::from_secs(15));
    assert!(status.success(), "{stderr}");

    assert_eq!(before.len(), 30, "frames before the restart; {stderr}");
    assert_eq!(after.len(), 30, "frames after the restart; {stderr}");
    assert_contiguous(&before, "before the restart");
    assert_contiguous(&after, "after the reconnection");
    assert!(after[0].1.seq > before.last().unwrap().1.seq);
    for (_, frame) in before.iter().chain(&after) {
        assert_eq!(frame.source, clip.name);
        assert!(frame.face && frame.head.is_some() && frame.eyes.is_some());
    }
    // Delivered at the video's pace: 40 ms apart on average.
    let span = before.last().unwrap().0 - before[0].0;
    let mean = span / (before.len() as u32 - 1);
    assert!(
        mean > Duration::from_millis(30) && mean < Duration::from_millis(55),
        "{mean:?} between frames"
    );

    // The tracker never stalled: every frame of the video went to the JSONL output at the
    // video's pace, also while the relay was away (a blocking connect or send would show as a
    // pause of a second or more; scheduling noise on a busy machine stays well below).
    let recorded: Vec<(Instant, RecordedFrame)> = lines
        .iter()
        .map(|(at, l)| (*at, serde_json::from_str(l).unwrap()))
        .collect();
    for (i, (_, r)) in recorded.iter().enumerate() {
        assert_eq!(r.params.seq, i as u64, "no frame skipped");
    }
    for pair in recorded.windows(2) {
        let gap = pair[1].0 - pair[0].0;
        assert!(
            gap < Duration::from_secs(1),
            "a {gap:?} pause at frame {} (relay killed {:?} before)",
            pair[1].1.params.seq,
            pair[1].0.saturating_duration_since(killed)
        );
    }
    let during_outage = recorded
        .iter()
        .filter(|(at, _)| *at > killed && *at < killed + Duration::from_millis(800))
        .count();
    assert!(
        during_outage >= 14,
        "{during_outage} frames in the 0.8 s without a relay"
    );
    let reconnects = stderr
        .lines()
        .filter(|l| l.contains("relay: connected"))
        .count();
    assert_eq!(reconnects, 2, "{stderr}");
    assert_eq!(
        stderr.lines().filter(|l| l.contains("lost")).count(),
        1,
        "the outage is reported once: {stderr}"
    );
}

/// What a bare websocket server saw of its one client: text messages, and the close code if a
/// close frame came before the connection ended.
type Seen = (usize, Option<CloseCode>);

/// A bare websocket server for one connection, on a free port; `publishing` hears once
/// `signal_after` text messages came.
fn bare_server(signal_after: usize) -> (u16, mpsc::Receiver<()>, thread::JoinHandle<Seen>) {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let (publishing, started) = mpsc::channel();
    let server = thread::spawn(move || {
        let (stream, _) = listener.accept().unwrap();
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        runtime.block_on(async move {
            stream.set_nonblocking(true).unwrap();
            let stream = tokio::net::TcpStream::from_std(stream).unwrap();
            let mut ws = tokio_tungstenite::accept_async(stream).await.unwrap();
            let mut texts = 0;
            while let Some(Ok(message)) = ws.next().await {
                match message {
                    Message::Text(_) => {
                        texts += 1;
                        if texts == signal_after {
                            let _ = publishing.send(());
                        }
                    }
                    Message::Close(frame) => return (texts, frame.map(|f| f.code)),
                    _ => {}
                }
            }
            (texts, None)
        })
    });
    (port, started, server)
}

#[test]
fn ctrl_c_closes_the_websocket_properly_and_flushes_the_recording() {
    let _serial = one_at_a_time();
    let (port, started, server) = bare_server(25);
    let dir = tempfile::tempdir().unwrap();
    let recording = dir.path().join("rec.jsonl");
    let tracker = Running::spawn(
        tracker()
            .arg(clip().path)
            .args(["--no-preview", "--loop", "--jsonl"])
            .arg(&recording)
            .arg("--relay")
            .arg(format!("ws://127.0.0.1:{port}")),
    );
    started
        .recv_timeout(Duration::from_secs(60))
        .expect("the tracker publishes");
    interrupt(&tracker.child);
    let (status, _, stderr) = tracker.finish(Duration::from_secs(15));
    assert!(status.success(), "{stderr}");
    let (texts, code) = server.join().unwrap();
    assert_eq!(code, Some(CloseCode::Normal), "a close frame, code 1000");
    assert!(texts >= 25, "{texts} frames before the stop");
    let text = std::fs::read_to_string(&recording).unwrap();
    assert!(text.ends_with('\n'), "the last line is complete");
    let lines = recorded_lines(text.as_bytes());
    assert!(
        lines.len() >= texts,
        "every published frame was recorded too"
    );
    assert!(stderr.contains("stopping"), "{stderr}");
}

#[test]
fn the_thesis_format_through_the_legacy_relay_is_exactly_the_ten_values() {
    let _serial = one_at_a_time();
    let relay = Relay::start(free_port(), &["--legacy"]);
    let legacy_url = format!("{}/", relay.url());
    let listener = Subscriber::connect(&legacy_url, Duration::from_secs(5));
    let clip = clip();
    succeeds(tracker().arg(&clip.path).args([
        "--no-preview",
        "--format",
        "thesis",
        "--relay",
        &legacy_url,
    ]));
    let texts = listener.texts_until_quiet(Duration::from_secs(2));
    assert_eq!(
        texts.len(),
        75,
        "every frame, as the thesis's server broadcast them"
    );
    let mut expected = [
        "gap", "rot", "nod", "turn", "blinkR", "blinkL", "eye_L_H", "eye_R_H", "eye_L_V", "eye_R_V",
    ];
    expected.sort();
    let mut blink_l = Vec::new();
    for (_, text) in &texts {
        let value: serde_json::Value = serde_json::from_str(text).unwrap();
        let object = value.as_object().expect("a flat object");
        let mut keys: Vec<&str> = object.keys().map(String::as_str).collect();
        keys.sort();
        assert_eq!(keys, expected, "{text}");
        assert!(
            object
                .values()
                .all(|v| v.as_f64().is_some_and(f64::is_finite))
        );
        blink_l.push(object["blinkL"].as_f64().unwrap());
    }
    // The thesis's animator shuts an eye below 0.27: it would blink at the labels.
    let closed = &clip.labels.eyes_closed_frames;
    let shut = closed.iter().filter(|&&i| blink_l[i] < 0.27).count();
    assert!(
        shut * 2 >= closed.len(),
        "{shut} of {} labelled frames shut",
        closed.len()
    );
}

#[test]
fn a_recording_is_published_at_its_original_pace() {
    let _serial = one_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let (recording, original) = record_clip(dir.path());

    let relay = Relay::start(free_port(), &[]);
    let subscriber = Subscriber::connect(&sub_url(&relay), Duration::from_secs(5));
    let started_us = kamen_protocol_now_us();
    succeeds(tracker().arg("--replay").arg(&recording).args([
        "--token",
        TOKEN,
        "--relay",
        &relay.url(),
    ]));
    let received = frames(&subscriber.texts_until_quiet(Duration::from_secs(2)));
    assert_eq!(received.len(), 75);
    assert_contiguous(&received, "replay");
    let span = received.last().unwrap().0 - received[0].0;
    assert!(
        span > FRAME * 70 && span < FRAME * 85,
        "74 intervals of 40 ms took {span:?}"
    );
    for ((_, frame), original) in received.iter().zip(&original) {
        assert!(frame.t_us >= started_us, "re-stamped to now");
        let mut same = frame.clone();
        same.t_us = original.params.t_us;
        same.seq = original.params.seq;
        assert_eq!(same, original.params);
    }
}

fn kamen_protocol_now_us() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_micros() as u64
}

#[test]
fn a_second_publisher_on_a_channel_is_refused() {
    let _serial = one_at_a_time();
    let relay = Relay::start(free_port(), &[]);
    let clip = clip();
    let first = Running::spawn(tracker().arg(&clip.path).args([
        "--no-preview",
        "--loop",
        "--token",
        TOKEN,
        "--relay",
        &relay.url(),
    ]));
    let subscriber = Subscriber::connect(&sub_url(&relay), Duration::from_secs(5));
    // Wait until the first one publishes.
    assert_eq!(subscriber.frames(1, Duration::from_secs(30)).len(), 1);
    let output = run_within(
        tracker()
            .arg(&clip.path)
            .args(["--no-preview", "--token", TOKEN, "--relay", &relay.url()]),
        LIMIT,
    );
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert!(
        stderr
            .lines()
            .last()
            .unwrap()
            .contains("refused the tracker"),
        "{stderr}"
    );
    drop(first);
}

#[test]
fn wss_to_a_relay_with_its_own_certificate() {
    let _serial = one_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let generated = rcgen::generate_simple_self_signed(vec!["localhost".to_owned()]).unwrap();
    let (cert, key) = (dir.path().join("cert.pem"), dir.path().join("key.pem"));
    std::fs::write(&cert, generated.cert.pem()).unwrap();
    std::fs::write(&key, generated.signing_key.serialize_pem()).unwrap();
    let port = free_port();
    let _relay = Relay::start(
        port,
        &[
            "--tls-cert",
            cert.to_str().unwrap(),
            "--tls-key",
            key.to_str().unwrap(),
        ],
    );
    let url = format!("wss://localhost:{port}");
    let subscriber = Subscriber::connect_trusting(
        &format!("{url}/ws/sub/default"),
        generated.cert.der(),
        Duration::from_secs(5),
    );
    let clip = clip();
    succeeds(
        tracker()
            .arg(&clip.path)
            .args([
                "--no-preview",
                "--token",
                TOKEN,
                "--relay",
                &url,
                "--ca-cert",
            ])
            .arg(&cert),
    );
    let received = subscriber.frames(75, Duration::from_secs(10));
    assert_eq!(received.len(), 75);
    assert_contiguous(&received, "over wss");

    // Without the certificate: refused at once, saying what to do.
    let output = run_within(
        tracker()
            .arg(&clip.path)
            .args(["--no-preview", "--token", TOKEN, "--relay", &url]),
        LIMIT,
    );
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    let last = stderr.lines().last().unwrap();
    assert!(
        last.contains("refused the tracker: TLS") && last.contains("--ca-cert"),
        "{stderr}"
    );
}

#[test]
fn a_failure_mid_run_still_closes_the_websocket_properly() {
    let _serial = one_at_a_time();
    let (port, _, server) = bare_server(1);
    // The calibration cannot be saved: its temporary file's name is taken by a directory.
    let dir = tempfile::tempdir().unwrap();
    let profile = dir.path().join("profile.json");
    std::fs::create_dir(dir.path().join("profile.json.tmp")).unwrap();
    let output = run_within(
        tracker()
            .arg(clip().path)
            .args(["--no-preview", "--fast", "--calibrate", "--profile"])
            .arg(&profile)
            .arg("--relay")
            .arg(format!("ws://127.0.0.1:{port}")),
        LIMIT,
    );
    let lines = stderr_lines(&output);
    assert_eq!(output.status.code(), Some(1), "{lines:#?}");
    assert_eq!(
        lines.last().unwrap(),
        &format!(
            "kamen-tracker: error: profile {}: Is a directory (os error 21)",
            profile.display()
        )
    );
    let (texts, code) = server.join().unwrap();
    assert!(texts > 0, "frames were published before the failure");
    assert_eq!(code, Some(CloseCode::Normal), "a close frame, code 1000");
}

#[test]
fn ctrl_c_is_prompt_when_the_relay_stopped_reading() {
    let _serial = one_at_a_time();
    // A recording of two frames 60 s apart: after the first, the tracker sends only pongs.
    let dir = tempfile::tempdir().unwrap();
    let recording = dir.path().join("two.jsonl");
    let line = |seq: u64, t_us: u64| {
        let frame = RecordedFrame {
            frame: seq,
            t_us,
            face: false,
            landmarks: None,
            blendshapes: None,
            params: FaceFrame::new(seq, t_us, "two"),
            clock: None,
        };
        serde_json::to_string(&frame).unwrap() + "\n"
    };
    std::fs::write(&recording, line(0, 1_000_000) + &line(1, 61_000_000)).unwrap();

    // A server with a tiny receive buffer that reads the first frame, then floods pings and
    // reads nothing more: the tracker's pongs fill the connection until it cannot write one.
    let (port_tx, port_rx) = mpsc::channel();
    let (stalled_tx, stalled) = mpsc::channel();
    let (done_tx, done) = mpsc::channel::<()>();
    let server = thread::spawn(move || {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        runtime.block_on(async move {
            let socket = tokio::net::TcpSocket::new_v4().unwrap();
            socket.set_recv_buffer_size(4096).unwrap();
            socket.bind("127.0.0.1:0".parse().unwrap()).unwrap();
            let listener = socket.listen(4).unwrap();
            port_tx.send(listener.local_addr().unwrap().port()).unwrap();
            let (stream, _) = listener.accept().await.unwrap();
            let mut ws = tokio_tungstenite::accept_async(stream).await.unwrap();
            while !matches!(ws.next().await, Some(Ok(Message::Text(_)))) {}
            let ping = Message::Ping(vec![7; 125].into());
            for _ in 0..1_000_000 {
                let sent = tokio::time::timeout(Duration::from_secs(1), ws.send(ping.clone()));
                if sent.await.is_err() {
                    // The tracker no longer reads: it is stuck writing a pong.
                    stalled_tx.send(()).unwrap();
                    break;
                }
            }
            // Hold the connection open, unread, until the test is over.
            let _ = tokio::task::spawn_blocking(move || done.recv()).await;
            drop(ws);
        })
    });
    let port = port_rx.recv().unwrap();
    let tracker = Running::spawn(
        tracker()
            .arg("--replay")
            .arg(&recording)
            .arg("--relay")
            .arg(format!("ws://127.0.0.1:{port}")),
    );
    stalled
        .recv_timeout(Duration::from_secs(60))
        .expect("the tracker stops taking pings");
    interrupt(&tracker.child);
    let interrupted = Instant::now();
    let (status, _, stderr) = tracker.finish(Duration::from_secs(20));
    let stopped_in = interrupted.elapsed();
    drop(done_tx);
    server.join().unwrap();
    assert!(status.success(), "{stderr}");
    assert!(
        stopped_in < Duration::from_secs(8),
        "stopped in {stopped_in:?}"
    );
    assert!(
        stderr.contains("did not take a pong within 3 s"),
        "{stderr}"
    );
}

/// A TCP proxy whose client side can be cut while its side towards the relay stays open and
/// silent: a network drop as the relay sees it (no FIN, nothing more).
struct DroppingProxy {
    port: u16,
    clients: Arc<Mutex<Vec<TcpStream>>>,
}

impl DroppingProxy {
    fn start(relay_port: u16) -> DroppingProxy {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let port = listener.local_addr().unwrap().port();
        let clients = Arc::new(Mutex::new(Vec::new()));
        let accepted = Arc::clone(&clients);
        thread::spawn(move || {
            // The relay sides, kept open until the test ends.
            let mut upstreams = Vec::new();
            for client in listener.incoming() {
                let Ok(client) = client else { return };
                let upstream = TcpStream::connect(("127.0.0.1", relay_port)).unwrap();
                pipe(client.try_clone().unwrap(), upstream.try_clone().unwrap());
                pipe(upstream.try_clone().unwrap(), client.try_clone().unwrap());
                accepted.lock().unwrap().push(client);
                upstreams.push(upstream);
            }
        });
        DroppingProxy { port, clients }
    }

    /// Ends the current connections on the tracker's side only.
    fn cut(&self) {
        for client in self.clients.lock().unwrap().drain(..) {
            let _ = client.shutdown(std::net::Shutdown::Both);
        }
    }
}

/// Copies `from` to `to` on a thread until either fails; `to` is left open.
fn pipe(mut from: TcpStream, mut to: TcpStream) {
    thread::spawn(move || {
        let mut buf = [0u8; 16 * 1024];
        while let Ok(n @ 1..) = from.read(&mut buf) {
            if to.write_all(&buf[..n]).is_err() {
                return;
            }
        }
    });
}

/// The relay's `/healthz`.
fn healthz(port: u16) -> serde_json::Value {
    let mut stream = TcpStream::connect(("127.0.0.1", port)).unwrap();
    stream
        .write_all(b"GET /healthz HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n")
        .unwrap();
    let mut response = String::new();
    stream.read_to_string(&mut response).unwrap();
    let body = response.split_once("\r\n\r\n").unwrap().1;
    serde_json::from_str(body).unwrap()
}

#[test]
fn after_a_network_drop_the_tracker_replaces_its_stale_connection() {
    let _serial = one_at_a_time();
    let relay = Relay::start(free_port(), &[]);
    let proxy = DroppingProxy::start(relay.port);
    let subscriber = Subscriber::connect(&sub_url(&relay), Duration::from_secs(5));
    let tracker = Running::spawn(
        tracker()
            .args(["--idle", "--token", TOKEN])
            .args(["--relay", &format!("ws://127.0.0.1:{}", proxy.port)]),
    );
    let before = subscriber.frames(10, Duration::from_secs(20));
    assert_eq!(before.len(), 10);
    // The relay still holds the old connection (until its idle timeout, 45 s) when the tracker
    // comes back: the same tracker takes its place, nobody is refused.
    proxy.cut();
    let after = subscriber.frames(30, Duration::from_secs(20));
    assert_eq!(after.len(), 30, "frames after the drop");
    assert_contiguous(&after, "after the reconnection");
    assert!(after[0].1.seq > before.last().unwrap().1.seq);
    let deadline = Instant::now() + Duration::from_secs(10);
    while healthz(relay.port)["connections"]["publisher"] != 1 {
        assert!(Instant::now() < deadline, "the stale connection stays open");
        thread::sleep(Duration::from_millis(50));
    }
    interrupt(&tracker.child);
    let (status, _, stderr) = tracker.finish(Duration::from_secs(15));
    assert!(status.success(), "{stderr}");
    let connected = stderr.matches("relay: connected").count();
    assert_eq!(connected, 2, "{stderr}");
    assert!(!stderr.contains("refused"), "{stderr}");
}
