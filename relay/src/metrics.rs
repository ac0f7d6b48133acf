//! Prometheus metrics (`GET /metrics`, OpenMetrics text).

use kamen_protocol::ProtocolError;
use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::info::Info;
use prometheus_client::registry::Registry;

/// Who is on the other end of a websocket.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Role {
    Publisher,
    Subscriber,
    /// A client of `--legacy` mode (publishes and subscribes at once).
    Legacy,
}

impl Role {
    fn label(self) -> &'static str {
        match self {
            Role::Publisher => "publisher",
            Role::Subscriber => "subscriber",
            Role::Legacy => "legacy",
        }
    }
}

#[derive(Debug, Clone, PartialEq, Eq, Hash, EncodeLabelSet)]
struct RoleLabel {
    role: &'static str,
}

#[derive(Debug, Clone, PartialEq, Eq, Hash, EncodeLabelSet)]
struct ReasonLabel {
    reason: &'static str,
}

#[derive(Debug, Clone, PartialEq, Eq, Hash, EncodeLabelSet)]
struct ChannelLabel {
    channel: String,
}

pub struct Metrics {
    registry: Registry,
    connections: Family<RoleLabel, Gauge>,
    accepted: Family<RoleLabel, Counter>,
    messages_in: Family<RoleLabel, Counter>,
    messages_out: Family<RoleLabel, Counter>,
    dropped: Family<ReasonLabel, Counter>,
    rejected: Family<ReasonLabel, Counter>,
    closed: Family<ReasonLabel, Counter>,
    channel_publisher: Family<ChannelLabel, Gauge>,
    channel_subscribers: Family<ChannelLabel, Gauge>,
    /// Only with `--nats`.
    pub nats: Option<NatsMetrics>,
}

/// The cluster's own series (`kamen_relay_nats_*`).
#[derive(Clone, Default)]
pub struct NatsMetrics {
    pub connected: Gauge,
    pub disconnects: Counter,
    pub forwarded: Counter,
    pub received: Counter,
    dropped: Family<ReasonLabel, Counter>,
    rejected: Family<ReasonLabel, Counter>,
    pub leases_lost: Counter,
}

/// Frames not forwarded to NATS or not delivered from it.
const NATS_DROPPED: [&str; 4] = [
    // Not forwarded: NATS was unreachable, or the forwarder fell behind.
    "disconnected",
    "queue_full",
    // Not delivered: a replaced publisher's, or while a publisher is connected here.
    "stale_publisher",
    "local_publisher",
];
/// What arrives from NATS is checked again; besides the protocol's reasons:
const NATS_REJECTED: [&str; 3] = ["utf8", "no_publisher", "presence"];

impl NatsMetrics {
    fn register(&self, registry: &mut Registry) {
        registry.register(
            "nats_connected",
            "1 while the relay is connected to NATS",
            self.connected.clone(),
        );
        registry.register(
            "nats_disconnects",
            "Times the connection to NATS was lost",
            self.disconnects.clone(),
        );
        registry.register(
            "nats_forwarded",
            "Frames of publishers here published to NATS",
            self.forwarded.clone(),
        );
        registry.register(
            "nats_received",
            "Frames of publishers on other relays handed to subscribers here",
            self.received.clone(),
        );
        registry.register(
            "nats_dropped",
            "Frames not forwarded to NATS (disconnected, queue_full) or not delivered from it \
             (stale_publisher, local_publisher)",
            self.dropped.clone(),
        );
        registry.register(
            "nats_rejected",
            "Messages from NATS that failed validation, by reason",
            self.rejected.clone(),
        );
        registry.register(
            "leases_lost",
            "Publishers closed because another relay's publisher holds their channel's lease",
            self.leases_lost.clone(),
        );
        for reason in NATS_DROPPED {
            self.dropped.get_or_create_owned(&ReasonLabel { reason });
        }
        for reason in ProtocolError::REASONS.into_iter().chain(NATS_REJECTED) {
            self.rejected.get_or_create_owned(&ReasonLabel { reason });
        }
    }

