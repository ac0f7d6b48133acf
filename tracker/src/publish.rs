//! Publishing to the relay: one websocket kept open across frames, reconnecting with
//! exponential backoff, on its own thread with a single-threaded tokio runtime.
//!
//! Frames reach it through a latest-wins slot with a short memory: at most [`BACKLOG`] frames
//! wait, the oldest dropped when a newer one arrives, and a frame that waited longer than
//! [`MAX_AGE`] is skipped when a newer one is there. So a slow or absent relay never slows
//! tracking nor builds up latency, and after a reconnection the newest frame goes first; yet a
//! burst (inference catching up on a video) is not thinned out.

use std::sync::Arc;
use std::sync::atomic::{AtomicU8, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use futures_util::{SinkExt, StreamExt};
use rustls_pki_types::CertificateDer;
use rustls_pki_types::pem::PemObject;
use tokio::time::{Instant, sleep_until, timeout};
use tokio_tungstenite::Connector;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::http::HeaderValue;
use tokio_tungstenite::tungstenite::protocol::CloseFrame;
use tokio_tungstenite::tungstenite::protocol::frame::coding::CloseCode;
use tokio_tungstenite::tungstenite::{self, Message};

use crate::cli::PublishTarget;
use crate::error::TrackerError;
use crate::handoff::Handoff;
use crate::log;

/// Most frames waiting for the connection.
pub const BACKLOG: usize = 8;
/// A waiting frame older than this is skipped when a newer one is there.
pub const MAX_AGE: Duration = Duration::from_millis(200);
/// Longest wait for the TCP connection and websocket handshake.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(3);
/// A send that takes longer than this means the relay stopped reading.
const SEND_TIMEOUT: Duration = Duration::from_secs(3);
/// How long to wait for the relay to answer our close frame.
const CLOSE_TIMEOUT: Duration = Duration::from_secs(1);
const BACKOFF_FIRST: Duration = Duration::from_millis(100);
const BACKOFF_MAX: Duration = Duration::from_secs(2);

/// The relay connection as the preview and progress lines show it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum RelayState {
    Off = 0,
    Connecting = 1,
    Connected = 2,
    Retrying = 3,
    Failed = 4,
}

impl RelayState {
    fn from_u8(v: u8) -> RelayState {
        match v {
            1 => RelayState::Connecting,
            2 => RelayState::Connected,
            3 => RelayState::Retrying,
            4 => RelayState::Failed,
            _ => RelayState::Off,
        }
    }

    pub fn label(self) -> &'static str {
        match self {
            RelayState::Off => "off",
            RelayState::Connecting => "connecting",
            RelayState::Connected => "connected",
            RelayState::Retrying => "reconnecting",
            RelayState::Failed => "failed",
        }
    }
}

/// Exponential backoff between reconnection attempts.
#[derive(Debug, Clone)]
pub struct Backoff {
    next: Duration,
    first: Duration,
    max: Duration,
}

impl Backoff {
    pub fn new(first: Duration, max: Duration) -> Self {
        Backoff {
            next: first,
            first,
            max,
        }
    }

    /// The wait before the next attempt; each call doubles it up to the maximum.
    pub fn next_delay(&mut self) -> Duration {
        let delay = self.next;
        self.next = (self.next * 2).min(self.max);
        delay
    }

    pub fn reset(&mut self) {
        self.next = self.first;
    }
}

/// What the publisher did, for the summary.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PublishReport {
    pub offered: u64,
    pub sent: u64,
    pub connections: u64,
}

#[derive(Debug, Default)]
struct Shared {
    state: AtomicU8,
    offered: AtomicU64,
    sent: AtomicU64,
}

/// A message waiting in the slot.
#[derive(Debug)]
struct Outgoing {
    offered: Instant,
    text: String,
}

type Slot = Handoff<Outgoing>;

pub struct Publisher {
    slot: Arc<Slot>,
    shared: Arc<Shared>,
    thread: JoinHandle<Result<u64, TrackerError>>,
}

