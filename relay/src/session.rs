//! What happens on an accepted websocket: publishers, subscribers and legacy clients.

use std::sync::Arc;
use std::task::Poll;
use std::time::Duration;

use axum::Error as AxumError;
use axum::extract::ws::{CloseFrame, Message, Utf8Bytes, WebSocket};
use futures_util::SinkExt;
use kamen_protocol::{Control, ProtocolError, parse_frame};
use prometheus_client::metrics::counter::Counter;
use tokio::sync::broadcast::{self, error::RecvError, error::TryRecvError};
use tokio::time::{Instant, Interval, MissedTickBehavior, timeout};
use tokio_tungstenite::tungstenite::{self, error::CapacityError};
use tracing::{debug, info, warn};

use crate::channels::{Publisher, PublisherPresence, Relayed, Subscriber};
use crate::cluster::{Lease, Link};
use crate::limits::RateLimiter;
use crate::metrics::{Metrics, Role};
use crate::state::AppState;

/// How long a closing handshake may take before the socket is simply dropped.
const CLOSE_GRACE: Duration = Duration::from_secs(1);
/// Longest close reason the protocol allows (125-byte control frame minus the code).
const MAX_CLOSE_REASON: usize = 123;

const GOING_AWAY: u16 = 1001;
pub const POLICY: u16 = 1008;
const UNSUPPORTED_DATA: u16 = 1003;
const INVALID_PAYLOAD: u16 = 1007;

/// How a session ends.
enum End {
    /// Send a close frame with this code and reason.
    Close(u16, String),
    /// The peer closed or vanished: finish the closing handshake if there is one.
    PeerGone,
    /// The peer stopped reading: nothing more can be written, drop the socket.
    Abandon,
}

/// Pings on an interval and notices when the peer has been silent too long.
struct Keepalive {
    ping: Interval,
    last_seen: Instant,
    idle_timeout: Duration,
    /// The `closed` reason when a ping cannot be written: the peer stopped reading.
    stalled: &'static str,
}

impl Keepalive {
    fn new(app: &AppState, role: Role) -> Self {
        let limits = &app.settings.limits;
        let mut ping =
            tokio::time::interval_at(Instant::now() + limits.ping_interval, limits.ping_interval);
        ping.set_missed_tick_behavior(MissedTickBehavior::Delay);
        Keepalive {
            ping,
            last_seen: Instant::now(),
            idle_timeout: limits.idle_timeout,
            // Subscribers and legacy clients are sent frames, and one that stops reading them is
            // a slow subscriber (as `Outbox` counts it); a publisher is only sent pings, so one
            // that takes none is as unresponsive as one that stays silent.
            stalled: match role {
                Role::Publisher => "idle_timeout",
                Role::Subscriber | Role::Legacy => "slow_subscriber",
            },
        }
    }

    fn seen(&mut self) {
        self.last_seen = Instant::now();
    }

    /// Waits for the next ping time.
    async fn due(&mut self) {
        self.ping.tick().await;
    }

    /// Pings the peer; `Some(end)` when it has been idle too long or cannot be written to.
    async fn ping(&self, ws: &mut WebSocket, app: &AppState) -> Option<End> {
        if self.last_seen.elapsed() >= self.idle_timeout {
            app.metrics.closed("idle_timeout");
            return Some(End::Close(GOING_AWAY, "idle timeout".into()));
        }
        match timeout(
            app.settings.limits.slow_subscriber_timeout,
            ws.send(Message::Ping(Default::default())),
        )
        .await
        {
            Ok(Ok(())) => None,
            Ok(Err(_)) => Some(End::PeerGone),
            Err(_) => {
                app.metrics.closed(self.stalled);
                Some(End::Abandon)
            }
        }
    }
}

/// Sends a close frame (if the session ended that way) and waits briefly for the peer's, reading
/// what is left so that unread input does not turn our FIN into a reset that loses the close.
async fn finish(mut ws: WebSocket, end: End) {
    match end {
        End::Abandon => return,
        End::Close(code, mut reason) => {
            truncate_at_char(&mut reason, MAX_CLOSE_REASON);
            let frame = CloseFrame {
                code,
                reason: reason.into(),
            };
            let _ = timeout(CLOSE_GRACE, ws.send(Message::Close(Some(frame)))).await;
        }
        End::PeerGone => {}
    }
    let _ = timeout(CLOSE_GRACE, async {
        while let Some(Ok(_)) = ws.recv().await {}
    })
    .await;
}