    pub fn dropped(&self, reason: &'static str) {
        debug_assert!(NATS_DROPPED.contains(&reason), "unlisted reason {reason}");
        self.dropped.get_or_create(&ReasonLabel { reason }).inc();
    }

    pub fn rejected(&self, reason: &'static str) {
        self.rejected.get_or_create(&ReasonLabel { reason }).inc();
    }
}

/// The `reason` labels of `kamen_relay_rejected`, with [`ProtocolError::REASONS`]: listed so that
/// each series exists (at 0) from the start, as dashboards and alerts expect.
const REJECTED: [&str; 12] = [
    // Refused before or at the websocket handshake (or any HTTP request, for `host`).
    "connection_limit",
    "host",
    "handshake_timeout",
    "tls",
    "origin",
    "bad_channel",
    "unauthorized",
    "subscriber_unauthorized",
    "publisher_busy",
    "bad_session",
    // A publisher's message the websocket layer refuses (the protocol's reasons come after).
    "binary",
    "utf8",
];

fn rejected_reasons() -> impl Iterator<Item = &'static str> {
    REJECTED.into_iter().chain(ProtocolError::REASONS)
}
const DROPPED: [&str; 2] = ["rate_limit", "lagged"];
const CLOSED: [&str; 3] = ["idle_timeout", "slow_subscriber", "taken_over"];
const ROLES: [Role; 3] = [Role::Publisher, Role::Subscriber, Role::Legacy];

/// Counts a websocket in `kamen_relay_connections` while it lives.
pub struct ConnectionGauge(Gauge);

impl Drop for ConnectionGauge {
    fn drop(&mut self) {
        self.0.dec();
    }
}

impl Default for Metrics {
    fn default() -> Self {
        Metrics::new(false)
    }
}

impl Metrics {
    /// The registry, with the `kamen_relay_nats_*` series when `cluster`.
    pub fn new(cluster: bool) -> Self {
        let mut registry = Registry::with_prefix("kamen_relay");
        let m = Metrics {
            connections: Family::default(),
            accepted: Family::default(),
            messages_in: Family::default(),
            messages_out: Family::default(),
            dropped: Family::default(),
            rejected: Family::default(),
            closed: Family::default(),
            channel_publisher: Family::default(),
            channel_subscribers: Family::default(),
            nats: cluster.then(NatsMetrics::default),
            registry: Registry::default(),
        };
        registry.register(
            "build",
            "Version of this relay",
            Info::new(vec![("version", env!("CARGO_PKG_VERSION"))]),
        );
        registry.register(
            "connections",
            "Open websockets by role",
            m.connections.clone(),
        );
        registry.register(
            "connections_accepted",
            "Websockets accepted since start, by role",
            m.accepted.clone(),
        );
        registry.register(
            "messages_in",
            "Messages accepted from publishers (and legacy clients)",
            m.messages_in.clone(),
        );
        registry.register(
            "messages_out",
            "Messages sent to subscribers (and legacy clients)",
            m.messages_out.clone(),
        );
        registry.register(
            "dropped",
            "Messages not delivered: rate_limit (publisher over its cap), \
             lagged (a subscriber too slow for its queue)",
            m.dropped.clone(),
        );
        registry.register(
            "rejected",
            "Connections refused and publishers closed for a bad message, by reason",
            m.rejected.clone(),
        );
        registry.register(
            "closed",
            "Websockets the relay closed for lack of activity or progress, by reason",
            m.closed.clone(),
        );
        registry.register(
            "channel_publisher",
            "1 while the channel has a publisher",
            m.channel_publisher.clone(),
        );
        registry.register(
            "channel_subscribers",
            "Subscribers of the channel",
            m.channel_subscribers.clone(),
        );
        for role in ROLES {
            let label = RoleLabel { role: role.label() };
            m.connections.get_or_create_owned(&label);
            m.accepted.get_or_create_owned(&label);
            if role != Role::Subscriber {
                m.messages_in.get_or_create_owned(&label);
            }
            if role != Role::Publisher {
                m.messages_out.get_or_create_owned(&label);
            }
        }
        let reasons = [
            (&m.rejected, rejected_reasons().collect::<Vec<_>>()),
            (&m.dropped, DROPPED.to_vec()),
            (&m.closed, CLOSED.to_vec()),
        ];
        for (family, reasons) in reasons {
            for reason in reasons {
                family.get_or_create_owned(&ReasonLabel { reason });
            }
        }
        if let Some(nats) = &m.nats {
            nats.register(&mut registry);
        }
        Metrics { registry, ..m }
    }
}

