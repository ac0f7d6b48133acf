//! Real-socket helpers shared by the relay's integration tests.
#![allow(dead_code)] // each test binary uses a different subset

mod process;
#[allow(unused_imports)] // not every test binary runs programs
pub use process::*;

use std::future::Future;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use clap::Parser;
use futures_util::{SinkExt, StreamExt};
use kamen_protocol::{Eyes, FaceFrame, Head, Mouth};
use kamen_relay::{Args, Relay};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpSocket, TcpStream};
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::http::HeaderValue;
use tokio_tungstenite::tungstenite::protocol::CloseFrame;
use tokio_tungstenite::tungstenite::{Error as WsError, Message};
use tokio_tungstenite::{MaybeTlsStream, WebSocketStream};

pub const TOKEN: &str = "test-token-0123456789";
/// Longest any single wait in a test may take before it fails.
pub const WAIT: Duration = Duration::from_secs(10);

pub type Ws = WebSocketStream<MaybeTlsStream<TcpStream>>;

/// A relay to talk to: one in this process, or a child process's address.
pub trait Target {
    fn addr(&self) -> SocketAddr;
}

impl Target for Relay {
    fn addr(&self) -> SocketAddr {
        self.local_addr()
    }
}

impl Target for SocketAddr {
    fn addr(&self) -> SocketAddr {
        *self
    }
}

/// Starts a relay in this process on a free loopback port, with the test token and no
/// animator, plus `extra` flags.
pub async fn start(extra: &[&str]) -> Relay {
    let mut args = vec!["kamen-relay", "--port", "0", "--token", TOKEN];
    if !extra.contains(&"--web-root") {
        args.extend(["--web-root", "/nonexistent/kamen-web-root"]);
    }
    args.extend_from_slice(extra);
    let settings = Args::try_parse_from(args).unwrap().resolve().unwrap();
    Relay::start(settings).await.unwrap()
}

/// A fresh empty directory, removed again when dropped.
pub struct Scratch(PathBuf);