fn truncate_at_char(text: &mut String, max: usize) {
    if text.len() > max {
        let mut end = max;
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        text.truncate(end);
    }
}

/// Closes a websocket that was accepted only to be refused with a reason (e.g. a busy channel).
pub async fn refuse(ws: WebSocket, code: u16, reason: String) {
    finish(ws, End::Close(code, reason)).await;
}

/// The close code and reason for a read error, if it is the peer's fault.
fn read_error(err: AxumError, app: &AppState) -> End {
    let inner = err.into_inner();
    match inner.downcast_ref::<tungstenite::Error>() {
        Some(tungstenite::Error::Capacity(CapacityError::MessageTooLong { size, .. })) => {
            reject(app, &ProtocolError::TooLarge(*size))
        }
        Some(tungstenite::Error::Utf8(_)) => {
            app.metrics.rejected("utf8");
            End::Close(INVALID_PAYLOAD, "text message is not valid UTF-8".into())
        }
        _ => {
            debug!("websocket read error: {inner}");
            End::PeerGone
        }
    }
}

fn reject(app: &AppState, err: &ProtocolError) -> End {
    app.metrics.rejected(err.reason());
    End::Close(err.close_code(), err.to_string())
}

pub async fn publisher(
    mut ws: WebSocket,
    app: AppState,
    publisher: Publisher,
    lease: Option<Lease>,
) {
    let messages_in = app.metrics.messages_in(Role::Publisher);
    let _open = app.metrics.connected(Role::Publisher);
    let channel = publisher.channel_name().to_owned();
    info!("publisher connected to channel {channel:?}");
    let mut keepalive = Keepalive::new(&app, Role::Publisher);
    let mut rate = RateLimiter::new(app.settings.limits.max_publish_rate);
    let mut rate_warned = false;
    // Made once: a `cancelled()` future registers with the token, shared by every session.
    let shutdown = app.shutdown.cancelled();
    let evicted = publisher.evicted.clone().cancelled_owned();
    // In a cluster: another relay's publisher took the channel (or got it while NATS was away).
    let lost = lease.as_ref().map(|l| l.lost.clone());
    let lost = async move {
        match lost {
            Some(lost) => lost.cancelled_owned().await,
            None => std::future::pending().await,
        }
    };
    tokio::pin!(shutdown, evicted, lost);
    let end = loop {
        // In this order: once replaced, not one more message of this publisher is read.
        tokio::select! {
            biased;
            _ = &mut shutdown => {
                break End::Close(GOING_AWAY, "server shutting down".into());
            }
            _ = &mut evicted => {
                app.metrics.closed("taken_over");
                break End::Close(POLICY, "replaced by a new publisher (takeover)".into());
            }
            _ = &mut lost => {
                app.metrics.closed("taken_over");
                break End::Close(
                    POLICY,
                    "replaced by a publisher on another relay (takeover)".into(),
                );
            }
            _ = keepalive.due() => {
                if let Some(end) = keepalive.ping(&mut ws, &app).await {
                    break end;
                }
            }
            message = ws.recv() => {
                let message = match message {
                    None => break End::PeerGone,
                    Some(Err(err)) => break read_error(err, &app),
                    Some(Ok(message)) => message,
                };
                keepalive.seen();
                match message {
                    Message::Text(text) => {
                        if !rate.try_take() {
                            app.metrics.dropped("rate_limit", 1);
                            if !rate_warned {
                                rate_warned = true;
                                warn!(
                                    "publisher on {channel:?} sends more than {} messages/s: \
                                     dropping the excess",
                                    app.settings.limits.max_publish_rate
                                );
                            }
                            continue;
                        }
                        match parse_frame(text.as_str()) {
                            // The publisher's own text goes out: no re-serialization.
                            // Not sent when replaced meanwhile: `evicted` ends the loop next.
                            Ok(_) => {
                                if let Some(lease) = &lease {
                                    lease.forward(&text);
                                }
                                if publisher.send(text) {
                                    messages_in.inc();
                                }
                            }
                            Err(err) => {
                                warn!("publisher on {channel:?} sent an invalid frame: {err}");
                                break reject(&app, &err);
                            }
                        }
                    }
                    Message::Binary(_) => {
                        app.metrics.rejected("binary");
                        break End::Close(
                            UNSUPPORTED_DATA,
                            "binary messages are not accepted: send JSON text frames".into(),
                        );
                    }
                    Message::Close(_) => break End::PeerGone,
                    Message::Ping(_) | Message::Pong(_) => {}
                }
            }
        }
    };
    // Free the channel before the closing handshake so subscribers hear at once (here, then in
    // the cluster).
    drop(publisher);
    drop(lease);
    info!("publisher left channel {channel:?}");
    finish(ws, end).await;
}

