//! Channels: one publisher, many subscribers, the latest frame for late joiners. In a cluster
//! (`--nats`) the publisher may be on another relay: its frames and presence then come from the
//! channel's link (`cluster::link`), and are handed to subscribers the same way.
//!
//! Each channel has one `tokio::sync::broadcast` ring of `queue` messages shared by all its
//! subscribers: a message is stored once however many subscribers there are, and a subscriber that
//! falls more than `queue` messages behind loses the oldest ones (it is told how many, and the
//! relay counts them) — so a slow subscriber never makes memory grow. Control messages travel in
//! the same ring, in order with the frames.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use axum::extract::ws::Utf8Bytes;
use kamen_protocol::Control;
use tokio::sync::broadcast;
use tokio_util::sync::CancellationToken;
use tracing::info;

use crate::metrics::Metrics;

/// A message on its way to subscribers.
#[derive(Debug, Clone)]
pub struct Relayed {
    pub text: Utf8Bytes,
    /// Control messages are never coalesced away (frames are, for a subscriber that lagged).
    pub control: Option<PublisherPresence>,
}

/// What a control message says about the channel's publisher.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PublisherPresence {
    Gone,
    Back,
}

pub struct Channels {
    map: Mutex<HashMap<String, Arc<Channel>>>,
    queue: usize,
    metrics: Arc<Metrics>,
}

pub struct Channel {
    name: String,
    tx: broadcast::Sender<Relayed>,
    state: Mutex<ChannelState>,
}

#[derive(Default)]
struct ChannelState {
    latest: Option<Utf8Bytes>,
    publisher: Option<PublisherSlot>,
    /// The id of the channel's publisher on another relay, if any (and none here).
    remote: Option<Arc<str>>,
    subscribers: usize,
    next_publisher_id: u64,
}

struct PublisherSlot {
    id: u64,
    /// The publisher's `?session=`: the same tracker reconnecting presents it again.
    session: Option<String>,
    replaceable: bool,
    evicted: CancellationToken,
}

/// A channel already has a publisher that may not be replaced.
#[derive(Debug)]
pub struct Busy;

/// The right to publish on a channel; dropping it frees the channel and tells subscribers.
pub struct Publisher {
    channels: Arc<Channels>,
    channel: Arc<Channel>,
    id: u64,
    /// Cancelled when another publisher took the channel over.
    pub evicted: CancellationToken,
}

/// A subscription; dropping it unsubscribes.
pub struct Subscriber {
    channels: Arc<Channels>,
    pub channel: Arc<Channel>,
    pub rx: broadcast::Receiver<Relayed>,
    /// The channel's latest frame at the moment of subscribing (before anything in `rx`).
    pub latest: Option<Utf8Bytes>,
}

impl Channels {
    pub fn new(queue: usize, metrics: Arc<Metrics>) -> Arc<Self> {
        Arc::new(Channels {
            map: Mutex::default(),
            queue,
            metrics,
        })
    }

    /// Runs `f` on the channel `name` (created if needed) with its state locked. The map stays
    /// locked too, so a channel cannot be forgotten between being found and being joined.
    fn with_channel<R>(
        &self,
        name: &str,
        f: impl FnOnce(&Arc<Channel>, &mut ChannelState) -> R,
    ) -> (Arc<Channel>, R) {
        let mut map = self.map.lock().expect("channels lock");
        let channel = map
            .entry(name.to_owned())
            .or_insert_with(|| {
                Arc::new(Channel {
                    name: name.to_owned(),
                    tx: broadcast::channel(self.queue).0,
                    state: Mutex::default(),
                })
            })
            .clone();
        let mut state = channel.state.lock().expect("channel lock");
        let result = f(&channel, &mut state);
        self.metrics
            .set_channel(&channel.name, state.has_publisher(), state.subscribers);
        drop(state);
        drop(map);
        (channel, result)
    }

    /// Whether [`Channels::publish`] would take the slot now (nothing is changed): checked
    /// before asking the cluster for the channel's lease.
    pub fn may_publish(&self, name: &str, session: Option<&str>, force: bool) -> Result<(), Busy> {
        let map = self.map.lock().expect("channels lock");
        let Some(channel) = map.get(name) else {
            return Ok(());
        };
        let state = channel.state.lock().expect("channel lock");
        match &state.publisher {
            Some(current) if !current.yields_to(session, force) => Err(Busy),
            _ => Ok(()),
        }
    }