/// Handle for reading the relay state from other threads.
#[derive(Debug, Clone)]
pub struct RelayStatus(Option<Arc<Shared>>);

impl RelayStatus {
    pub fn off() -> Self {
        RelayStatus(None)
    }

    pub fn get(&self) -> RelayState {
        self.0.as_ref().map_or(RelayState::Off, |s| {
            RelayState::from_u8(s.state.load(Ordering::Relaxed))
        })
    }
}

impl Publisher {
    /// Starts connecting in the background. `on_fatal` runs (once, on the publisher thread)
    /// when publishing fails for good, so that the tracker can stop.
    pub fn start(
        target: PublishTarget,
        on_fatal: impl FnOnce() + Send + 'static,
    ) -> Result<Publisher, TrackerError> {
        let slot = Arc::new(Handoff::backlog(BACKLOG));
        let thread_slot = Arc::clone(&slot);
        let shared = Arc::new(Shared::default());
        // Before the thread runs, so that `wait_first_attempt` cannot see the state still `Off`.
        shared
            .state
            .store(RelayState::Connecting as u8, Ordering::Relaxed);
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|e| TrackerError::Output {
                what: "publisher".into(),
                reason: e.to_string(),
            })?;
        let thread_shared = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("publish".into())
            .spawn(move || {
                let result = runtime.block_on(run(target, &thread_slot, &thread_shared));
                if result.is_err() {
                    thread_shared
                        .state
                        .store(RelayState::Failed as u8, Ordering::Relaxed);
                    on_fatal();
                }
                result
            })
            .map_err(|e| TrackerError::Output {
                what: "publisher thread".into(),
                reason: e.to_string(),
            })?;
        Ok(Publisher {
            slot,
            shared,
            thread,
        })
    }

    /// Offers a message for sending; never waits.
    pub fn offer(&self, text: String) {
        self.shared.offered.fetch_add(1, Ordering::Relaxed);
        self.slot.push(Outgoing {
            offered: Instant::now(),
            text,
        });
    }

    pub fn status(&self) -> RelayStatus {
        RelayStatus(Some(Arc::clone(&self.shared)))
    }

    /// Waits until the first connection attempt has an outcome, so that the first frames of a
    /// video are not dropped just because the connection was still being set up.
    pub fn wait_first_attempt(&self) {
        let deadline = std::time::Instant::now() + CONNECT_TIMEOUT + Duration::from_millis(100);
        while self.status().get() == RelayState::Connecting && std::time::Instant::now() < deadline
        {
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// Sends what is still waiting (when connected), closes the websocket properly and reports.
    pub fn finish(self) -> Result<PublishReport, TrackerError> {
        let Publisher {
            slot,
            shared,
            thread,
        } = self;
        slot.close();
        let connections = thread.join().map_err(|_| TrackerError::Output {
            what: "publisher".into(),
            reason: "the publisher thread panicked".into(),
        })??;
        Ok(PublishReport {
            offered: shared.offered.load(Ordering::Relaxed),
            sent: shared.sent.load(Ordering::Relaxed),
            connections,
        })
    }
}

/// How a connection ended.
enum SessionEnd {
    /// The tracker finished; the close handshake was done.
    Finished,
    /// The connection broke; worth reconnecting.
    Lost(String),
    /// The relay said no (policy close): reconnecting would be refused again.
    Refused(String),
}

/// Connects, publishes and reconnects until the tracker finishes. Returns the number of
/// connections made.
async fn run(target: PublishTarget, slot: &Slot, shared: &Shared) -> Result<u64, TrackerError> {
    let set_state = |state: RelayState| shared.state.store(state as u8, Ordering::Relaxed);
    let url = target.url.clone();
    let request = build_request(&target)?;
    let connector = tls_connector(&target)?;
    let mut backoff = Backoff::new(BACKOFF_FIRST, BACKOFF_MAX);
    let mut connections = 0u64;
    // A relay that stays away is reported once, until a connection succeeds again.
    let mut reported = false;
    loop {
        let attempt = timeout(
            CONNECT_TIMEOUT,
            tokio_tungstenite::connect_async_tls_with_config(
                request.clone(),
                None,
                // Frames are small and latency matters: no Nagle delay.
                true,
                connector.clone(),
            ),
        )
        .await;
        let problem = match attempt {
            Ok(Ok((mut ws, _response))) => {
                connections += 1;
                backoff.reset();
                set_state(RelayState::Connected);
                log::info(&format!("relay: connected to {url}"));
                match session(&mut ws, slot, shared).await {
                    SessionEnd::Finished => return Ok(connections),
                    SessionEnd::Refused(reason) => {
                        return Err(TrackerError::RelayRefused { url, reason });
                    }
                    SessionEnd::Lost(reason) => {
                        if !target.retry {
                            return give_up_lost(&target, reason, slot, &set_state).await;
                        }
                        log::warn(&format!(
                            "relay: connection to {url} lost ({reason}); reconnecting"
                        ));
                        reported = true;
                        set_state(RelayState::Retrying);
                        None
                    }
                }
            }
            Ok(Err(error)) => match classify_connect_error(&error) {
                ConnectProblem::Refused(reason) => {
                    return Err(TrackerError::RelayRefused { url, reason });
                }
                ConnectProblem::Unreachable(reason) => Some(reason),
            },
            Err(_) => Some(format!("no answer within {} s", CONNECT_TIMEOUT.as_secs())),
        };
        if let Some(reason) = problem {
            if !target.retry {
                if target.explicit {
                    return Err(TrackerError::RelayUnreachable { url, reason });
                }
                log::warn(&format!(
                    "relay: {url} is not reachable ({reason}); publishing is off (--no-retry)"
                ));
                set_state(RelayState::Failed);
                drain(slot).await;
                return Ok(connections);
            }
            if !reported {
                log::warn(&format!(
                    "relay: {url} is not reachable ({reason}); retrying in the background"
                ));
                reported = true;
            }
            set_state(RelayState::Retrying);
        }
        // Wait before the next attempt, but stop at once when the tracker finishes.
        tokio::select! {
            _ = sleep_until(Instant::now() + backoff.next_delay()) => {}
            _ = slot.closed() => return Ok(connections),
        }
    }
}

async fn give_up_lost(
    target: &PublishTarget,
    reason: String,
    slot: &Slot,
    set_state: &impl Fn(RelayState),
) -> Result<u64, TrackerError> {
    if target.explicit {
        return Err(TrackerError::RelayLost {
            url: target.url.clone(),
            reason,
        });
    }
    log::warn(&format!(
        "relay: connection to {} lost ({reason}); publishing is off (--no-retry)",
        target.url
    ));
    set_state(RelayState::Failed);
    drain(slot).await;
    Ok(1)
}

/// Swallows frames until the tracker finishes (publishing is off for good).
async fn drain(slot: &Slot) {
    while slot.pop_async().await.is_some() {}
}

/// The next frame worth sending: stale ones are skipped while a newer one waits.
async fn next_fresh(slot: &Slot) -> Option<Outgoing> {
    loop {
        let outgoing = slot.pop_async().await?;
        if outgoing.offered.elapsed() <= MAX_AGE || slot.is_empty() {
            return Some(outgoing);
        }
    }
}

type Socket =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

async fn session(ws: &mut Socket, slot: &Slot, shared: &Shared) -> SessionEnd {
    loop {
        tokio::select! {
            next = next_fresh(slot) => {
                let Some(outgoing) = next else {
                    close(ws).await;
                    return SessionEnd::Finished;
                };
                match timeout(SEND_TIMEOUT, ws.send(Message::text(outgoing.text))).await {
                    Ok(Ok(())) => {
                        shared.sent.fetch_add(1, Ordering::Relaxed);
                    }
                    Ok(Err(e)) => return SessionEnd::Lost(e.to_string()),
                    Err(_) => return SessionEnd::Lost(format!(
                        "the relay did not take a frame within {} s", SEND_TIMEOUT.as_secs()
                    )),
                }
            }
            incoming = ws.next() => match incoming {
                Some(Ok(Message::Close(frame))) => return closed_by_relay(frame),
                // Pong replies are queued by tungstenite while reading; push them out now.
                Some(Ok(Message::Ping(_))) => match timeout(SEND_TIMEOUT, ws.flush()).await {
                    Ok(Ok(())) => {}
                    Ok(Err(e)) => return SessionEnd::Lost(e.to_string()),
                    Err(_) => return SessionEnd::Lost(format!(
                        "the relay did not take a pong within {} s", SEND_TIMEOUT.as_secs()
                    )),
                },
                Some(Ok(_)) => {}
                Some(Err(e)) => return SessionEnd::Lost(e.to_string()),
                None => return SessionEnd::Lost("the connection closed".into()),
            },
        }
    }
}

fn closed_by_relay(frame: Option<CloseFrame>) -> SessionEnd {
    let Some(frame) = frame else {
        return SessionEnd::Lost("the relay closed the connection".into());
    };
    let reason = if frame.reason.is_empty() {
        format!("close code {}", u16::from(frame.code))
    } else {
        format!("{} (close code {})", frame.reason, u16::from(frame.code))
    };
    match frame.code {
        // Policy (e.g. the channel already has a publisher) and invalid data will not change
        // by trying again.
        CloseCode::Policy | CloseCode::Invalid | CloseCode::Size => SessionEnd::Refused(reason),
        _ => SessionEnd::Lost(format!("the relay closed the connection: {reason}")),
    }
}

/// The close handshake: our close frame, then the relay's answer. Both waits are bounded: a
/// relay that stopped reading must not keep the tracker from exiting.
async fn close(ws: &mut Socket) {
    let frame = CloseFrame {
        code: CloseCode::Normal,
        reason: "tracker stopped".into(),
    };
    if !matches!(
        timeout(CLOSE_TIMEOUT, ws.close(Some(frame))).await,
        Ok(Ok(()))
    ) {
        return;
    }
    let _ = timeout(CLOSE_TIMEOUT, async {
        while let Some(Ok(_)) = ws.next().await {}
    })
    .await;
}

enum ConnectProblem {
    Refused(String),
    Unreachable(String),
}

fn classify_connect_error(error: &tungstenite::Error) -> ConnectProblem {
    match error {
        tungstenite::Error::Http(response) => {
            let status = response.status();
            let body = response
                .body()
                .as_deref()
                .map(String::from_utf8_lossy)
                .map(|b| b.trim().to_string())
                .filter(|b| !b.is_empty() && b.len() < 200);
            let detail = body.map(|b| format!(": {b}")).unwrap_or_default();
            let hint = match status.as_u16() {
                401 | 403 => "; pass the token the relay printed with --token or KAMEN_TOKEN",
                404 => "; is it a kamen relay? (a thesis server needs --format thesis)",
                _ => "",
            };
            ConnectProblem::Refused(format!("HTTP {status}{detail}{hint}"))
        }
        // A certificate the tracker does not trust will not become trusted by retrying.
        tungstenite::Error::Io(e)
            if e.get_ref()
                .is_some_and(|inner| inner.downcast_ref::<rustls::Error>().is_some()) =>
        {
            ConnectProblem::Refused(format!(
                "TLS: {e}; for a relay with its own (self-signed) certificate pass it with \
                 --ca-cert"
            ))
        }
        tungstenite::Error::Io(e) => ConnectProblem::Unreachable(e.to_string()),
        other => ConnectProblem::Unreachable(other.to_string()),
    }
}

/// For `wss://`: rustls with the system's trusted certificates and those of `--ca-cert`.
fn tls_connector(target: &PublishTarget) -> Result<Option<Connector>, TrackerError> {
    if !target.url.starts_with("wss:") {
        return Ok(None);
    }
    let mut roots = rustls::RootCertStore::empty();
    for cert in rustls_native_certs::load_native_certs().certs {
        // A system certificate rustls cannot use is no reason to fail.
        let _ = roots.add(cert);
    }
    if let Some(path) = &target.ca_cert {
        let bad = |reason: String| TrackerError::Output {
            what: format!("--ca-cert {}", path.display()),
            reason,
        };
        let certs = CertificateDer::pem_file_iter(path)
            .map_err(|e| bad(e.to_string()))?
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| bad(e.to_string()))?;
        if certs.is_empty() {
            return Err(bad("no PEM certificate in the file".into()));
        }
        for cert in certs {
            roots.add(cert).map_err(|e| bad(e.to_string()))?;
        }
    }
    let config = rustls::ClientConfig::builder_with_provider(Arc::new(
        rustls::crypto::aws_lc_rs::default_provider(),
    ))
    .with_safe_default_protocol_versions()
    .map_err(|e| TrackerError::Output {
        what: "TLS".into(),
        reason: e.to_string(),
    })?
    .with_root_certificates(roots)
    .with_no_client_auth();
    Ok(Some(Connector::Rustls(Arc::new(config))))
}