/// A subscriber; in a cluster `_link` keeps its channel's link alive while it is subscribed.
pub async fn subscriber(
    mut ws: WebSocket,
    app: AppState,
    mut sub: Subscriber,
    _link: Option<Arc<Link>>,
) {
    let _open = app.metrics.connected(Role::Subscriber);
    let channel = sub.channel.name().to_owned();
    debug!("subscriber joined channel {channel:?}");
    // As of now (in a cluster the link has just read it); a presence change queued since
    // subscribing repeats this and is skipped.
    let mut told_publisher = sub.channel.has_publisher();
    let mut first: Vec<Utf8Bytes> = vec![
        Control::Welcome {
            channel: channel.clone(),
            publisher: told_publisher,
        }
        .to_json()
        .into(),
    ];
    first.extend(sub.latest.take());
    let mut outbox = Outbox::new(&app, Role::Subscriber);
    if let Err(end) = outbox.deliver(&mut ws, first).await {
        return finish(ws, end).await;
    }
    let mut queue = Queue::new(app.settings.limits.subscriber_queue);
    let mut keepalive = Keepalive::new(&app, Role::Subscriber);
    let shutdown = app.shutdown.cancelled();
    tokio::pin!(shutdown);
    let end = loop {
        tokio::select! {
            _ = &mut shutdown => {
                break End::Close(GOING_AWAY, "server shutting down".into());
            }
            lagged = queue.next_batch(&mut sub.rx) => {
                let Some(lagged) = lagged else { break End::PeerGone };
                if lagged > 0 {
                    app.metrics.dropped("lagged", lagged);
                }
                let mut texts = Vec::with_capacity(queue.batch.len() + 1);
                for item in queue.batch.drain(..) {
                    match item.control {
                        // Presence changes only: a takeover's second "back" says nothing new.
                        Some(presence) => {
                            let present = presence == PublisherPresence::Back;
                            if present != told_publisher {
                                told_publisher = present;
                                texts.push(item.text);
                            }
                        }
                        None => texts.push(item.text),
                    }
                }
                // A control message may have been among those lost: say what is true now.
                if lagged > 0 && sub.channel.has_publisher() != told_publisher {
                    told_publisher = !told_publisher;
                    texts.push(presence_message(&channel, told_publisher));
                }
                if let Err(end) = outbox.deliver(&mut ws, texts).await {
                    break end;
                }
            }
            _ = keepalive.due() => {
                if let Some(end) = keepalive.ping(&mut ws, &app).await {
                    break end;
                }
            }
            message = ws.recv() => match message {
                None | Some(Err(_)) | Some(Ok(Message::Close(_))) => break End::PeerGone,
                // Subscribers have nothing to say; what they send is ignored.
                Some(Ok(_)) => keepalive.seen(),
            },
        }
    };
    drop(sub);
    debug!("subscriber left channel {channel:?}");
    finish(ws, end).await;
}

fn presence_message(channel: &str, present: bool) -> Utf8Bytes {
    let channel = channel.to_owned();
    let control = if present {
        Control::PublisherBack { channel }
    } else {
        Control::PublisherGone { channel }
    };
    control.to_json().into()
}

