//! Relays sharing channels through NATS (`--nats`): several relays serve one channel as if they
//! were one.
//!
//! - A publisher here takes its channel's **lease** in a JetStream key-value bucket
//!   ([`lease`]), so a channel has one publisher in the whole cluster; its validated frames go
//!   out once, on the channel's subject, which is also where the bucket of **latest frames**
//!   keeps them for late joiners.
//! - While a channel has subscribers here, its **link** ([`link`]) subscribes to the channel's
//!   frames and to its publisher's presence, and hands them to the local channel, whose
//!   queues, limits and control messages are those of a relay alone.
//! - NATS unreachable: local publishers keep serving local subscribers (nothing is forwarded),
//!   async-nats reconnects with backoff, `/healthz` says `degraded`; once back, leases are
//!   renewed or retaken and links resynchronized.

mod lease;
mod link;
mod wire;

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, RwLock, Weak};
use std::time::Duration;

use anyhow::{Context as _, bail};
use async_nats::jetstream::{self, kv, stream};
use async_nats::{Client, ConnectOptions, Event, HeaderMap, ServerAddr, Subject};
use bytes::Bytes;
use tokio::sync::{mpsc, watch};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;
use tracing::{info, warn};

use crate::config::{NatsSettings, redacted};
use crate::metrics::{Metrics, NatsMetrics};

pub use lease::{Claim, Lease};
pub use link::Link;

/// How long a channel's latest frame stays in the bucket after the last one was published.
const LATEST_MAX_AGE: Duration = Duration::from_secs(3600);
/// JetStream requests (lease operations, bucket reads) give up after this.
const REQUEST_TIMEOUT: Duration = Duration::from_secs(3);
/// Frames waiting to be published to NATS; beyond, they are dropped (and counted).
const FORWARD_QUEUE: usize = 256;

/// This relay's membership of the cluster.
pub struct Cluster {
    client: Client,
    jetstream: jetstream::Context,
    settings: NatsSettings,
    /// Random per process: a lease names the relay its publisher is on.
    relay_id: String,
    next_publisher: AtomicU64,
    /// The buckets, once NATS answered; `None` before.
    stores: RwLock<Option<Stores>>,
    /// The lease bucket's TTL (the value of the relay that created it).
    lease_ttl_ms: AtomicU64,
    status: Arc<Status>,
    /// Counts each time the relay is connected with its buckets ready: links and leases
    /// resynchronize when it moves.
    online: watch::Sender<u64>,
    forward: mpsc::Sender<Outgoing>,
    links: Mutex<HashMap<String, Weak<Link>>>,
    metrics: NatsMetrics,
    /// The relay's own series (a channel's publisher gauge).
    relay_metrics: Arc<Metrics>,
    tasks: TaskTracker,
}

#[derive(Clone)]
struct Stores {
    leases: kv::Store,
    latest: kv::Store,
}

/// The connection's state as async-nats reports it, shared with its event callback.
struct Status {
    connected: watch::Sender<bool>,
    metrics: NatsMetrics,
}

/// A frame on its way to NATS.
struct Outgoing {
    subject: Subject,
    publisher: Arc<str>,
    payload: Bytes,
}

