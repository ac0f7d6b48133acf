//! Running the real programs from tests: the tracker binary, the relay binary, websocket
//! subscribers. Every child has a deadline and is killed when a test ends, passed or not.
#![allow(dead_code)]

use std::io::{BufRead, BufReader, Read};
use std::net::{TcpListener, TcpStream};
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::sync::OnceLock;
use std::sync::mpsc;
use std::thread;
use std::time::{Duration, Instant};

use futures_util::StreamExt;
use kamen_protocol::{FaceFrame, RecordedFrame};
use tokio_tungstenite::tungstenite::Message;

pub const TOKEN: &str = "test-token";

/// The clip most tests track, with its labels.
pub fn clip() -> kamen_testdata::GridClip {
    kamen_testdata::grid_clip("bbaf2n")
}

pub fn tracker() -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_kamen-tracker"));
    // A profile on the machine running the tests must not change what they see.
    cmd.env_remove("KAMEN_TOKEN")
        .env("XDG_CONFIG_HOME", empty_config_dir());
    cmd
}

fn empty_config_dir() -> PathBuf {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| tempfile::tempdir().expect("temp dir"))
        .path()
        .to_path_buf()
}

/// Starts `cmd` with stdout and stderr piped to the test.
fn spawn_piped(cmd: &mut Command) -> Child {
    cmd.stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the program starts")
}

/// Runs to completion within `limit` (killed and failed otherwise).
pub fn run_within(cmd: &mut Command, limit: Duration) -> Output {
    let mut child = spawn_piped(cmd);
    let stdout = read_all(child.stdout.take().unwrap());
    let stderr = read_all(child.stderr.take().unwrap());
    let status = wait_within(&mut child, limit);
    let stderr = stderr.join().unwrap();
    let Some(status) = status else {
        panic!(
            "{cmd:?} did not finish within {limit:?}; stderr:\n{}",
            String::from_utf8_lossy(&stderr)
        );
    };
    Output {
        status,
        stdout: stdout.join().unwrap(),
        stderr,
    }
}

fn read_all(mut pipe: impl Read + Send + 'static) -> thread::JoinHandle<Vec<u8>> {
    thread::spawn(move || {
        let mut bytes = Vec::new();
        let _ = pipe.read_to_end(&mut bytes);
        bytes
    })
}

/// Waits for a child; kills it and returns `None` past the deadline.
pub fn wait_within(child: &mut Child, limit: Duration) -> Option<ExitStatus> {
    let deadline = Instant::now() + limit;
    loop {
        if let Some(status) = child.try_wait().expect("wait") {
            return Some(status);
        }
        if Instant::now() >= deadline {
            let _ = child.kill();
            let _ = child.wait();
            return None;
        }
        thread::sleep(Duration::from_millis(20));
    }
}

pub fn interrupt(child: &Child) {
    let status = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .expect("kill runs");
    assert!(status.success());
}

pub fn stderr_lines(output: &Output) -> Vec<String> {
    String::from_utf8_lossy(&output.stderr)
        .lines()
        .map(str::to_string)
        .collect()
}

pub fn recorded_lines(stdout: &[u8]) -> Vec<RecordedFrame> {
    String::from_utf8_lossy(stdout)
        .lines()
        .map(|line| serde_json::from_str(line).expect("a recorded frame per line"))
        .collect()
}

/// A child whose stdout lines are collected, with their arrival time, on a thread; killed on
/// drop.
pub struct Running {
    pub child: Child,
    lines: mpsc::Receiver<(Instant, String)>,
    stderr: Option<thread::JoinHandle<Vec<u8>>>,
}

impl Running {
    pub fn spawn(cmd: &mut Command) -> Running {
        let mut child = spawn_piped(cmd);
        let (tx, lines) = mpsc::channel();
        let stdout = child.stdout.take().unwrap();
        thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if tx.send((Instant::now(), line)).is_err() {
                    break;
                }
            }
        });
        let stderr = Some(read_all(child.stderr.take().unwrap()));
        Running {
            child,
            lines,
            stderr,
        }
    }

    pub fn next_line(&self, limit: Duration) -> Option<(Instant, String)> {
        self.lines.recv_timeout(limit).ok()
    }

    /// Waits for the exit; returns the status, every stdout line with its arrival, stderr.
    pub fn finish(mut self, limit: Duration) -> (ExitStatus, Vec<(Instant, String)>, String) {
        let status = wait_within(&mut self.child, limit);
        let stderr =
            String::from_utf8_lossy(&self.stderr.take().unwrap().join().unwrap()).into_owned();
        let status =
            status.unwrap_or_else(|| panic!("did not finish within {limit:?}; stderr:\n{stderr}"));
        let lines = self.lines.try_iter().collect();
        (status, lines, stderr)
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A UDP socket on a free local port (for VMC), reads giving up after half a second of quiet.
pub fn udp_receiver() -> (std::net::UdpSocket, u16) {
    let socket = std::net::UdpSocket::bind("127.0.0.1:0").expect("a UDP socket");
    socket
        .set_read_timeout(Some(Duration::from_millis(500)))
        .unwrap();
    let port = socket.local_addr().unwrap().port();
    (socket, port)
}

pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free port")
        .port()
}

