//! A channel's link to the cluster while it has subscribers here: the frames and presence of its
//! publisher on another relay, checked and handed to the local channel.
//!
//! The link subscribes to the channel's subjects first, then reads the lease and the latest
//! frame from the buckets, so nothing published in between is missed: frames that arrive and
//! are not newer than the latest one read (same source, `seq` not higher) are dropped as
//! repeats. Every frame from NATS is validated again (another NATS client could publish
//! anything there) and must come from the publisher that holds the channel: frames of one that
//! was replaced are dropped. A publisher whose relay died says no `gone`: the link checks the
//! lease every half TTL while the channel has a publisher elsewhere, and says `gone` once the
//! lease has expired.

use std::sync::{Arc, Weak};
use std::time::Duration;

use async_nats::jetstream::kv::Operation;
use async_nats::{HeaderMap, Message};
use axum::extract::ws::Utf8Bytes;
use bytes::Bytes;
use futures_util::StreamExt;
use kamen_protocol::parse_frame;
use tokio::sync::watch;
use tokio::time::{Instant, MissedTickBehavior};
use tokio_util::sync::CancellationToken;
use tracing::{debug, warn};

use super::Cluster;
use super::wire::{self, LeaseRecord, Presence, PresenceEvent};
use crate::channels::Channel;

/// The key-value header that marks a deleted or purged key.
const KV_OPERATION: &str = "KV-Operation";

/// Held by each subscriber session of the channel; the last one dropped ends the link.
pub struct Link {
    channel: Arc<Channel>,
    stop: CancellationToken,
    ready: watch::Receiver<bool>,
}

impl Link {
    /// Waits (at most `within`) until the link has read the channel's lease and latest frame,
    /// so that a new subscriber is told the truth at once. With NATS away it does not wait.
    pub async fn ready(&self, within: Duration) {
        let mut ready = self.ready.clone();
        let _ = tokio::time::timeout(within, ready.wait_for(|r| *r)).await;
    }
}

impl Drop for Link {
    fn drop(&mut self) {
        self.stop.cancel();
    }
}

impl Cluster {
    /// The link of `channel`, started if it has none.
    pub fn join(self: &Arc<Self>, channel: &Arc<Channel>) -> Arc<Link> {
        let mut links = self.links.lock().expect("links lock");
        if let Some(link) = links.get(channel.name()).and_then(Weak::upgrade)
            && Arc::ptr_eq(&link.channel, channel)
        {
            return link;
        }
        let (ready_tx, ready) = watch::channel(false);
        let link = Arc::new(Link {
            channel: channel.clone(),
            stop: CancellationToken::new(),
            ready,
        });
        links.insert(channel.name().to_owned(), Arc::downgrade(&link));
        let runner = Runner {
            cluster: self.clone(),
            channel: channel.clone(),
            key: wire::channel_key(channel.name()),
            repeat_of: None,
            warned: false,
        };
        self.tasks
            .spawn(runner.run(link.stop.clone(), ready_tx, Arc::downgrade(&link)));
        link
    }
}

struct Runner {
    cluster: Arc<Cluster>,
    channel: Arc<Channel>,
    key: String,
    /// The latest frame read from the bucket (source, seq): frames up to it are repeats.
    repeat_of: Option<(String, u64)>,
    /// Whether an invalid message from NATS was logged already (later ones are only counted).
    warned: bool,
}

impl Runner {
    async fn run(mut self, stop: CancellationToken, ready: watch::Sender<bool>, link: Weak<Link>) {
        let client = &self.cluster.client;
        let subscribed = async {
            let frames = client.subscribe(wire::frames_subject(&self.key)).await?;
            let presence = client.subscribe(wire::presence_subject(&self.key)).await?;
            // Once the server has the subscriptions, nothing published after is missed.
            let _ = tokio::time::timeout(Duration::from_secs(2), client.flush()).await;
            Ok::<_, async_nats::SubscribeError>((frames, presence))
        };
        let (mut frames, mut presence) = tokio::select! {
            _ = stop.cancelled() => return self.forget(&link),
            subscribed = subscribed => match subscribed {
                Ok(subscriptions) => subscriptions,
                Err(err) => {
                    warn!("cannot subscribe to channel {:?} in NATS: {err}", self.channel.name());
                    let _ = ready.send(true);
                    return self.forget(&link);
                }
            },
        };
        let mut online = self.cluster.online.subscribe();
        if self.cluster.online() {
            self.sync(true).await;
        }
        let _ = ready.send(true);
        let period = self.cluster.lease_ttl() / 2;
        let mut check = tokio::time::interval_at(Instant::now() + period, period);
        check.set_missed_tick_behavior(MissedTickBehavior::Delay);
        loop {
            tokio::select! {
                _ = stop.cancelled() => break,
                message = frames.next() => match message {
                    Some(message) => self.frame(message.payload, message.headers.as_ref(), true),
                    None => break,
                },
                message = presence.next() => match message {
                    Some(message) => self.presence(&message),
                    None => break,
                },
                // Back after an outage: the publisher may have changed or left meanwhile.
                changed = online.changed() => {
                    if changed.is_err() {
                        break;
                    }
                    self.sync(true).await;
                }
                _ = check.tick() => {
                    if self.channel.remote_publisher().is_some() {
                        self.sync(false).await;
                    }
                }
            }
        }
        let _ = frames.unsubscribe().await;
        let _ = presence.unsubscribe().await;
        self.forget(&link);
    }