impl Cluster {
    /// Connects to NATS and opens (or creates) the buckets. Unreachable servers, bad
    /// credentials or a server without JetStream are errors unless `--nats-optional`, which
    /// starts at once and joins when it can.
    pub async fn connect(
        settings: &NatsSettings,
        relay_metrics: &Arc<Metrics>,
        tasks: &TaskTracker,
        shutdown: &CancellationToken,
    ) -> anyhow::Result<Arc<Cluster>> {
        let metrics = relay_metrics
            .nats
            .clone()
            .expect("the metrics of a cluster member have the nats series");
        let relay_id = random_id()?;
        let status = Arc::new(Status {
            connected: watch::Sender::new(false),
            metrics: metrics.clone(),
        });
        let addrs: Vec<ServerAddr> = settings
            .urls
            .iter()
            .map(|u| u.parse())
            .collect::<Result<_, _>>()
            .context("--nats")?;
        let client = options(settings, &relay_id, status.clone())
            .await?
            .connect(addrs)
            .await
            .map_err(|e| {
                anyhow::anyhow!("cannot connect to NATS at {}: {e}", shown(&settings.urls))
            })?;
        let mut jetstream = jetstream::new(client.clone());
        jetstream.set_timeout(REQUEST_TIMEOUT);
        let (forward, outgoing) = mpsc::channel(FORWARD_QUEUE);
        let cluster = Arc::new(Cluster {
            client,
            jetstream,
            settings: settings.clone(),
            relay_id,
            next_publisher: AtomicU64::new(0),
            stores: RwLock::default(),
            lease_ttl_ms: AtomicU64::new(settings.lease_ttl.as_millis() as u64),
            status,
            online: watch::Sender::new(0),
            forward,
            links: Mutex::default(),
            metrics,
            relay_metrics: relay_metrics.clone(),
            tasks: tasks.clone(),
        });
        if cluster.connected() {
            cluster.status.on_event(Event::Connected);
        }
        if !settings.optional {
            // Fatal at start: a NATS without JetStream, or one that refuses the buckets.
            cluster.open_stores().await?;
        }
        let (forwarding, stores) = (cluster.clone(), cluster.clone());
        let (stop_forwarding, stop_stores) = (shutdown.clone(), shutdown.clone());
        tasks.spawn(async move {
            tokio::select! {
                _ = stop_forwarding.cancelled() => {}
                _ = forwarding.forward_frames(outgoing) => {}
            }
        });
        tasks.spawn(async move {
            tokio::select! {
                _ = stop_stores.cancelled() => {}
                _ = stores.keep_stores() => {}
            }
        });
        info!(
            "relay {} joins the cluster through NATS at {}",
            cluster.relay_id,
            shown(&settings.urls)
        );
        Ok(cluster)
    }

    /// Sends what is still queued for NATS (the last presence messages), briefly.
    pub async fn flush(&self) {
        if self.connected() {
            let _ = tokio::time::timeout(Duration::from_secs(1), self.client.flush()).await;
        }
    }

    /// Connected, with the buckets open: leases and latest frames can be read and written.
    pub fn online(&self) -> bool {
        self.connected() && self.stores().is_some()
    }

    /// The client's own state (the event callback that logs changes runs a little later).
    fn connected(&self) -> bool {
        self.client.connection_state() == async_nats::connection::State::Connected
    }

    fn stores(&self) -> Option<Stores> {
        self.stores.read().expect("stores lock").clone()
    }

    pub fn lease_ttl(&self) -> Duration {
        Duration::from_millis(self.lease_ttl_ms.load(Ordering::Relaxed))
    }

    /// What `/healthz` says of the cluster.
    pub fn health(&self) -> serde_json::Value {
        serde_json::json!({
            "connected": self.connected(),
            "online": self.online(),
            "relay_id": self.relay_id,
            "lease_ttl_ms": self.lease_ttl().as_millis() as u64,
            "servers": self.settings.urls.iter().map(|u| redacted(u)).collect::<Vec<_>>(),
        })
    }

    /// Hands a frame to the forwarder; never waits (a full queue drops it).
    fn forward(&self, subject: Subject, publisher: Arc<str>, payload: Bytes) {
        let outgoing = Outgoing {
            subject,
            publisher,
            payload,
        };
        if self.forward.try_send(outgoing).is_err() {
            self.metrics.dropped("queue_full");
        }
    }