/// The relay binary of this workspace: `KAMEN_RELAY_BIN`, else the one beside the tracker
/// binary (`cargo test --workspace` has built it), rebuilt first when missing or older than
/// the relay's sources (e.g. `cargo test -p kamen-tracker` alone).
pub fn relay_binary() -> PathBuf {
    static BINARY: OnceLock<PathBuf> = OnceLock::new();
    BINARY
        .get_or_init(|| {
            if let Some(path) = std::env::var_os("KAMEN_RELAY_BIN") {
                return PathBuf::from(path);
            }
            let tracker = PathBuf::from(env!("CARGO_BIN_EXE_kamen-tracker"));
            let profile_dir = tracker.parent().expect("binary directory");
            let binary = profile_dir.join("kamen-relay");
            let root = kamen_testdata::workspace_root();
            let sources = newest_change(&[root.join("relay"), root.join("crates/protocol")]);
            let built = std::fs::metadata(&binary).and_then(|m| m.modified()).ok();
            if built.is_some_and(|built| built >= sources) {
                return binary;
            }
            let mut cargo = Command::new(env!("CARGO"));
            cargo
                .args([
                    "build",
                    "--quiet",
                    "-p",
                    "kamen-relay",
                    "--bin",
                    "kamen-relay",
                ])
                .env(
                    "CARGO_TARGET_DIR",
                    profile_dir.parent().expect("target directory"),
                );
            if profile_dir.file_name().is_some_and(|n| n == "release") {
                cargo.arg("--release");
            }
            let status = cargo.status().expect("cargo runs");
            assert!(status.success(), "building kamen-relay failed");
            binary
        })
        .clone()
}

/// The latest modification time of any file under `dirs` (build output excluded).
fn newest_change(dirs: &[PathBuf]) -> std::time::SystemTime {
    let mut newest = std::time::UNIX_EPOCH;
    let mut pending: Vec<PathBuf> = dirs.to_vec();
    while let Some(dir) = pending.pop() {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for entry in entries.flatten() {
            let path = entry.path();
            if path.is_dir() {
                if path
                    .file_name()
                    .is_some_and(|n| n != "target" && n != "tests")
                {
                    pending.push(path);
                }
            } else if let Ok(modified) = entry.metadata().and_then(|m| m.modified()) {
                newest = newest.max(modified);
            }
        }
    }
    newest
}

/// A running relay; killed on drop.
pub struct Relay {
    pub port: u16,
    child: Child,
}

impl Relay {
    pub fn start(port: u16, extra: &[&str]) -> Relay {
        let child = Command::new(relay_binary())
            .args(["--port", &port.to_string(), "--token", TOKEN])
            .args(extra)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("the relay starts");
        let relay = Relay { port, child };
        let deadline = Instant::now() + Duration::from_secs(20);
        while TcpStream::connect(("127.0.0.1", port)).is_err() {
            assert!(
                Instant::now() < deadline,
                "the relay did not start listening"
            );
            thread::sleep(Duration::from_millis(20));
        }
        relay
    }

    pub fn url(&self) -> String {
        format!("ws://127.0.0.1:{}", self.port)
    }

    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Relay {
    fn drop(&mut self) {
        self.kill();
    }
}

/// What a websocket client received.
#[derive(Debug)]
pub enum Event {
    Text(Instant, String),
    Closed,
}

/// A websocket client on its own thread, reporting every text message.
pub struct Subscriber {
    events: mpsc::Receiver<Event>,
}

impl Subscriber {
    /// Connects (retrying until `limit`) and starts listening.
    pub fn connect(url: &str, limit: Duration) -> Subscriber {
        Self::connect_with(url, None, limit)
    }

    /// Over `wss://`, trusting `cert` (DER).
    pub fn connect_trusting(url: &str, cert: &[u8], limit: Duration) -> Subscriber {
        let connector =
            tokio_tungstenite::Connector::Rustls(kamen_testdata::tls_client_trusting(cert));
        Self::connect_with(url, Some(connector), limit)
    }