/// `--legacy`: every text message from any client goes to every client (the sender included),
/// unchecked, as the thesis's server did — but through the same bounded queues.
pub async fn legacy(mut ws: WebSocket, app: AppState) {
    let messages_in = app.metrics.messages_in(Role::Legacy);
    let _open = app.metrics.connected(Role::Legacy);
    let mut rx = app.legacy.subscribe();
    let mut queue = Queue::new(app.settings.limits.subscriber_queue);
    let mut outbox = Outbox::new(&app, Role::Legacy);
    let mut keepalive = Keepalive::new(&app, Role::Legacy);
    let shutdown = app.shutdown.cancelled();
    tokio::pin!(shutdown);
    let end = loop {
        tokio::select! {
            _ = &mut shutdown => {
                break End::Close(GOING_AWAY, "server shutting down".into());
            }
            lagged = queue.next_batch(&mut rx) => {
                let Some(lagged) = lagged else { break End::PeerGone };
                if lagged > 0 {
                    app.metrics.dropped("lagged", lagged);
                }
                let texts = queue.batch.drain(..).map(|item| item.text).collect();
                if let Err(end) = outbox.deliver(&mut ws, texts).await {
                    break end;
                }
            }
            _ = keepalive.due() => {
                if let Some(end) = keepalive.ping(&mut ws, &app).await {
                    break end;
                }
            }
            message = ws.recv() => {
                let message = match message {
                    None | Some(Ok(Message::Close(_))) => break End::PeerGone,
                    Some(Err(err)) => break read_error(err, &app),
                    Some(Ok(message)) => message,
                };
                keepalive.seen();
                if let Message::Text(text) = message {
                    messages_in.inc();
                    let _ = app.legacy.send(Relayed { text, control: None });
                }
            }
        }
    };
    finish(ws, end).await;
}

/// A subscriber's view of its channel's ring: batches of what is ready, latest-wins when behind.
struct Queue {
    batch: Vec<Relayed>,
    capacity: usize,
    lagged: u64,
}

impl Queue {
    fn new(capacity: usize) -> Self {
        Queue {
            batch: Vec::with_capacity(capacity),
            capacity,
            lagged: 0,
        }
    }

    /// Waits for at least one message and takes all that are ready (at most the ring's size).
    /// Returns how many frames this subscriber lost since the last batch, `None` when the ring
    /// is closed. After a loss only the newest frame (and every control message) is kept: the
    /// subscriber is behind, and an old pose is worth nothing.
    async fn next_batch(&mut self, rx: &mut broadcast::Receiver<Relayed>) -> Option<u64> {
        // `self.lagged` survives a cancelled wait (another select! branch won).
        loop {
            match rx.recv().await {
                Ok(item) => {
                    self.batch.push(item);
                    break;
                }
                Err(RecvError::Lagged(n)) => self.lagged += n,
                Err(RecvError::Closed) => return None,
            }
        }
        while self.batch.len() < self.capacity {
            match rx.try_recv() {
                Ok(item) => self.batch.push(item),
                Err(TryRecvError::Lagged(n)) => self.lagged += n,
                Err(TryRecvError::Empty | TryRecvError::Closed) => break,
            }
        }
        let mut lost = std::mem::take(&mut self.lagged);
        if lost > 0 {
            let newest_frame = self.batch.iter().rposition(|i| i.control.is_none());
            let before = self.batch.len();
            let mut index = 0;
            self.batch.retain(|item| {
                let keep = item.control.is_some() || Some(index) == newest_frame;
                index += 1;
                keep
            });
            lost += (before - self.batch.len()) as u64;
        }
        Some(lost)
    }
}

/// Writes batches to a websocket, giving up on a peer that accepts nothing for too long.
struct Outbox {
    slow_timeout: Duration,
    messages_out: Counter,
    metrics: Arc<Metrics>,
}

impl Outbox {
    fn new(app: &AppState, role: Role) -> Self {
        Outbox {
            slow_timeout: app.settings.limits.slow_subscriber_timeout,
            messages_out: app.metrics.messages_out(role),
            metrics: app.metrics.clone(),
        }
    }

    async fn deliver(&mut self, ws: &mut WebSocket, texts: Vec<Utf8Bytes>) -> Result<(), End> {
        if texts.is_empty() {
            return Ok(());
        }
        let n = texts.len() as u64;
        let write = async {
            for text in texts {
                ws.feed(Message::Text(text)).await?;
            }
            ws.flush().await
        };
        tokio::pin!(write);
        // Nearly always the socket takes it at once: the slow-subscriber timer is armed only for
        // a write that has to wait (a timer per delivery is a measurable cost at N = 1000).
        let written = match std::future::poll_fn(|cx| Poll::Ready(write.as_mut().poll(cx))).await {
            Poll::Ready(result) => Ok(result),
            Poll::Pending => timeout(self.slow_timeout, write).await,
        };
        match written {
            Ok(Ok(())) => {
                self.messages_out.inc_by(n);
                Ok(())
            }
            Ok(Err(_)) => Err(End::PeerGone),
            Err(_) => {
                self.metrics.closed("slow_subscriber");
                warn!(
                    "closing a subscriber that accepted nothing for {:?}",
                    self.slow_timeout
                );
                Err(End::Abandon)
            }
        }
    }
}