    /// Publishes the frames handed to [`Cluster::forward`], in order.
    async fn forward_frames(self: &Arc<Self>, mut outgoing: mpsc::Receiver<Outgoing>) {
        let header = async_nats::HeaderName::from_static(wire::PUBLISHER_HEADER);
        while let Some(frame) = outgoing.recv().await {
            // While disconnected async-nats would queue frames and send them, stale, later.
            if !self.connected() {
                self.metrics.dropped("disconnected");
                continue;
            }
            let mut headers = HeaderMap::new();
            headers.insert(header.clone(), &*frame.publisher);
            match self
                .client
                .publish_with_headers(frame.subject, headers, frame.payload)
                .await
            {
                Ok(()) => {
                    self.metrics.forwarded.inc();
                }
                Err(_) => self.metrics.dropped("disconnected"),
            }
        }
    }

    /// Publishes a presence message of a publisher here (best effort: a relay that misses it
    /// learns the same from the lease bucket).
    async fn announce(&self, key: &str, presence: wire::Presence) {
        if self.connected() {
            let subject = wire::presence_subject(key);
            let _ = self.client.publish(subject, presence.to_bytes()).await;
        }
    }

    /// Opens the buckets after every (re)connection, creating them on a new NATS.
    async fn keep_stores(self: &Arc<Self>) {
        let mut connected = self.status.connected.subscribe();
        loop {
            if connected.wait_for(|c| *c).await.is_err() {
                return;
            }
            let mut warned = false;
            loop {
                match self.open_stores().await {
                    Ok(()) => break,
                    Err(err) if !warned => {
                        warned = true;
                        warn!(
                            "NATS is connected but its key-value buckets are not usable: {err:#}"
                        );
                    }
                    Err(_) => {}
                }
                tokio::time::sleep(Duration::from_secs(1)).await;
                if !*connected.borrow() {
                    break;
                }
            }
            if self.stores().is_some() {
                self.online.send_modify(|n| *n += 1);
            }
            if connected.wait_for(|c| !*c).await.is_err() {
                return;
            }
        }
    }

    async fn open_stores(&self) -> anyhow::Result<()> {
        let ttl = self.settings.lease_ttl;
        let leases = self
            .bucket(
                wire::LEASES_BUCKET,
                "kamen-relay: one publisher per channel",
                ttl,
                256,
            )
            .await?;
        let latest = self
            .bucket(
                wire::LATEST_BUCKET,
                "kamen-relay: each channel's latest frame, for late joiners",
                LATEST_MAX_AGE,
                kamen_protocol::MAX_MESSAGE_BYTES as i32,
            )
            .await?;
        let bucket_ttl = leases.stream.cached_info().config.max_age;
        if bucket_ttl != ttl {
            warn!(
                "the cluster's lease bucket expires leases after {}, not --nats-lease-ttl {}: \
                 using the bucket's (every relay of a cluster uses one TTL)",
                humantime::format_duration(bucket_ttl),
                humantime::format_duration(ttl)
            );
        }
        self.lease_ttl_ms
            .store(bucket_ttl.as_millis().max(1000) as u64, Ordering::Relaxed);
        *self.stores.write().expect("stores lock") = Some(Stores { leases, latest });
        Ok(())
    }

    /// The bucket `name`, created with these limits if it does not exist (the first relay of a
    /// cluster creates it; another one starting at the same time finds it).
    async fn bucket(
        &self,
        name: &str,
        description: &str,
        max_age: Duration,
        max_value_size: i32,
    ) -> anyhow::Result<kv::Store> {
        if let Ok(store) = self.jetstream.get_key_value(name).await {
            return Ok(store);
        }
        // The stream a key-value bucket is, as async-nats' `create_key_value` makes it; that
        // one first reads the account's info in a form nats-server 2.9 does not send.
        let config = stream::Config {
            name: format!("KV_{name}"),
            description: Some(description.to_owned()),
            subjects: vec![format!("$KV.{name}.>")],
            max_messages_per_subject: 1,
            max_age,
            max_message_size: max_value_size,
            storage: stream::StorageType::File,
            num_replicas: usize::from(self.settings.replicas),
            allow_rollup: true,
            deny_delete: true,
            allow_direct: true,
            discard: stream::DiscardPolicy::New,
            ..stream::Config::default()
        };
        let created = self.jetstream.create_stream(config).await;
        match self.jetstream.get_key_value(name).await {
            Ok(store) => Ok(store),
            Err(get) => Err(match created {
                Err(create) => anyhow::Error::new(create),
                Ok(_) => anyhow::Error::new(get),
            }
            .context(format!(
                "cannot create the key-value bucket {name} (is JetStream enabled: nats-server -js?)"
            ))),
        }
    }