fn build_request(
    target: &PublishTarget,
) -> Result<tungstenite::handshake::client::Request, TrackerError> {
    let bad = |reason: String| TrackerError::Usage(format!("--relay {}: {reason}", target.url));
    let mut url = url::Url::parse(&target.url).map_err(|e| bad(e.to_string()))?;
    // A `session` already in the URL is the user's own choice and wins.
    if let Some(session) = &target.session
        && !url.query_pairs().any(|(key, _)| key == "session")
    {
        url.query_pairs_mut().append_pair("session", session);
    }
    let mut request = url
        .as_str()
        .into_client_request()
        .map_err(|e| bad(e.to_string()))?;
    if let Some(token) = &target.token {
        let value = HeaderValue::from_str(&format!("Bearer {token}"))
            .map_err(|_| bad("the token contains characters a header cannot carry".into()))?;
        request.headers_mut().insert("authorization", value);
    }
    Ok(request)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tungstenite::handshake::server::Request;

    #[test]
    fn backoff_doubles_up_to_the_maximum_and_resets() {
        let mut b = Backoff::new(Duration::from_millis(100), Duration::from_millis(700));
        let delays: Vec<_> = (0..5).map(|_| b.next_delay().as_millis()).collect();
        assert_eq!(delays, [100, 200, 400, 700, 700]);
        b.reset();
        assert_eq!(b.next_delay(), Duration::from_millis(100));
    }

    fn target(url: &str) -> PublishTarget {
        PublishTarget {
            url: url.into(),
            token: Some("s3cret".into()),
            explicit: true,
            retry: true,
            ca_cert: None,
            session: Some("0123abcd".into()),
        }
    }

    #[test]
    fn the_token_goes_in_a_bearer_header() {
        let request = build_request(&target("ws://127.0.0.1:1/ws/pub/default")).unwrap();
        assert_eq!(request.headers()["authorization"], "Bearer s3cret");
        assert_eq!(request.uri().path(), "/ws/pub/default");
    }

    #[test]
    fn the_session_goes_in_the_query() {
        let target = target("ws://127.0.0.1:1/ws/pub/default?takeover=1");
        let request = build_request(&target).unwrap();
        assert_eq!(request.uri().query(), Some("takeover=1&session=0123abcd"));
        let mine = PublishTarget {
            url: "ws://127.0.0.1:1/ws/pub/default?session=mine".into(),
            ..target.clone()
        };
        assert_eq!(
            build_request(&mine).unwrap().uri().query(),
            Some("session=mine")
        );
        let thesis = PublishTarget {
            url: "ws://127.0.0.1:1/".into(),
            session: None,
            ..target
        };
        assert_eq!(build_request(&thesis).unwrap().uri().query(), None);
    }

    /// A websocket server on a free port for `connections` clients one after the other. Each
    /// handshake completes after `delay` and its request URI is sent on the channel; every
    /// client but the last is then closed with 1001 (going away: it reconnects), the last is
    /// read until it closes.
    fn test_server(
        connections: usize,
        delay: Duration,
    ) -> (u16, std::sync::mpsc::Receiver<String>, JoinHandle<()>) {
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let port = listener.local_addr().unwrap().port();
        let (uris, received) = std::sync::mpsc::channel();
        let server = std::thread::spawn(move || {
            for n in 1..=connections {
                let (stream, _) = listener.accept().unwrap();
                std::thread::sleep(delay);
                let mut uri = String::new();
                let mut ws = tungstenite::accept_hdr(stream, |request: &Request, response| {
                    uri = request.uri().to_string();
                    Ok(response)
                })
                .unwrap();
                uris.send(uri).unwrap();
                if n < connections {
                    let away = CloseFrame {
                        code: CloseCode::Away,
                        reason: "".into(),
                    };
                    ws.close(Some(away)).unwrap();
                }
                while ws.read().is_ok() {}
            }
        });
        (port, received, server)
    }

    fn url(port: u16) -> String {
        format!("ws://127.0.0.1:{port}/ws/pub/default")
    }

    #[test]
    fn the_first_attempt_is_waited_for() {
        let (port, _uris, server) = test_server(1, Duration::from_millis(300));
        let publisher = Publisher::start(target(&url(port)), || {}).unwrap();
        assert_eq!(publisher.status().get(), RelayState::Connecting);
        let started = std::time::Instant::now();
        publisher.wait_first_attempt();
        assert!(started.elapsed() >= Duration::from_millis(250));
        assert_eq!(publisher.status().get(), RelayState::Connected);
        assert_eq!(publisher.finish().unwrap().connections, 1);
        server.join().unwrap();
    }

    #[test]
    fn reconnections_present_the_same_session() {
        let (port, uris, server) = test_server(2, Duration::ZERO);
        let publisher = Publisher::start(target(&url(port)), || {}).unwrap();
        let wait = Duration::from_secs(10);
        let uris = [
            uris.recv_timeout(wait).unwrap(),
            uris.recv_timeout(wait).unwrap(),
        ];
        assert_eq!(uris, ["/ws/pub/default?session=0123abcd"; 2]);
        assert_eq!(publisher.finish().unwrap().connections, 2);
        server.join().unwrap();
    }

    #[test]
    fn policy_closes_are_final_and_others_reconnect() {
        let close = |code, reason: &str| {
            closed_by_relay(Some(CloseFrame {
                code,
                reason: reason.into(),
            }))
        };
        assert!(matches!(
            close(CloseCode::Policy, "channel has a publisher"),
            SessionEnd::Refused(r) if r.contains("channel has a publisher") && r.contains("1008")
        ));
        assert!(matches!(close(CloseCode::Away, ""), SessionEnd::Lost(r) if r.contains("1001")));
        assert!(matches!(closed_by_relay(None), SessionEnd::Lost(_)));
    }

    #[test]
    fn unauthorized_handshakes_are_refusals_with_a_hint() {
        let response = tungstenite::http::Response::builder()
            .status(401)
            .body(Some(b"missing or wrong token".to_vec()))
            .unwrap();
        let ConnectProblem::Refused(reason) =
            classify_connect_error(&tungstenite::Error::Http(Box::new(response)))
        else {
            panic!("a 401 is not worth retrying");
        };
        assert!(
            reason.contains("401") && reason.contains("--token"),
            "{reason}"
        );
        let io = std::io::Error::from(std::io::ErrorKind::ConnectionRefused);
        assert!(matches!(
            classify_connect_error(&tungstenite::Error::Io(io)),
            ConnectProblem::Unreachable(_)
        ));
    }
}