    /// Takes the publisher slot of `name`. An existing publisher is replaced when it connected
    /// as replaceable, `force` (the server's `--allow-takeover`) is set, or the newcomer presents
    /// the same `session`: that is the same tracker reconnecting while its old connection hangs
    /// (the network dropped, no FIN came). Otherwise [`Busy`].
    pub fn publish(
        self: &Arc<Self>,
        name: &str,
        session: Option<&str>,
        replaceable: bool,
        force: bool,
    ) -> Result<Publisher, Busy> {
        let (channel, claimed) = self.with_channel(name, |channel, state| {
            if let Some(current) = &state.publisher {
                if !current.yields_to(session, force) {
                    return Err(Busy);
                }
                if session.is_some() && current.session.as_deref() == session {
                    info!(
                        "publisher on channel {name:?} reconnected: closing its stale connection"
                    );
                }
                current.evicted.cancel();
            }
            state.next_publisher_id += 1;
            let id = state.next_publisher_id;
            // This relay holds the channel now (in a cluster: its lease).
            state.remote = None;
            let evicted = CancellationToken::new();
            state.publisher = Some(PublisherSlot {
                id,
                session: session.map(str::to_owned),
                replaceable,
                evicted: evicted.clone(),
            });
            channel.send_control(
                Control::PublisherBack {
                    channel: channel.name.clone(),
                },
                PublisherPresence::Back,
            );
            Ok((id, evicted))
        });
        let (id, evicted) = claimed?;
        Ok(Publisher {
            channels: self.clone(),
            channel,
            id,
            evicted,
        })
    }

    pub fn subscribe(self: &Arc<Self>, name: &str) -> Subscriber {
        // Subscribing under the lock that `Publisher::send` holds makes `latest` and `rx`
        // consistent: no frame is missed or seen twice.
        let (channel, (rx, latest)) = self.with_channel(name, |channel, state| {
            state.subscribers += 1;
            (channel.tx.subscribe(), state.latest.clone())
        });
        Subscriber {
            channels: self.clone(),
            channel,
            rx,
            latest,
        }
    }

    /// Forgets a channel with neither publisher nor subscribers.
    fn remove_if_unused(&self, channel: &Arc<Channel>) {
        let mut map = self.map.lock().expect("channels lock");
        let state = channel.state.lock().expect("channel lock");
        if state.publisher.is_none()
            && state.subscribers == 0
            && map
                .get(&channel.name)
                .is_some_and(|c| Arc::ptr_eq(c, channel))
        {
            map.remove(&channel.name);
            self.metrics.remove_channel(&channel.name);
        }
    }

    /// Every channel, sorted by name.
    pub fn snapshot(&self) -> Vec<ChannelSummary> {
        let map = self.map.lock().expect("channels lock");
        let mut all: Vec<_> = map
            .values()
            .map(|c| {
                let state = c.state.lock().expect("channel lock");
                ChannelSummary {
                    name: c.name.clone(),
                    publisher: state.has_publisher(),
                    remote_publisher: state.remote.is_some(),
                    subscribers: state.subscribers,
                }
            })
            .collect();
        all.sort_by(|a, b| a.name.cmp(&b.name));
        all
    }
}

/// What `/healthz` says about a channel.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct ChannelSummary {
    pub name: String,
    pub publisher: bool,
    /// The publisher is connected to another relay of the cluster.
    pub remote_publisher: bool,
    pub subscribers: usize,
}

impl ChannelState {
    fn has_publisher(&self) -> bool {
        self.publisher.is_some() || self.remote.is_some()
    }
}

impl PublisherSlot {
    fn yields_to(&self, session: Option<&str>, force: bool) -> bool {
        may_replace(self.replaceable, self.session.as_deref(), session, force)
    }
}

/// The takeover rule, on one relay and across a cluster: a publisher is replaced when it
/// allowed it (`?takeover=1`), the newcomer's relay forces it (`--allow-takeover`), or the
/// newcomer presents its session (the same tracker back after a network drop).
pub fn may_replace(
    replaceable: bool,
    holder_session: Option<&str>,
    newcomer_session: Option<&str>,
    force: bool,
) -> bool {
    replaceable || force || (newcomer_session.is_some() && holder_session == newcomer_session)
}

impl Channel {
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Whether the channel has a publisher, here or on another relay.
    pub fn has_publisher(&self) -> bool {
        self.state.lock().expect("channel lock").has_publisher()
    }

