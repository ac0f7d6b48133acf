//! One publisher per channel across the cluster: a lease in the `kamen_leases` bucket.
//!
//! nats-server 2.9 (Debian 12's) has no per-key TTL, so the lease is built from what it has:
//! - the bucket's `max_age` is the TTL: a key not written for that long is removed by the
//!   server, so a lease outlives a killed relay by at most the TTL;
//! - taking a free channel is a create (stored only if the key does not exist);
//! - renewing (every third of the TTL), taking over (by the takeover rule of one relay) and
//!   releasing are writes that name the revision they replace, so of two relays racing for a
//!   channel exactly one wins, and a relay that lost its lease notices at its next write.
//!
//! A publisher that connects while NATS is unreachable publishes here at once and takes the
//! lease when NATS answers; if another relay's publisher got the channel meanwhile, that one
//! keeps it and this one is closed (1008).

use std::sync::Arc;
use std::time::Duration;

use async_nats::Subject;
use async_nats::jetstream::kv::{self, CreateErrorKind, Operation, UpdateErrorKind};
use axum::extract::ws::Utf8Bytes;
use bytes::Bytes;
use futures_util::StreamExt;
use tokio::time::{Instant, MissedTickBehavior};
use tokio_util::sync::CancellationToken;
use tracing::{info, warn};

use super::Cluster;
use super::wire::{self, LeaseRecord, Presence, PresenceEvent};

/// Attempts at a lease that keeps changing hands under us before giving up for now.
const ATTEMPTS: usize = 5;

/// The answer to a publisher asking for its channel.
pub enum Claim {
    Granted(Lease),
    /// Another relay's publisher holds the channel and may not be replaced.
    Busy,
}

/// A publisher's hold on its channel in the cluster; dropping it releases the channel.
pub struct Lease {
    cluster: Arc<Cluster>,
    id: Arc<str>,
    frames: Subject,
    /// Cancelled when another publisher in the cluster holds the channel: close this one.
    pub lost: CancellationToken,
    release: CancellationToken,
}

impl Lease {
    /// Sends a validated frame to the other relays, once (and to the latest-frame bucket).
    pub fn forward(&self, text: &Utf8Bytes) {
        let payload = Bytes::from(text.clone());
        self.cluster
            .forward(self.frames.clone(), self.id.clone(), payload);
    }
}

impl Drop for Lease {
    fn drop(&mut self) {
        self.release.cancel();
    }
}

/// The outcome of one attempt on the bucket.
enum Attempt {
    Held(u64),
    /// Held by this other publisher.
    Taken(String),
    /// NATS did not answer usefully; try again later.
    Unavailable(String),
}

impl Cluster {
    /// Asks for `channel`'s lease for a new publisher here, by the takeover rule of one relay
    /// (`session`, `replaceable` = `?takeover=1`, `force` = `--allow-takeover`).
    pub async fn claim(
        self: &Arc<Self>,
        channel: &str,
        session: Option<&str>,
        replaceable: bool,
        force: bool,
    ) -> Claim {
        let key = wire::channel_key(channel);
        let id = self.next_publisher_id();
        let record = LeaseRecord {
            relay: self.relay_id.clone(),
            publisher: id.to_string(),
            session: session.map(str::to_owned),
            replaceable,
        };
        let mut held = None;
        if let Some(stores) = self.stores().filter(|_| self.connected()) {
            match take(&stores.leases, &key, &record, |holder| {
                holder.yields_to(session, force)
            })
            .await
            {
                Attempt::Held(revision) => held = Some(revision),
                Attempt::Taken(_) => return Claim::Busy,
                Attempt::Unavailable(err) => warn!(
                    "the lease of channel {channel:?} cannot be read ({err}): the publisher \
                     starts here and takes it when NATS answers"
                ),
            }
        }
        if held.is_some() {
            self.announce(&key, presence(PresenceEvent::Back, &id))
                .await;
        }
        let (lost, release) = (CancellationToken::new(), CancellationToken::new());
        let keeper = Keeper {
            cluster: self.clone(),
            channel: channel.to_owned(),
            key: key.clone(),
            record,
            held,
            lost: lost.clone(),
        };
        self.tasks.spawn(keeper.run(release.clone()));
        Claim::Granted(Lease {
            cluster: self.clone(),
            frames: wire::frames_subject(&key).into(),
            id,
            lost,
            release,
        })
    }
}

fn presence(event: PresenceEvent, id: &str) -> Presence {
    Presence {
        event,
        publisher: id.to_owned(),
    }
}

