//! What relays say to each other through NATS: subjects, bucket keys, presence messages and
//! lease records. Pure: no I/O.

use serde::{Deserialize, Serialize};

/// The bucket of publisher leases: one key per channel, expiring `--nats-lease-ttl` after the
/// last renewal (the bucket's `max_age`; nats-server 2.9 has no per-key TTL).
pub const LEASES_BUCKET: &str = "kamen_leases";
/// The bucket of each channel's latest frame. Its subjects double as the channels' frame
/// subjects: one publish both reaches the relays subscribed to it and is stored for late joiners.
pub const LATEST_BUCKET: &str = "kamen_latest";
/// Header on every forwarded frame: which publisher sent it (a lease's id).
pub const PUBLISHER_HEADER: &str = "Kamen-Publisher";

/// A channel's key in both buckets and its token in subjects. Channel names are
/// `A-Z a-z 0-9 _ - .`; a `.` would split the subject (and `..` is not a valid subject), so it
/// becomes `=`, which no channel name contains: the mapping is one to one.
pub fn channel_key(channel: &str) -> String {
    channel.replace('.', "=")
}

/// The subject a channel's frames are published on (the latest bucket's subject for its key).
pub fn frames_subject(key: &str) -> String {
    format!("$KV.{LATEST_BUCKET}.{key}")
}

/// The subject of a channel's publisher coming and going.
pub fn presence_subject(key: &str) -> String {
    format!("kamen.presence.{key}")
}

/// A publisher of a channel took its lease (`back`) or released it (`gone`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Presence {
    pub event: PresenceEvent,
    /// The lease's id ([`LeaseRecord::publisher`]).
    pub publisher: String,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PresenceEvent {
    Back,
    Gone,
}

impl Presence {
    pub fn to_bytes(&self) -> bytes::Bytes {
        serde_json::to_vec(self)
            .expect("a presence message always serializes")
            .into()
    }

    pub fn parse(payload: &[u8]) -> Option<Presence> {
        serde_json::from_slice(payload)
            .ok()
            .filter(|p: &Presence| valid_id(&p.publisher))
    }
}

/// Who holds a channel: the value of its key in the lease bucket.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct LeaseRecord {
    /// The relay the publisher is connected to (its random id, fixed per process).
    pub relay: String,
    /// This publisher's id, `<relay>-<n>`: unique in the cluster.
    pub publisher: String,
    /// The publisher's `?session=`, for a tracker reconnecting through another relay.
    #[serde(default)]
    pub session: Option<String>,
    /// Whether a later publisher may replace it (`?takeover=1`).
    #[serde(default)]
    pub replaceable: bool,
}

impl LeaseRecord {
    pub fn to_bytes(&self) -> bytes::Bytes {
        serde_json::to_vec(self)
            .expect("a lease always serializes")
            .into()
    }

    pub fn parse(payload: &[u8]) -> Option<LeaseRecord> {
        serde_json::from_slice(payload).ok()
    }

    /// Whether a newcomer with `session` may take this lease over, as on one relay.
    pub fn yields_to(&self, session: Option<&str>, force: bool) -> bool {
        crate::channels::may_replace(self.replaceable, self.session.as_deref(), session, force)
    }
}

/// Ids are short and printable: they go into headers and logs.
pub fn valid_id(id: &str) -> bool {
    (1..=80).contains(&id.len()) && id.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-')
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_channel_name_is_one_subject_token_and_one_key() {
        let names = [
            "default",
            "cam-2.left_eye",
            ".",
            "..",
            "a..b",
            ".x.",
            "A_b-C",
        ];
        let keys: Vec<String> = names.iter().map(|n| channel_key(n)).collect();
        for (name, key) in names.iter().zip(&keys) {
            assert!(kamen_protocol::valid_channel_name(name));
            assert!(!key.contains('.') && !key.is_empty(), "{key}");
            // Valid as a key of the bucket (async-nats' rule) and as one subject token.
            assert!(
                key.bytes()
                    .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'-' | b'_' | b'=')),
                "{key}"
            );
        }
        let mut distinct = keys.clone();
        distinct.sort();
        distinct.dedup();
        assert_eq!(distinct.len(), keys.len(), "one to one");
        assert_eq!(frames_subject("a=b"), "$KV.kamen_latest.a=b");
        assert_eq!(presence_subject("a=b"), "kamen.presence.a=b");
    }

    #[test]
    fn presence_and_leases_round_trip_and_refuse_junk() {
        let back = Presence {
            event: PresenceEvent::Back,
            publisher: "0f3a-7".into(),
        };
        assert_eq!(
            back.to_bytes().as_ref(),
            br#"{"event":"back","publisher":"0f3a-7"}"#
        );
        assert_eq!(Presence::parse(&back.to_bytes()), Some(back));
        for junk in [
            &br#"{"event":"back"}"#[..],
            br#"{"event":"left","publisher":"a"}"#,
            br#"{"event":"gone","publisher":"a b"}"#,
            br#"{"event":"gone","publisher":"a","x":1}"#,
            b"\xff",
        ] {
            assert_eq!(Presence::parse(junk), None, "{junk:?}");
        }
        let lease = LeaseRecord {
            relay: "r1".into(),
            publisher: "r1-1".into(),
            session: Some("s1".into()),
            replaceable: false,
        };
        assert_eq!(LeaseRecord::parse(&lease.to_bytes()), Some(lease.clone()));
        assert!(lease.yields_to(Some("s1"), false));
        assert!(!lease.yields_to(Some("s2"), false));
        assert!(!lease.yields_to(None, false));
        assert!(lease.yields_to(None, true));
        let open = LeaseRecord {
            replaceable: true,
            session: None,
            ..lease
        };
        assert!(open.yields_to(None, false));
    }
}