    fn next_publisher_id(&self) -> Arc<str> {
        let n = self.next_publisher.fetch_add(1, Ordering::Relaxed) + 1;
        format!("{}-{n}", self.relay_id).into()
    }
}

/// async-nats' options from the command line: auth, TLS, timeouts, and the event callback
/// that logs each change of the connection's state once.
async fn options(
    settings: &NatsSettings,
    relay_id: &str,
    status: Arc<Status>,
) -> anyhow::Result<ConnectOptions> {
    let mut options = ConnectOptions::new();
    if let Some(path) = &settings.creds {
        options = options
            .credentials_file(path)
            .await
            .with_context(|| format!("cannot read the NATS credentials {}", path.display()))?;
    }
    if let Some(token) = &settings.token {
        options = options.token(token.clone());
    }
    if let Some((user, password)) = &settings.user_password {
        options = options.user_and_password(user.clone(), password.clone());
    }
    if let Some(ca) = &settings.ca {
        if !ca.is_file() {
            bail!("cannot read the NATS CA certificate {}", ca.display());
        }
        options = options.add_root_certificates(ca.clone());
    }
    if let Some((cert, key)) = &settings.client_cert {
        options = options.add_client_certificate(cert.clone(), key.clone());
    }
    if settings.optional {
        options = options.retry_on_initial_connect();
    }
    let options = options
        .name(format!("kamen-relay {relay_id}"))
        // A relay never needs its own frames back.
        .no_echo()
        .connection_timeout(Duration::from_secs(5))
        .request_timeout(Some(REQUEST_TIMEOUT))
        .ping_interval(Duration::from_secs(5))
        .event_callback(move |event| {
            let status = status.clone();
            async move { status.on_event(event) }
        });
    Ok(options)
}

impl Status {
    fn on_event(&self, event: Event) {
        match event {
            Event::Connected => {
                let first = self.metrics.disconnects.get() == 0;
                if self
                    .connected
                    .send_if_modified(|c| !std::mem::replace(c, true))
                {
                    self.metrics.connected.set(1);
                    if first {
                        info!("connected to NATS");
                    } else {
                        info!("reconnected to NATS: the cluster is whole again");
                    }
                }
            }
            // Closed only follows our own shutdown (reconnection attempts never end).
            Event::Closed | Event::Draining => {}
            Event::Disconnected => {
                if self
                    .connected
                    .send_if_modified(|c| std::mem::replace(c, false))
                {
                    self.metrics.connected.set(0);
                    self.metrics.disconnects.inc();
                    warn!(
                        "lost the connection to NATS: serving this relay's own publishers and \
                         subscribers only, reconnecting"
                    );
                }
            }
            Event::SlowConsumer(sid) => {
                warn!("NATS subscription {sid} fell behind: the server dropped messages for it")
            }
            Event::LameDuckMode => info!("the NATS server is shutting down (lame duck mode)"),
            Event::ServerError(err) => warn!("NATS server error: {err}"),
            Event::ClientError(err) => warn!("NATS client error: {err}"),
        }
    }
}

/// The server URLs for logs and errors, without credentials.
fn shown(urls: &[String]) -> String {
    urls.iter()
        .map(|u| redacted(u))
        .collect::<Vec<_>>()
        .join(",")
}

/// 64 random bits as 16 hex digits.
fn random_id() -> anyhow::Result<String> {
    let mut bytes = [0u8; 8];
    getrandom::fill(&mut bytes).context("no random source for the relay id")?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}