    /// Removes this link from the cluster's map unless a newer one took its place.
    fn forget(&self, link: &Weak<Link>) {
        let mut links = self.cluster.links.lock().expect("links lock");
        if links
            .get(self.channel.name())
            .is_some_and(|l| l.ptr_eq(link))
        {
            links.remove(self.channel.name());
        }
    }

    /// Reads who holds the channel (and, with `latest`, its latest frame) from the buckets. The
    /// frame is read first: a publisher that stored it and still holds the lease read after is
    /// announced before the frame is handed on, as its live frames would be.
    async fn sync(&mut self, latest: bool) {
        let Some(stores) = self.cluster.stores() else {
            return;
        };
        let stored = if latest && !self.channel.has_local_publisher() {
            // The stored message itself, with its headers: it passes the checks a live one does.
            let subject = wire::frames_subject(&self.key);
            stores
                .latest
                .stream
                .direct_get_last_for_subject(subject)
                .await
                .ok()
        } else {
            None
        };
        match stores.leases.entry(&self.key).await {
            Ok(entry) => {
                let holder = entry
                    .filter(|e| e.operation == Operation::Put)
                    .and_then(|e| LeaseRecord::parse(&e.value))
                    .filter(|l| l.relay != self.cluster.relay_id)
                    .map(|l| Arc::from(l.publisher));
                self.set_publisher(holder);
            }
            Err(err) => debug!("lease of {:?} not read: {err}", self.channel.name()),
        }
        let Some(stored) = stored else {
            return;
        };
        if self.channel.has_local_publisher()
            || self
                .channel
                .latest()
                .is_some_and(|l| l.as_bytes() == stored.payload)
        {
            return;
        }
        self.frame(stored.payload, Some(&stored.headers), false);
    }

    fn set_publisher(&self, id: Option<Arc<str>>) {
        self.channel
            .set_remote_publisher(id, &self.cluster.relay_metrics);
    }

    /// A frame from NATS: `live` from the subscription, or else the latest one stored in the
    /// bucket (which may be of a publisher that has left).
    fn frame(&mut self, payload: Bytes, headers: Option<&HeaderMap>, live: bool) {
        let metrics = &self.cluster.metrics;
        if headers
            .and_then(|h| h.get(KV_OPERATION))
            .is_some_and(|op| op.as_str() != "PUT")
        {
            return;
        }
        let Ok(text) = Utf8Bytes::try_from(payload) else {
            return self.reject("utf8", "a frame that is not UTF-8");
        };
        let frame = match parse_frame(text.as_str()) {
            Ok(frame) => frame,
            Err(err) => return self.reject(err.reason(), &format!("an invalid frame: {err}")),
        };
        let Some(sender) = headers
            .and_then(|h| h.get(wire::PUBLISHER_HEADER))
            .map(|v| v.as_str())
            .filter(|id| wire::valid_id(id))
        else {
            return self.reject("no_publisher", "a frame without its publisher's id");
        };
        if live {
            match self.channel.remote_publisher() {
                // Its presence message was missed (or not yet seen): the frame says it all.
                None if !self.channel.has_local_publisher() => {
                    self.set_publisher(Some(Arc::from(sender)));
                }
                Some(current) if &*current != sender => {
                    return metrics.dropped("stale_publisher");
                }
                _ => {}
            }
            if let Some((source, seq)) = &self.repeat_of {
                if frame.source == *source && frame.seq <= *seq {
                    return;
                }
                self.repeat_of = None;
            }
        } else {
            self.repeat_of = Some((frame.source, frame.seq));
        }
        if self.channel.remote_frame(text) {
            metrics.received.inc();
        } else {
            metrics.dropped("local_publisher");
        }
    }

    fn presence(&mut self, message: &Message) {
        let Some(presence) = Presence::parse(&message.payload) else {
            return self.reject("presence", "a presence message it cannot read");
        };
        // A relay never hears itself (no_echo), and a publisher here rules the channel.
        if self.channel.has_local_publisher() {
            return;
        }
        match presence.event {
            PresenceEvent::Back => self.set_publisher(Some(Arc::from(presence.publisher))),
            PresenceEvent::Gone => {
                if self
                    .channel
                    .remote_publisher()
                    .is_some_and(|p| *p == *presence.publisher)
                {
                    self.set_publisher(None);
                }
            }
        }
    }

    /// Counts (and logs once per link) a message from NATS that is not delivered.
    fn reject(&mut self, reason: &'static str, what: &str) {
        self.cluster.metrics.rejected(reason);
        if !std::mem::replace(&mut self.warned, true) {
            warn!(
                "NATS delivered {what} on channel {:?}: not delivered (further ones are only \
                 counted in kamen_relay_nats_rejected_total)",
                self.channel.name()
            );
        }
    }
}