    fn connect_with(
        url: &str,
        connector: Option<tokio_tungstenite::Connector>,
        limit: Duration,
    ) -> Subscriber {
        let (tx, events) = mpsc::channel();
        let (ready_tx, ready) = mpsc::channel();
        let url = url.to_string();
        thread::spawn(move || {
            let runtime = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .unwrap();
            runtime.block_on(async move {
                let deadline = Instant::now() + limit;
                let mut ws = loop {
                    let attempt = tokio_tungstenite::connect_async_tls_with_config(
                        url.as_str(),
                        None,
                        false,
                        connector.clone(),
                    );
                    match attempt.await {
                        Ok((ws, _)) => break ws,
                        Err(e) if Instant::now() > deadline => {
                            let _ = ready_tx.send(Err(e.to_string()));
                            return;
                        }
                        Err(_) => tokio::time::sleep(Duration::from_millis(20)).await,
                    }
                };
                let _ = ready_tx.send(Ok(()));
                while let Some(Ok(message)) = ws.next().await {
                    if let Message::Text(text) = message
                        && tx
                            .send(Event::Text(Instant::now(), text.to_string()))
                            .is_err()
                    {
                        return;
                    }
                }
                let _ = tx.send(Event::Closed);
            });
        });
        match ready.recv_timeout(limit + Duration::from_secs(5)) {
            Ok(Ok(())) => Subscriber { events },
            Ok(Err(e)) => panic!("cannot subscribe: {e}"),
            Err(_) => panic!("subscribing timed out"),
        }
    }

    pub fn next(&self, limit: Duration) -> Option<Event> {
        self.events.recv_timeout(limit).ok()
    }

    /// The next `count` face frames (control messages skipped), checked against the schema;
    /// fewer if they do not come within `limit`.
    pub fn frames(&self, count: usize, limit: Duration) -> Vec<(Instant, FaceFrame)> {
        let deadline = Instant::now() + limit;
        let mut texts = Vec::new();
        while texts.len() < count {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.next(left) {
                Some(Event::Text(at, text)) if !is_control(&text) => texts.push((at, text)),
                Some(Event::Text(..)) => {}
                Some(Event::Closed) | None => break,
            }
        }
        frames(&texts)
    }

    /// Every text message until the connection closes or nothing comes for `quiet`.
    pub fn texts_until_quiet(&self, quiet: Duration) -> Vec<(Instant, String)> {
        let mut texts = Vec::new();
        while let Some(Event::Text(at, text)) = self.next(quiet) {
            texts.push((at, text));
        }
        texts
    }
}

/// A relay control message (welcome, publisher gone or back) rather than a frame.
pub fn is_control(text: &str) -> bool {
    text.contains("\"type\"")
}

/// The face frames among the texts (control messages left out), checked against the schema.
pub fn frames(texts: &[(Instant, String)]) -> Vec<(Instant, FaceFrame)> {
    texts
        .iter()
        .filter(|(_, t)| !is_control(t))
        .map(|(at, t)| {
            let frame = kamen_protocol::parse_frame(t)
                .unwrap_or_else(|e| panic!("not a valid face frame ({e}): {t}"));
            (*at, frame)
        })
        .collect()
}

/// Asserts that sequence numbers go up by one.
pub fn assert_contiguous(frames: &[(Instant, FaceFrame)], what: &str) {
    for pair in frames.windows(2) {
        assert_eq!(
            pair[1].1.seq,
            pair[0].1.seq + 1,
            "{what}: frame {} followed by {}",
            pair[0].1.seq,
            pair[1].1.seq
        );
    }
}

/// Runs the tracker to completion (within two minutes) and asserts that it succeeded.
pub fn succeeds(cmd: &mut Command) -> Output {
    let output = run_within(cmd, Duration::from_secs(120));
    assert!(
        output.status.success(),
        "{cmd:?} failed:\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    output
}

/// Tracks the test clip into a JSONL recording in `dir`.
pub fn record_clip(dir: &std::path::Path) -> (PathBuf, Vec<RecordedFrame>) {
    let recording = dir.join("rec.jsonl");
    succeeds(
        tracker()
            .arg(clip().path)
            .args(["--no-preview", "--no-publish", "--jsonl"])
            .arg(&recording),
    );
    let frames = recorded_lines(&std::fs::read(&recording).expect("the recording"));
    assert_eq!(frames.len(), 75);
    (recording, frames)
}