    pub fn latest(&self) -> Option<Utf8Bytes> {
        self.state.lock().expect("channel lock").latest.clone()
    }

    /// The id of the channel's publisher on another relay.
    pub fn remote_publisher(&self) -> Option<Arc<str>> {
        self.state.lock().expect("channel lock").remote.clone()
    }

    /// Whether a publisher is connected to this relay.
    pub fn has_local_publisher(&self) -> bool {
        self.state.lock().expect("channel lock").publisher.is_some()
    }

    /// A frame of the channel's publisher on another relay: the latest frame, and to every
    /// subscriber. Refused (false) while a publisher is connected here: it holds the channel
    /// until the cluster's lease says otherwise.
    pub fn remote_frame(&self, text: Utf8Bytes) -> bool {
        let mut state = self.state.lock().expect("channel lock");
        if state.publisher.is_some() {
            return false;
        }
        state.latest = Some(text.clone());
        let _ = self.tx.send(Relayed {
            text,
            control: None,
        });
        true
    }

    /// Records which publisher on another relay holds the channel (`None`: none does) and tells
    /// subscribers when that changes whether the channel has a publisher.
    pub fn set_remote_publisher(&self, id: Option<Arc<str>>, metrics: &Metrics) {
        let mut state = self.state.lock().expect("channel lock");
        if state.remote == id {
            return;
        }
        let had = state.has_publisher();
        state.remote = id;
        if state.publisher.is_none() {
            let name = self.name.clone();
            if state.remote.is_some() {
                // Also after a takeover between relays: subscribers skip a repeated "back".
                self.send_control(
                    Control::PublisherBack { channel: name },
                    PublisherPresence::Back,
                );
            } else if had {
                self.send_control(
                    Control::PublisherGone { channel: name },
                    PublisherPresence::Gone,
                );
            }
        }
        metrics.set_channel(&self.name, state.has_publisher(), state.subscribers);
    }

    fn send_control(&self, control: Control, presence: PublisherPresence) {
        // An error only means there is no subscriber right now.
        let _ = self.tx.send(Relayed {
            text: control.to_json().into(),
            control: Some(presence),
        });
    }
}

impl Publisher {
    pub fn channel_name(&self) -> &str {
        &self.channel.name
    }

    /// Whether this publisher still holds the channel's slot (not replaced since).
    fn owns(&self, state: &ChannelState) -> bool {
        state.publisher.as_ref().is_some_and(|p| p.id == self.id)
    }

    /// Stores `text` as the latest frame and hands it to every subscriber. Returns false, sending
    /// nothing, once another publisher took the channel over: a message the old one was still
    /// handling when it was replaced must not interleave with the new one's frames.
    pub fn send(&self, text: Utf8Bytes) -> bool {
        let mut state = self.channel.state.lock().expect("channel lock");
        if !self.owns(&state) {
            return false;
        }
        state.latest = Some(text.clone());
        let _ = self.channel.tx.send(Relayed {
            text,
            control: None,
        });
        true
    }
}

impl Drop for Publisher {
    fn drop(&mut self) {
        let mut state = self.channel.state.lock().expect("channel lock");
        // After a takeover the slot belongs to the new publisher (here, or on another relay:
        // then subscribers still have a publisher).
        if self.owns(&state) {
            state.publisher = None;
            if state.remote.is_none() {
                self.channel.send_control(
                    Control::PublisherGone {
                        channel: self.channel.name.clone(),
                    },
                    PublisherPresence::Gone,
                );
            }
            self.channels.metrics.set_channel(
                &self.channel.name,
                state.has_publisher(),
                state.subscribers,
            );
        }
        drop(state);
        self.channels.remove_if_unused(&self.channel);
    }
}

