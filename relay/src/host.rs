//! Which `Host` a request may name: the defence against DNS rebinding for every route.
//!
//! A hostile web page can make its own name resolve to 127.0.0.1 (or to this machine's LAN
//! address); the browser then sends it requests with `Host: evil.example` and lets the page read
//! the answers, as they are "same-origin". So a request is served only when it names this relay
//! by an address or name that no DNS answer can point elsewhere, or one the operator listed:
//! - loopback addresses, `localhost` and `*.localhost`;
//! - the address the request arrived on, and the one the relay is bound to;
//! - the names given with `--allow-host`, and the hosts of `--allow-origin`.
//!
//! Anything else gets 421 (Misdirected Request), logged once per name and counted.

use std::collections::HashSet;
use std::net::IpAddr;
use std::sync::Mutex;

use anyhow::bail;
use axum::http::{HeaderMap, Uri, header, uri::Authority};

/// How many distinct refused names are logged (the rest only counted), so that a page trying
/// names in a loop cannot flood the log.
const LOGGED_NAMES: usize = 64;

/// A name a request may use besides the built-in ones.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum AllowedHost {
    Ip(IpAddr),
    Name(String),
}

/// Parses an `--allow-host` value: a host name or an IP address, without scheme or port.
pub fn parse_allowed_host(text: &str) -> anyhow::Result<AllowedHost> {
    let bare = text.trim_start_matches('[').trim_end_matches(']');
    if let Ok(ip) = bare.parse::<IpAddr>() {
        return Ok(AllowedHost::Ip(ip.to_canonical()));
    }
    let name = normalize_name(text);
    let label_ok = |label: &str| {
        !label.is_empty()
            && label.len() <= 63
            && label
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'-' | b'_'))
    };
    if name.len() > 253 || !name.split('.').all(label_ok) {
        bail!("not a host name like studio.local or an IP address (no scheme, no port)");
    }
    Ok(AllowedHost::Name(name))
}

/// Host names compare case-insensitively and with or without the final root dot.
fn normalize_name(name: &str) -> String {
    name.strip_suffix('.').unwrap_or(name).to_ascii_lowercase()
}

/// The rule, and the names already logged.
#[derive(Debug)]
pub struct HostGuard {
    bind: IpAddr,
    allowed: Vec<AllowedHost>,
    logged: Mutex<HashSet<String>>,
}

/// What to do with a request.
#[derive(Debug, PartialEq, Eq)]
pub enum Verdict {
    Serve,
    /// Refuse; `log` is true the first time this name is seen.
    Refuse {
        host: String,
        log: bool,
    },
}

impl HostGuard {
    pub fn new(bind: IpAddr, allowed: Vec<AllowedHost>) -> Self {
        HostGuard {
            bind: bind.to_canonical(),
            allowed,
            logged: Mutex::default(),
        }
    }

    /// Whether a request with this URI and these headers, received on the local address
    /// `local`, may be served. The authority of an absolute URI wins over `Host`, as in HTTP.
    pub fn check(&self, uri: &Uri, headers: &HeaderMap, local: IpAddr) -> Verdict {
        let named = uri.authority().cloned().or_else(|| {
            headers
                .get(header::HOST)
                .and_then(|h| h.to_str().ok())
                .and_then(|h| h.parse::<Authority>().ok())
        });
        let Some(authority) = named else {
            return self.refuse("(none)");
        };
        if self.allows(authority.host(), local) {
            Verdict::Serve
        } else {
            self.refuse(authority.host())
        }
    }

    fn allows(&self, host: &str, local: IpAddr) -> bool {
        let bare = host.trim_start_matches('[').trim_end_matches(']');
        if let Ok(ip) = bare.parse::<IpAddr>() {
            let ip = ip.to_canonical();
            return ip.is_loopback()
                || ip == local.to_canonical()
                || ip == self.bind
                || self.allowed.contains(&AllowedHost::Ip(ip));
        }
        let name = normalize_name(host);
        name == "localhost"
            || name.ends_with(".localhost")
            || self.allowed.contains(&AllowedHost::Name(name))
    }