pub fn scratch_dir(name: &str) -> Scratch {
    let dir = std::env::temp_dir().join(format!("kamen-relay-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    Scratch(dir)
}

impl std::ops::Deref for Scratch {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

pub fn now_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_micros() as u64
}

/// A complete, valid face frame.
pub fn frame(seq: u64) -> String {
    let mut f = FaceFrame::new(seq, now_us(), "test");
    f.face = true;
    f.head = Some(Head {
        yaw: 0.1,
        pitch: -0.05,
        ..Head::default()
    });
    f.eyes = Some(Eyes {
        blink_l: 0.2,
        blink_r: 0.3,
        ..Eyes::default()
    });
    f.mouth = Some(Mouth {
        open: (seq % 10) as f32 / 10.0,
        ..Mouth::default()
    });
    f.to_json()
}

/// A valid frame of about `bytes` bytes (long blendshape names), to fill sockets quickly.
pub fn big_frame(seq: u64, bytes: usize) -> String {
    let mut f = FaceFrame::new(seq, now_us(), "test");
    let mut i = 0;
    while f.to_json().len() + 70 < bytes && i < kamen_protocol::MAX_SHAPES {
        f.shapes.insert(format!("{i:03}{}", "x".repeat(56)), 0.5);
        i += 1;
    }
    f.to_json()
}

pub fn seq_of(text: &str) -> u64 {
    serde_json::from_str::<FaceFrame>(text).unwrap().seq
}

pub fn ws_url(addr: SocketAddr, path: &str) -> String {
    format!("ws://{addr}{path}")
}

pub async fn connect(url: &str) -> Result<Ws, WsError> {
    tokio::time::timeout(WAIT, tokio_tungstenite::connect_async(url))
        .await
        .expect("connect timed out")
        .map(|(ws, _)| ws)
}

/// Connects with extra request headers (e.g. Origin, Authorization).
pub async fn connect_with(url: &str, headers: &[(&'static str, &str)]) -> Result<Ws, WsError> {
    let mut request = url.into_client_request().unwrap();
    for (name, value) in headers {
        request
            .headers_mut()
            .insert(*name, HeaderValue::from_str(value).unwrap());
    }
    tokio::time::timeout(WAIT, tokio_tungstenite::connect_async(request))
        .await
        .expect("connect timed out")
        .map(|(ws, _)| ws)
}

/// The HTTP status of a refused websocket handshake.
pub fn refused_status(result: Result<Ws, WsError>) -> u16 {
    match result {
        Err(WsError::Http(response)) => response.status().as_u16(),
        Err(other) => panic!("expected an HTTP refusal, got {other}"),
        Ok(_) => panic!("expected a refusal, the websocket was accepted"),
    }
}

pub async fn publisher(relay: &impl Target, channel: &str) -> Ws {
    let url = ws_url(relay.addr(), &format!("/ws/pub/{channel}?token={TOKEN}"));
    connect(&url).await.expect("publisher connects")
}

/// A subscriber, with its welcome message already read and returned.
pub async fn subscriber(relay: &impl Target, channel: &str) -> (Ws, serde_json::Value) {
    let url = ws_url(relay.addr(), &format!("/ws/sub/{channel}"));
    let mut ws = connect(&url).await.expect("subscriber connects");
    let welcome: serde_json::Value = serde_json::from_str(&next_text(&mut ws).await).unwrap();
    assert_eq!(welcome["type"], "welcome", "{welcome}");
    (ws, welcome)
}

/// A subscriber with a tiny receive buffer that will never be read: its socket fills fast.
pub async fn stalled_subscriber(relay: &impl Target, channel: &str) -> WebSocketStream<TcpStream> {
    stalled_client(relay, &format!("/ws/sub/{channel}")).await
}

/// A websocket on `path` with a tiny receive buffer, for a client that will not read.
pub async fn stalled_client(relay: &impl Target, path: &str) -> WebSocketStream<TcpStream> {
    let socket = TcpSocket::new_v4().unwrap();
    socket.set_recv_buffer_size(4096).unwrap();
    let stream = socket.connect(relay.addr()).await.unwrap();
    let url = ws_url(relay.addr(), path);
    let (ws, _) = tokio_tungstenite::client_async(url, stream).await.unwrap();
    ws
}

/// The next text message (pings and pongs skipped); panics on close or after [`WAIT`].
pub async fn next_text<S>(ws: &mut WebSocketStream<S>) -> String
where
    S: tokio::io::AsyncRead + tokio::io::AsyncWrite + Unpin,
{
    let deadline = Instant::now() + WAIT;
    loop {
        let message = tokio::time::timeout_at(deadline.into(), ws.next())
            .await
            .expect("no message in time");
        match message {
            Some(Ok(Message::Text(text))) => return text.to_string(),
            Some(Ok(Message::Ping(_) | Message::Pong(_))) => continue,
            other => panic!("expected a text message, got {other:?}"),
        }
    }
}

/// A task reading `publisher_back`, then `frames` texts, returned.
pub fn read_after_back(mut ws: Ws, frames: usize) -> tokio::task::JoinHandle<Vec<String>> {
    tokio::spawn(async move {
        let back: serde_json::Value = serde_json::from_str(&next_text(&mut ws).await).unwrap();
        assert_eq!(back["type"], "publisher_back");
        let mut got = Vec::with_capacity(frames);
        while got.len() < frames {
            got.push(next_text(&mut ws).await);
        }
        got
    })
}

/// Reads until the close frame and returns it (code, reason); text before it is returned too.
pub async fn close_frame<S>(ws: &mut WebSocketStream<S>) -> (u16, String, Vec<String>)
where
    S: tokio::io::AsyncRead + tokio::io::AsyncWrite + Unpin,
{
    let deadline = Instant::now() + WAIT;
    let mut texts = Vec::new();
    loop {
        let message = tokio::time::timeout_at(deadline.into(), ws.next())
            .await
            .expect("no close frame in time");
        match message {
            Some(Ok(Message::Close(Some(CloseFrame { code, reason })))) => {
                return (code.into(), reason.to_string(), texts);
            }
            Some(Ok(Message::Text(text))) => texts.push(text.to_string()),
            Some(Ok(Message::Ping(_) | Message::Pong(_))) => continue,
            other => panic!("expected a close frame, got {other:?}"),
        }
    }
}

pub async fn send<S>(ws: &mut WebSocketStream<S>, text: impl Into<String>)
where
    S: tokio::io::AsyncRead + tokio::io::AsyncWrite + Unpin,
{
    ws.send(Message::text(text.into())).await.expect("send");
}

/// A plain HTTP/1.1 GET: (status, body).
pub async fn http_get(addr: SocketAddr, path: &str) -> (u16, Vec<u8>) {
    try_http_get(addr, path).await.expect("an HTTP response")
}

/// A plain HTTP/1.1 GET; `None` when the connection closes without a response.
pub async fn try_http_get(addr: SocketAddr, path: &str) -> Option<(u16, Vec<u8>)> {
    try_http_get_as(addr, path, &addr.to_string()).await
}

/// A plain HTTP/1.1 GET naming `host` in its `Host` header.
pub async fn http_get_as(addr: SocketAddr, path: &str, host: &str) -> (u16, Vec<u8>) {
    try_http_get_as(addr, path, host)
        .await
        .expect("an HTTP response")
}

async fn try_http_get_as(addr: SocketAddr, path: &str, host: &str) -> Option<(u16, Vec<u8>)> {
    let mut stream = TcpStream::connect(addr).await.ok()?;
    let request = format!("GET {path} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n");
    stream.write_all(request.as_bytes()).await.ok()?;
    let mut response = Vec::new();
    tokio::time::timeout(WAIT, stream.read_to_end(&mut response))
        .await
        .expect("HTTP response in time")
        .ok()?;
    let split = response.windows(4).position(|w| w == b"\r\n\r\n")?;
    let head = String::from_utf8_lossy(&response[..split]).to_string();
    let status = head.split(' ').nth(1)?.parse().ok()?;
    assert!(
        !head
            .to_ascii_lowercase()
            .contains("transfer-encoding: chunked"),
        "this helper reads plain bodies only"
    );
    Some((status, response[split + 4..].to_vec()))
}

pub async fn http_text(addr: SocketAddr, path: &str) -> (u16, String) {
    let (status, body) = http_get(addr, path).await;
    (status, String::from_utf8(body).unwrap())
}

/// The value of one sample of `/metrics`, e.g. `kamen_relay_rejected_total{reason="json"}`;
/// 0 when absent.
pub async fn metric(relay: &impl Target, sample: &str) -> f64 {
    let (status, text) = http_text(relay.addr(), "/metrics").await;
    assert_eq!(status, 200);
    sample_value(&text, sample)
}

pub fn sample_value(metrics: &str, sample: &str) -> f64 {
    metrics
        .lines()
        .find_map(|line| line.strip_prefix(sample)?.strip_prefix(' '))
        .map_or(0.0, |v| v.trim().parse().unwrap())
}

/// Polls `condition` until it holds; panics after [`WAIT`].
pub async fn wait_until<F, Fut>(what: &str, mut condition: F)
where
    F: FnMut() -> Fut,
    Fut: Future<Output = bool>,
{
    let deadline = Instant::now() + WAIT;
    while !condition().await {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}