impl Metrics {
    /// Messages accepted from websockets of this role (a handle to count with, per message).
    pub fn messages_in(&self, role: Role) -> Counter {
        debug_assert!(role != Role::Subscriber);
        self.messages_in
            .get_or_create_owned(&RoleLabel { role: role.label() })
    }

    /// Messages sent to websockets of this role.
    pub fn messages_out(&self, role: Role) -> Counter {
        debug_assert!(role != Role::Publisher);
        self.messages_out
            .get_or_create_owned(&RoleLabel { role: role.label() })
    }

    /// Open websockets of this role.
    pub fn open(&self, role: Role) -> i64 {
        self.connections
            .get_or_create(&RoleLabel { role: role.label() })
            .get()
    }

    /// Counts a websocket of this role as accepted and open until the gauge is dropped.
    pub fn connected(&self, role: Role) -> ConnectionGauge {
        let label = RoleLabel { role: role.label() };
        self.accepted.get_or_create(&label).inc();
        let gauge = self.connections.get_or_create_owned(&label);
        gauge.inc();
        ConnectionGauge(gauge)
    }

    pub fn rejected(&self, reason: &'static str) {
        debug_assert!(
            rejected_reasons().any(|r| r == reason),
            "unlisted reason {reason}"
        );
        self.rejected.get_or_create(&ReasonLabel { reason }).inc();
    }

    pub fn dropped(&self, reason: &'static str, n: u64) {
        debug_assert!(DROPPED.contains(&reason), "unlisted reason {reason}");
        self.dropped
            .get_or_create(&ReasonLabel { reason })
            .inc_by(n);
    }

    pub fn closed(&self, reason: &'static str) {
        debug_assert!(CLOSED.contains(&reason), "unlisted reason {reason}");
        self.closed.get_or_create(&ReasonLabel { reason }).inc();
    }

    pub fn set_channel(&self, channel: &str, publisher: bool, subscribers: usize) {
        let label = ChannelLabel {
            channel: channel.to_owned(),
        };
        self.channel_publisher
            .get_or_create(&label)
            .set(i64::from(publisher));
        self.channel_subscribers
            .get_or_create(&label)
            .set(subscribers as i64);
    }

    /// Forgets a channel that no longer exists, so names do not accumulate.
    pub fn remove_channel(&self, channel: &str) {
        let label = ChannelLabel {
            channel: channel.to_owned(),
        };
        self.channel_publisher.remove(&label);
        self.channel_subscribers.remove(&label);
    }

    pub fn encode(&self) -> String {
        let mut text = String::new();
        prometheus_client::encoding::text::encode(&mut text, &self.registry)
            .expect("writing to a String cannot fail");
        text
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_reason_series_exists_from_the_start() {
        let text = Metrics::default().encode();
        for reason in rejected_reasons() {
            let series = format!("kamen_relay_rejected_total{{reason=\"{reason}\"}} 0");
            assert!(text.contains(&series), "{series}");
        }
        assert!(text.contains("kamen_relay_rejected_total{reason=\"duplicate_key\"} 0"));
        assert!(!text.contains("nats"), "no cluster series on a relay alone");
        let text = Metrics::new(true).encode();
        for series in [
            "kamen_relay_nats_connected 0",
            "kamen_relay_nats_dropped_total{reason=\"queue_full\"} 0",
            "kamen_relay_nats_rejected_total{reason=\"reserved_type\"} 0",
            "kamen_relay_nats_rejected_total{reason=\"presence\"} 0",
            "kamen_relay_leases_lost_total 0",
        ] {
            assert!(text.contains(series), "{series}\n{text}");
        }
    }
}