impl Drop for Subscriber {
    fn drop(&mut self) {
        let mut state = self.channel.state.lock().expect("channel lock");
        state.subscribers -= 1;
        self.channels.metrics.set_channel(
            &self.channel.name,
            state.has_publisher(),
            state.subscribers,
        );
        drop(state);
        self.channels.remove_if_unused(&self.channel);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn channels() -> Arc<Channels> {
        Channels::new(4, Arc::new(Metrics::default()))
    }

    #[test]
    fn one_publisher_unless_replaceable_or_forced() {
        let ch = channels();
        let first = ch.publish("c", None, false, false).unwrap();
        assert!(ch.publish("c", None, true, false).is_err());
        let second = ch.publish("c", None, true, true).unwrap();
        assert!(first.evicted.is_cancelled());
        // The evicted publisher leaving does not free the new one's slot.
        drop(first);
        assert!(second.channel.has_publisher());
        let third = ch.publish("c", None, false, false).unwrap();
        assert!(second.evicted.is_cancelled());
        drop((second, third));
        assert!(ch.snapshot().is_empty(), "unused channels are forgotten");
    }

    #[test]
    fn only_the_same_session_replaces_a_publisher() {
        let ch = channels();
        let first = ch.publish("c", Some("s1"), false, false).unwrap();
        assert!(ch.publish("c", Some("s2"), false, false).is_err());
        assert!(ch.publish("c", None, false, false).is_err());
        assert!(!first.evicted.is_cancelled(), "refusals leave it alone");
        let again = ch.publish("c", Some("s1"), false, false).unwrap();
        assert!(first.evicted.is_cancelled());
        // Two publishers without a session are not the same one.
        drop((first, again));
        let _anonymous = ch.publish("c", None, false, false).unwrap();
        assert!(ch.publish("c", None, false, false).is_err());
    }

    #[test]
    fn a_replaced_publisher_can_no_longer_send() {
        let ch = channels();
        let old = ch.publish("c", None, true, false).unwrap();
        let mut sub = ch.subscribe("c");
        assert!(old.send("1".into()));
        let new = ch.publish("c", None, false, false).unwrap();
        assert!(!old.send("stale".into()), "refused once replaced");
        assert!(new.send("2".into()));
        let texts: Vec<String> = std::iter::from_fn(|| sub.rx.try_recv().ok())
            .filter(|m| m.control.is_none())
            .map(|m| m.text.to_string())
            .collect();
        assert_eq!(texts, ["1", "2"]);
        assert_eq!(ch.subscribe("c").latest.as_deref(), Some("2"));
    }

    #[test]
    fn late_subscriber_gets_the_latest_frame_then_the_stream() {
        let ch = channels();
        let publisher = ch.publish("c", None, false, false).unwrap();
        publisher.send("1".into());
        publisher.send("2".into());
        let mut sub = ch.subscribe("c");
        assert_eq!(sub.latest.as_ref().map(|t| t.as_str()), Some("2"));
        assert!(sub.channel.has_publisher());
        publisher.send("3".into());
        drop(publisher);
        assert_eq!(sub.rx.try_recv().unwrap().text.as_str(), "3");
        let gone = sub.rx.try_recv().unwrap();
        assert_eq!(gone.control, Some(PublisherPresence::Gone));
        assert!(gone.text.as_str().contains("publisher_gone"));
        let summary = ChannelSummary {
            name: "c".into(),
            publisher: false,
            remote_publisher: false,
            subscribers: 1,
        };
        assert_eq!(ch.snapshot(), [summary]);
    }

    #[test]
    fn a_publisher_on_another_relay_feeds_subscribers_until_one_connects_here() {
        let ch = Channels::new(16, Arc::new(Metrics::default()));
        let metrics = Metrics::default();
        let mut sub = ch.subscribe("c");
        let channel = sub.channel.clone();
        channel.set_remote_publisher(Some("r2-1".into()), &metrics);
        assert!(channel.has_publisher() && !channel.has_local_publisher());
        assert!(channel.remote_frame("1".into()));
        // A takeover on the other side says "back" again; the same id says nothing.
        channel.set_remote_publisher(Some("r3-1".into()), &metrics);
        channel.set_remote_publisher(Some("r3-1".into()), &metrics);
        // A publisher here (it took the lease): remote frames no longer pass.
        let local = ch.publish("c", None, false, false).unwrap();
        assert!(channel.remote_publisher().is_none());
        assert!(!channel.remote_frame("stale".into()));
        assert!(local.send("2".into()));
        // It is replaced from another relay: leaving, it does not say "gone".
        channel.set_remote_publisher(Some("r2-2".into()), &metrics);
        drop(local);
        assert!(channel.remote_frame("3".into()));
        channel.set_remote_publisher(None, &metrics);
        let seen: Vec<String> = std::iter::from_fn(|| sub.rx.try_recv().ok())
            .map(|m| m.text.to_string())
            .map(|t| {
                t.replace("{\"type\":\"publisher_", "")
                    .replace(",\"channel\":\"c\"}", "")
            })
            .collect();
        assert_eq!(
            seen,
            ["back\"", "1", "back\"", "back\"", "2", "3", "gone\""]
        );
        assert_eq!(channel.latest().as_deref(), Some("3"));
    }
}
