//! Which browser pages may open websockets here.
//!
//! A request without `Origin` comes from a program (the tracker, OBS plugins, tests): allowed.
//! A browser's request is allowed when its origin was listed with `--allow-origin`, or when it is
//! the page this relay served itself (origin = `Host`) *and* that host is an IP address or
//! `localhost`. The second condition defeats DNS rebinding: a hostile site whose name was made to
//! resolve to 127.0.0.1 sends its own name as both origin and host, and must not read the face.

use std::net::IpAddr;

use anyhow::{Context, bail};
use axum::http::{HeaderMap, Uri, header, uri::Authority};

use crate::host::{AllowedHost, parse_allowed_host};

/// A web origin: scheme, host and port (defaults made explicit), compared case-insensitively.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Origin {
    secure: bool,
    host: String,
    port: u16,
}

pub fn parse_origin(text: &str) -> anyhow::Result<Origin> {
    let uri: Uri = text.trim_end_matches('/').parse().context("not a URI")?;
    let secure = match uri.scheme_str() {
        Some(s) if s.eq_ignore_ascii_case("https") => true,
        Some(s) if s.eq_ignore_ascii_case("http") => false,
        _ => bail!("scheme must be http or https"),
    };
    let authority = uri.authority().context("no host")?;
    if uri.path_and_query().is_some_and(|p| p.as_str() != "/") {
        bail!("an origin has no path");
    }
    Ok(origin_of(authority, secure))
}

impl Origin {
    pub fn host(&self) -> &str {
        &self.host
    }
}

fn origin_of(authority: &Authority, secure: bool) -> Origin {
    Origin {
        secure,
        host: authority.host().to_ascii_lowercase(),
        port: authority
            .port_u16()
            .unwrap_or(if secure { 443 } else { 80 }),
    }
}

/// Whether a websocket request with these headers may be accepted. `trusted` hosts (from
/// `--allow-host`) count as local names: the operator vouches that they are this relay.
pub fn allowed(
    headers: &HeaderMap,
    tls: bool,
    allow_list: &[Origin],
    trusted: &[AllowedHost],
) -> bool {
    let Some(origin) = headers.get(header::ORIGIN) else {
        return true;
    };
    let Some(origin) = origin.to_str().ok().and_then(|o| parse_origin(o).ok()) else {
        return false;
    };
    if allow_list.contains(&origin) {
        return true;
    }
    let Some(host) = headers
        .get(header::HOST)
        .and_then(|h| h.to_str().ok())
        .and_then(|h| h.parse::<Authority>().ok())
    else {
        return false;
    };
    origin == origin_of(&host, tls)
        && (is_local_name(&origin.host)
            || parse_allowed_host(&origin.host).is_ok_and(|h| trusted.contains(&h)))
}

/// An IP literal (bracketed for IPv6) or `localhost`: names no DNS answer can point elsewhere.
fn is_local_name(host: &str) -> bool {
    let bare = host.trim_start_matches('[').trim_end_matches(']');
    bare.parse::<IpAddr>().is_ok() || host == "localhost" || host.ends_with(".localhost")
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::http::HeaderValue;

    fn headers(origin: Option<&str>, host: &str) -> HeaderMap {
        let mut h = HeaderMap::new();
        if let Some(o) = origin {
            h.insert(header::ORIGIN, HeaderValue::from_str(o).unwrap());
        }
        h.insert(header::HOST, HeaderValue::from_str(host).unwrap());
        h
    }

    #[test]
    fn programs_without_origin_are_allowed() {
        assert!(allowed(&headers(None, "evil.example"), false, &[], &[]));
    }

    #[test]
    fn same_origin_on_ip_or_localhost_is_allowed() {
        for (origin, host) in [
            ("http://127.0.0.1:8765", "127.0.0.1:8765"),
            ("http://LOCALHOST:8765", "localhost:8765"),
            ("http://[::1]:8765", "[::1]:8765"),
            ("http://192.168.1.20", "192.168.1.20:80"),
        ] {
            assert!(
                allowed(&headers(Some(origin), host), false, &[], &[]),
                "{origin}"
            );
        }
        assert!(allowed(
            &headers(Some("https://127.0.0.1"), "127.0.0.1"),
            true,
            &[],
            &[]
        ));
    }

    #[test]
    fn other_origins_and_rebound_names_are_refused() {
        for (origin, host) in [
            ("http://evil.example", "127.0.0.1:8765"),
            ("http://127.0.0.1:9999", "127.0.0.1:8765"),
            ("https://127.0.0.1:8765", "127.0.0.1:8765"),
            // DNS rebinding: the attacker's name is both the origin and the Host header.
            ("http://evil.example:8765", "evil.example:8765"),
            ("null", "127.0.0.1:8765"),
        ] {
            assert!(
                !allowed(&headers(Some(origin), host), false, &[], &[]),
                "{origin}"
            );
        }
    }

    #[test]
    fn listed_origins_are_allowed() {
        let list = [parse_origin("http://Studio.local:8080/").unwrap()];
        assert!(allowed(
            &headers(Some("http://studio.local:8080"), "127.0.0.1:8765"),
            false,
            &list,
            &[]
        ));
        assert!(!allowed(
            &headers(Some("http://studio.local:8081"), "127.0.0.1:8765"),
            false,
            &list,
            &[]
        ));
        assert!(parse_origin("ftp://x").is_err());
        assert!(parse_origin("http://x/path").is_err());
    }
}