/// Takes the lease `key` for `record`: creates it, or replaces a holder for which `replace`
/// says yes (the holder's own record, found after a write whose answer was lost, counts as
/// held).
async fn take(
    leases: &kv::Store,
    key: &str,
    record: &LeaseRecord,
    replace: impl Fn(&LeaseRecord) -> bool,
) -> Attempt {
    let value = record.to_bytes();
    for _ in 0..ATTEMPTS {
        match leases.create(key, value.clone()).await {
            Ok(revision) => return Attempt::Held(revision),
            Err(err) if err.kind() == CreateErrorKind::AlreadyExists => {}
            Err(err) => return Attempt::Unavailable(err.to_string()),
        }
        let entry = match leases.entry(key).await {
            Ok(Some(entry)) if entry.operation == Operation::Put => entry,
            // Expired or released meanwhile: create again.
            Ok(_) => continue,
            Err(err) => return Attempt::Unavailable(err.to_string()),
        };
        // Anything that is not a lease of ours is no one's.
        let holder = LeaseRecord::parse(&entry.value);
        if let Some(holder) = &holder {
            if holder.publisher == record.publisher {
                return Attempt::Held(entry.revision);
            }
            if !replace(holder) {
                return Attempt::Taken(holder.publisher.clone());
            }
        }
        match leases.update(key, value.clone(), entry.revision).await {
            Ok(revision) => {
                if let Some(holder) = holder {
                    info!(
                        "publisher {} took channel key {key:?} over from publisher {}",
                        record.publisher, holder.publisher
                    );
                }
                return Attempt::Held(revision);
            }
            Err(err) if err.kind() == UpdateErrorKind::WrongLastRevision => continue,
            Err(err) => return Attempt::Unavailable(err.to_string()),
        }
    }
    Attempt::Unavailable("the lease kept changing hands".into())
}

/// The task that renews a lease while its publisher lives and releases it after.
struct Keeper {
    cluster: Arc<Cluster>,
    channel: String,
    key: String,
    record: LeaseRecord,
    /// The revision of the lease as last written by this keeper; `None` until it holds it.
    held: Option<u64>,
    lost: CancellationToken,
}

impl Keeper {
    async fn run(mut self, release: CancellationToken) {
        // A publisher elsewhere that takes the channel over says so at once: renewing then
        // finds out whether it really holds the lease now.
        let mut notices = self
            .cluster
            .client
            .subscribe(wire::presence_subject(&self.key))
            .await
            .ok();
        let mut online = self.cluster.online.subscribe();
        let period = self.cluster.lease_ttl() / 3;
        let mut renew = tokio::time::interval_at(Instant::now() + period, period);
        renew.set_missed_tick_behavior(MissedTickBehavior::Delay);
        loop {
            tokio::select! {
                _ = release.cancelled() => break,
                _ = renew.tick() => {}
                _ = online.changed() => {}
                notice = next_notice(&mut notices) => match notice {
                    Some(p) if p.event == PresenceEvent::Back && p.publisher != self.record.publisher => {}
                    _ => continue,
                },
            }
            if let Some(holder) = self.renew().await {
                warn!(
                    "publisher {holder} holds channel {:?} now: closing the one here",
                    self.channel
                );
                self.cluster.metrics.leases_lost.inc();
                self.lost.cancel();
                return;
            }
        }
        self.release().await;
    }

    /// Writes the lease again; the id of the publisher that holds it when another one does.
    async fn renew(&mut self) -> Option<String> {
        let stores = self.cluster.stores().filter(|_| self.cluster.connected())?;
        let value = self.record.to_bytes();
        let attempt = match self.held {
            Some(revision) => match stores.leases.update(&self.key, value, revision).await {
                Ok(revision) => Attempt::Held(revision),
                // Not ours as we left it: expired (NATS was away longer than the TTL), or taken.
                Err(err) if err.kind() == UpdateErrorKind::WrongLastRevision => {
                    take(&stores.leases, &self.key, &self.record, |_| false).await
                }
                Err(err) => Attempt::Unavailable(err.to_string()),
            },
            // Started while NATS was away: whoever holds the channel now keeps it.
            None => take(&stores.leases, &self.key, &self.record, |_| false).await,
        };
        match attempt {
            Attempt::Held(revision) => {
                if self.held.is_none() {
                    let id = &self.record.publisher;
                    self.cluster
                        .announce(&self.key, presence(PresenceEvent::Back, id))
                        .await;
                }
                self.held = Some(revision);
                None
            }
            Attempt::Taken(holder) => Some(holder),
            Attempt::Unavailable(_) => None,
        }
    }

    /// Frees the channel for a publisher on any relay (or lets it expire if NATS is away).
    async fn release(self) {
        let (Some(revision), Some(stores)) = (self.held, self.cluster.stores()) else {
            return;
        };
        if !self.cluster.connected() {
            return;
        }
        let deleted = tokio::time::timeout(
            Duration::from_secs(2),
            stores
                .leases
                .delete_expect_revision(&self.key, Some(revision)),
        )
        .await;
        if matches!(deleted, Ok(Ok(()))) {
            let gone = presence(PresenceEvent::Gone, &self.record.publisher);
            self.cluster.announce(&self.key, gone).await;
        }
    }
}

/// The next presence message, or never without a subscription.
async fn next_notice(notices: &mut Option<async_nats::Subscriber>) -> Option<Presence> {
    match notices {
        Some(subscriber) => match subscriber.next().await {
            Some(message) => Presence::parse(&message.payload),
            None => std::future::pending().await,
        },
        None => std::future::pending().await,
    }
}
