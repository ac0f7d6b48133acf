//! The state every handler shares, passed explicitly through axum's `State`.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Instant;

use tokio::sync::broadcast;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

use crate::channels::{Channels, Relayed};
use crate::cluster::Cluster;
use crate::config::Settings;
use crate::host::HostGuard;
use crate::limits::{ConnectionLimiter, ConnectionPermit};
use crate::metrics::Metrics;

#[derive(Clone)]
pub struct AppState {
    pub settings: Arc<Settings>,
    pub channels: Arc<Channels>,
    pub metrics: Arc<Metrics>,
    pub limiter: Arc<ConnectionLimiter>,
    pub hosts: Arc<HostGuard>,
    /// With `--nats`: the other relays sharing these channels.
    pub cluster: Option<Arc<Cluster>>,
    /// Cancelled on SIGINT/SIGTERM: every session closes with 1001.
    pub shutdown: CancellationToken,
    /// Every connection and websocket task, so shutdown can wait for their close handshakes.
    pub tasks: TaskTracker,
    /// The one ring of `--legacy` mode, shared by all its clients.
    pub legacy: broadcast::Sender<Relayed>,
    pub started: Instant,
}

impl AppState {
    pub fn new(settings: Settings) -> Self {
        let metrics = Arc::new(Metrics::new(settings.nats.is_some()));
        let limits = &settings.limits;
        AppState {
            channels: crate::channels::Channels::new(limits.subscriber_queue, metrics.clone()),
            limiter: ConnectionLimiter::new(limits.max_connections, limits.max_connections_per_ip),
            hosts: Arc::new(HostGuard::new(settings.bind, settings.allow_hosts.clone())),
            cluster: None,
            legacy: broadcast::channel(limits.subscriber_queue).0,
            metrics,
            shutdown: CancellationToken::new(),
            tasks: TaskTracker::new(),
            started: Instant::now(),
            settings: Arc::new(settings),
        }
    }

    pub fn tls(&self) -> bool {
        self.settings.tls.is_some()
    }
}

/// Put into every request's extensions by the server: who is connected, and the connection's
/// slot, which a websocket keeps for as long as it lives.
#[derive(Clone)]
pub struct ConnectionInfo {
    pub peer: SocketAddr,
    /// The address the connection arrived on (for the `Host` rule).
    pub local: SocketAddr,
    pub permit: Arc<ConnectionPermit>,
}