    fn refuse(&self, host: &str) -> Verdict {
        let mut logged = self.logged.lock().expect("host log lock");
        let log = logged.len() < LOGGED_NAMES && logged.insert(host.to_owned());
        Verdict::Refuse {
            host: host.to_owned(),
            log,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::http::HeaderValue;

    fn verdict(guard: &HostGuard, host: Option<&str>, local: &str) -> bool {
        let mut headers = HeaderMap::new();
        if let Some(h) = host {
            headers.insert(header::HOST, HeaderValue::from_str(h).unwrap());
        }
        let uri = Uri::from_static("/api/avatars");
        guard.check(&uri, &headers, local.parse().unwrap()) == Verdict::Serve
    }

    #[test]
    fn loopback_local_and_bound_addresses_are_served() {
        let guard = HostGuard::new("0.0.0.0".parse().unwrap(), vec![]);
        for host in [
            "127.0.0.1:8765",
            "127.9.9.9",
            "[::1]:8765",
            "localhost:8765",
            "LOCALHOST",
            "localhost.",
            "app.localhost:1",
            "192.168.1.20:8765",
        ] {
            assert!(verdict(&guard, Some(host), "192.168.1.20"), "{host}");
        }
        // An IPv4 client on a relay bound to `::` arrives on a mapped address.
        assert!(verdict(&guard, Some("192.168.1.20"), "::ffff:192.168.1.20"));
        let bound = HostGuard::new("10.0.0.5".parse().unwrap(), vec![]);
        assert!(verdict(&bound, Some("10.0.0.5:80"), "127.0.0.1"));
    }

    #[test]
    fn other_names_and_addresses_are_refused() {
        let guard = HostGuard::new("0.0.0.0".parse().unwrap(), vec![]);
        for host in [
            Some("evil.example:8765"),
            Some("evil.example"),
            Some("localhost.evil.example"),
            Some("192.168.1.21:8765"),
            Some("studio.local"),
            None,
        ] {
            assert!(!verdict(&guard, host, "192.168.1.20"), "{host:?}");
        }
        // The absolute form of the request line wins over a harmless Host header.
        let mut headers = HeaderMap::new();
        headers.insert(header::HOST, HeaderValue::from_static("127.0.0.1"));
        let uri: Uri = "http://evil.example/api/avatars".parse().unwrap();
        let local = "127.0.0.1".parse().unwrap();
        assert!(matches!(
            guard.check(&uri, &headers, local),
            Verdict::Refuse { host, .. } if host == "evil.example"
        ));
    }

    #[test]
    fn listed_names_are_served_and_refusals_logged_once() {
        let allowed = [
            "Studio.Local",
            "kamen.example.org.",
            "192.168.1.99",
            "[fd00::1]",
        ]
        .map(|h| parse_allowed_host(h).unwrap())
        .to_vec();
        let guard = HostGuard::new("127.0.0.1".parse().unwrap(), allowed);
        for host in [
            "studio.local:8765",
            "STUDIO.LOCAL",
            "kamen.example.org",
            "192.168.1.99",
            "[fd00::1]:8765",
        ] {
            assert!(verdict(&guard, Some(host), "127.0.0.1"), "{host}");
        }
        let refuse = |host: &str| {
            let mut headers = HeaderMap::new();
            headers.insert(header::HOST, HeaderValue::from_str(host).unwrap());
            guard.check(
                &Uri::from_static("/"),
                &headers,
                "127.0.0.1".parse().unwrap(),
            )
        };
        let first = refuse("other.local");
        assert_eq!(
            first,
            Verdict::Refuse {
                host: "other.local".into(),
                log: true
            }
        );
        assert!(matches!(
            refuse("other.local"),
            Verdict::Refuse { log: false, .. }
        ));
        for bad in ["http://x", "x:80", "a b", "", "a..b", "a/b"] {
            assert!(parse_allowed_host(bad).is_err(), "{bad}");
        }
    }
}
