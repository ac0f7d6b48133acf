//! Command line and the settings the server runs with.

use std::net::IpAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, bail};
use clap::Parser;

use crate::host::{AllowedHost, parse_allowed_host};
use crate::origin::{Origin, parse_origin};

/// The repository root (this crate's parent), for the demo's default paths.
fn repo_root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the relay crate is inside the repository")
}

#[derive(Debug, Clone, Parser)]
#[command(
    name = "kamen-relay",
    version,
    about = "Relays one tracker's face frames to many animators, and serves the animator page.",
    after_help = "Endpoints: GET / (animator), /api/avatars, /avatars/*, /configs/*, /api/backgrounds, \
    /backgrounds/*, /healthz, \
                  /metrics, /ws/pub/{channel} (token), /ws/sub/{channel}."
)]
pub struct Args {
    /// Address to listen on; 0.0.0.0 or :: to accept devices on the LAN.
    #[arg(long, default_value = "127.0.0.1")]
    pub bind: IpAddr,
    /// TCP port (0 picks a free one).
    #[arg(long, default_value_t = 8765)]
    pub port: u16,
    /// The animator's files [default: <repo>/animator-web/dist].
    #[arg(long, value_name = "DIR")]
    pub web_root: Option<PathBuf>,
    /// Directory of .glb/.gltf/.vrm avatars, served under /avatars/ (repeatable)
    /// [default: <repo>/assets/avatars].
    #[arg(long = "avatars", value_name = "DIR")]
    pub avatars: Vec<PathBuf>,
    /// Directory of avatar configs, served under /configs/ [default: <repo>/configs].
    #[arg(long, value_name = "DIR")]
    pub configs: Option<PathBuf>,
    /// Directory of background images (.png), served under /backgrounds/ and listed by
    /// /api/backgrounds [default: <repo>/assets/backgrounds].
    #[arg(long, value_name = "DIR")]
    pub backgrounds: Option<PathBuf>,
    /// Token publishers must present [default: a random one, printed at start].
    #[arg(long, env = "KAMEN_TOKEN", hide_env_values = true, value_name = "T")]
    pub token: Option<String>,
    /// Read the publish token from this file (first line); wins over --token and KAMEN_TOKEN.
    #[arg(long, value_name = "FILE")]
    pub token_file: Option<PathBuf>,
    /// Token subscribers from other machines must present (loopback needs none).
    #[arg(
        long,
        env = "KAMEN_SUBSCRIBER_TOKEN",
        hide_env_values = true,
        value_name = "T"
    )]
    pub subscriber_token: Option<String>,
    /// Extra browser origin allowed to open websockets, e.g. http://studio.local:8080 (repeatable).
    #[arg(long = "allow-origin", value_name = "ORIGIN")]
    pub allow_origins: Vec<String>,
    /// Another name requests may address this relay by (the `Host` header), e.g. studio.local or
    /// a reverse proxy's public name (repeatable). Loopback, this machine's address the request
    /// came in on and the hosts of --allow-origin need none.
    #[arg(long = "allow-host", value_name = "NAME")]
    pub allow_hosts: Vec<String>,
    /// PEM certificate chain: serve https:// and wss:// (with --tls-key).
    #[arg(long, value_name = "FILE", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// PEM private key for --tls-cert.
    #[arg(long, value_name = "FILE", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// Also accept the thesis's websocket on `/`: every message from anyone to everyone, unchecked.
    #[arg(long)]
    pub legacy: bool,
    /// Let a new publisher (with the token) replace a channel's current one on every channel; without
    /// it only a publisher that connected with `?takeover=1` can be replaced.
    #[arg(long)]
    pub allow_takeover: bool,
    /// Most simultaneous TCP connections.
    #[arg(long, default_value_t = 4096, value_name = "N")]
    pub max_connections: usize,
    /// Most simultaneous connections from one non-loopback address.
    #[arg(long, default_value_t = 64, value_name = "N")]
    pub max_connections_per_ip: usize,
    /// Frames a subscriber may fall behind before older ones are dropped (latest wins).
    #[arg(long, default_value_t = 16, value_name = "N", value_parser = clap::value_parser!(u32).range(1..=1024))]
    pub subscriber_queue: u32,
    /// Most messages per second one publisher may send; the excess is dropped (burst: a quarter second).
    #[arg(long, default_value_t = 240, value_name = "N", value_parser = clap::value_parser!(u32).range(1..))]
    pub max_publish_rate: u32,
    /// Time allowed for the TLS handshake and each HTTP request's headers.
    #[arg(long, default_value = "10s", value_parser = humantime::parse_duration, value_name = "DURATION")]
    pub handshake_timeout: Duration,
    /// Interval of websocket pings.
    #[arg(long, default_value = "15s", value_parser = humantime::parse_duration, value_name = "DURATION")]
    pub ping_interval: Duration,
    /// A websocket from which nothing (not even a pong) arrives for this long is closed.
    #[arg(long, default_value = "45s", value_parser = humantime::parse_duration, value_name = "DURATION")]
    pub idle_timeout: Duration,
    /// A subscriber that accepts no data for this long (its socket stays full) is closed.
    #[arg(long, default_value = "5s", value_parser = humantime::parse_duration, value_name = "DURATION")]
    pub slow_subscriber_timeout: Duration,
    #[command(flatten)]
    pub nats: NatsArgs,
}

/// Joining other relays through NATS (see the README's deployment section).
#[derive(Debug, Clone, clap::Args)]
pub struct NatsArgs {
    /// Join a cluster of relays through these NATS servers (nats:// or tls://, comma-separated);
    /// without it the relay runs alone.
    #[arg(
        long = "nats",
        env = "KAMEN_NATS",
        value_delimiter = ',',
        value_name = "URL[,URL…]"
    )]
    pub nats_urls: Vec<String>,
    /// NATS credentials file (JWT and NKey seed, as `nsc` writes it).
    #[arg(long = "nats-creds", value_name = "FILE", requires = "nats_urls")]
    pub nats_creds: Option<PathBuf>,
    /// NATS token (a server started with --auth).
    #[arg(
        long = "nats-token",
        env = "KAMEN_NATS_TOKEN",
        hide_env_values = true,
        value_name = "T",
        requires = "nats_urls"
    )]
    pub nats_token: Option<String>,
    /// Also trust the CA certificate(s) in this PEM file for tls:// servers.
    #[arg(long = "nats-ca", value_name = "FILE", requires = "nats_urls")]
    pub nats_ca: Option<PathBuf>,
    /// Client certificate (PEM) for servers that verify clients (with --nats-key).
    #[arg(long = "nats-cert", value_name = "FILE", requires_all = ["nats_urls", "nats_key"])]
    pub nats_cert: Option<PathBuf>,
    /// Private key (PEM) of --nats-cert.
    #[arg(long = "nats-key", value_name = "FILE", requires = "nats_cert")]
    pub nats_key: Option<PathBuf>,
    /// Start even when NATS cannot be reached (serve alone, join once it can).
    #[arg(long = "nats-optional", requires = "nats_urls")]
    pub nats_optional: bool,
    /// How long a publisher's lease outlives its relay: a killed relay's channels are free
    /// after this. Every relay of a cluster uses the value of whichever created the bucket.
    #[arg(long = "nats-lease-ttl", default_value = "10s", value_parser = humantime::parse_duration, value_name = "DURATION")]
    pub nats_lease_ttl: Duration,
    /// Copies of the lease and latest-frame buckets in a NATS cluster (when creating them).
    #[arg(long = "nats-replicas", default_value_t = 1, value_name = "N", value_parser = clap::value_parser!(u8).range(1..=5))]
    pub nats_replicas: u8,
}

/// Everything the server needs, resolved and checked (files read, defaults filled in).
#[derive(Debug, Clone)]
pub struct Settings {
    pub bind: IpAddr,
    pub port: u16,
    pub web_root: PathBuf,
    pub avatar_dirs: Vec<PathBuf>,
    pub configs_dir: PathBuf,
    pub backgrounds_dir: PathBuf,
    pub publish_token: String,
    /// True when the publish token was generated (so the banner shows it).
    pub publish_token_generated: bool,
    pub subscriber_token: Option<String>,
    pub allow_origins: Vec<Origin>,
    /// `--allow-host` names and the hosts of `--allow-origin`.
    pub allow_hosts: Vec<AllowedHost>,
    pub tls: Option<TlsFiles>,
    pub legacy: bool,
    pub allow_takeover: bool,
    pub limits: Limits,
    /// `--nats`: the cluster to join.
    pub nats: Option<NatsSettings>,
}

#[derive(Debug, Clone)]
pub struct NatsSettings {
    pub urls: Vec<String>,
    pub creds: Option<PathBuf>,
    pub token: Option<String>,
    /// `nats://user:password@host` (async-nats reads no credentials from URLs itself).
    pub user_password: Option<(String, String)>,
    pub ca: Option<PathBuf>,
    pub client_cert: Option<(PathBuf, PathBuf)>,
    pub optional: bool,
    pub lease_ttl: Duration,
    pub replicas: u8,
}

#[derive(Debug, Clone)]
pub struct TlsFiles {
    pub cert: PathBuf,
    pub key: PathBuf,
}

#[derive(Debug, Clone)]
pub struct Limits {
    pub max_connections: usize,
    pub max_connections_per_ip: usize,
    pub subscriber_queue: usize,
    pub max_publish_rate: u32,
    pub handshake_timeout: Duration,
    pub ping_interval: Duration,
    pub idle_timeout: Duration,
    pub slow_subscriber_timeout: Duration,
}

impl Args {
    /// Fills in defaults and reads the token file.
    pub fn resolve(self) -> anyhow::Result<Settings> {
        let (publish_token, publish_token_generated) = match (self.token, self.token_file) {
            (_, Some(file)) => (read_token_file(&file)?, false),
            (Some(token), None) => (non_empty(token, "--token")?, false),
            (None, None) => (random_token()?, true),
        };
        let subscriber_token = self
            .subscriber_token
            .map(|t| non_empty(t, "--subscriber-token"))
            .transpose()?;
        let allow_origins: Vec<Origin> = self
            .allow_origins
            .iter()
            .map(|o| {
                parse_origin(o).with_context(|| {
                    format!("--allow-origin {o:?} is not an origin like http://host:port")
                })
            })
            .collect::<anyhow::Result<_>>()?;
        let mut allow_hosts = self
            .allow_hosts
            .iter()
            .map(|h| parse_allowed_host(h).with_context(|| format!("--allow-host {h:?}")))
            .collect::<anyhow::Result<Vec<_>>>()?;
        for origin in &allow_origins {
            let host = parse_allowed_host(origin.host())
                .with_context(|| format!("--allow-origin host {:?}", origin.host()))?;
            if !allow_hosts.contains(&host) {
                allow_hosts.push(host);
            }
        }
        let repo = repo_root();
        let avatar_dirs = if self.avatars.is_empty() {
            vec![repo.join("assets/avatars")]
        } else {
            self.avatars
        };
        // A zero interval would panic in tokio, zero timeouts would close everything at once.
        for (flag, duration) in [
            ("--handshake-timeout", self.handshake_timeout),
            ("--ping-interval", self.ping_interval),
            ("--slow-subscriber-timeout", self.slow_subscriber_timeout),
        ] {
            if duration.is_zero() {
                bail!("{flag} must be longer than 0");
            }
        }
        if self.idle_timeout <= self.ping_interval {
            bail!("--idle-timeout must be longer than --ping-interval");
        }
        let nats = self.nats.resolve()?;
        Ok(Settings {
            bind: self.bind,
            port: self.port,
            web_root: self
                .web_root
                .unwrap_or_else(|| repo.join("animator-web/dist")),
            avatar_dirs,
            configs_dir: self.configs.unwrap_or_else(|| repo.join("configs")),
            backgrounds_dir: self
                .backgrounds
                .unwrap_or_else(|| repo.join("assets/backgrounds")),
            publish_token,
            publish_token_generated,
            subscriber_token,
            allow_origins,
            allow_hosts,
            tls: self
                .tls_cert
                .zip(self.tls_key)
                .map(|(cert, key)| TlsFiles { cert, key }),
            legacy: self.legacy,
            allow_takeover: self.allow_takeover,
            limits: Limits {
                max_connections: self.max_connections,
                max_connections_per_ip: self.max_connections_per_ip,
                subscriber_queue: self.subscriber_queue as usize,
                max_publish_rate: self.max_publish_rate,
                handshake_timeout: self.handshake_timeout,
                ping_interval: self.ping_interval,
                idle_timeout: self.idle_timeout,
                slow_subscriber_timeout: self.slow_subscriber_timeout,
            },
            nats,
        })
    }
}

impl NatsArgs {
    fn resolve(self) -> anyhow::Result<Option<NatsSettings>> {
        let urls: Vec<String> = self
            .nats_urls
            .iter()
            .map(|u| u.trim().to_owned())
            .filter(|u| !u.is_empty())
            .collect();
        if urls.is_empty() {
            return Ok(None);
        }
        let mut token = self
            .nats_token
            .map(|t| non_empty(t, "--nats-token"))
            .transpose()?;
        let mut user_password = None;
        for url in &urls {
            let addr = url.parse::<async_nats::ServerAddr>().map_err(|e| {
                anyhow::anyhow!("--nats {:?} is not a NATS URL: {e}", redacted(url))
            })?;
            match (addr.username(), addr.password()) {
                (Some(user), Some(password)) => {
                    user_password.get_or_insert((user.to_owned(), password.to_owned()));
                }
                (Some(url_token), None) => {
                    token.get_or_insert(url_token.to_owned());
                }
                _ => {}
            }
        }
        if self.nats_lease_ttl < Duration::from_secs(1) {
            bail!("--nats-lease-ttl must be at least 1s");
        }
        Ok(Some(NatsSettings {
            urls,
            creds: self.nats_creds,
            token,
            user_password,
            ca: self.nats_ca,
            client_cert: self.nats_cert.zip(self.nats_key),
            optional: self.nats_optional,
            lease_ttl: self.nats_lease_ttl,
            replicas: self.nats_replicas,
        }))
    }
}

/// A URL as it may be shown: credentials in it replaced by `***`.
pub fn redacted(url: &str) -> String {
    let Some((scheme, rest)) = url.split_once("://") else {
        return url.to_owned();
    };
    let authority_end = rest.find('/').unwrap_or(rest.len());
    match rest[..authority_end].rfind('@') {
        Some(at) => format!("{scheme}://***{}", &rest[at..]),
        None => url.to_owned(),
    }
}

fn read_token_file(path: &Path) -> anyhow::Result<String> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read token file {}", path.display()))?;
    let token = text.lines().next().unwrap_or("").trim().to_owned();
    non_empty(token, &format!("token file {}", path.display()))
}

fn non_empty(token: String, what: &str) -> anyhow::Result<String> {
    if token.trim().is_empty() {
        bail!("{what} is empty");
    }
    Ok(token)
}

/// 128 random bits as 32 hex digits.
fn random_token() -> anyhow::Result<String> {
    let mut bytes = [0u8; 16];
    getrandom::fill(&mut bytes).context("no random source for the token")?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(args: &[&str]) -> anyhow::Result<Settings> {
        let mut all = vec!["kamen-relay"];
        all.extend_from_slice(args);
        Args::try_parse_from(all)?.resolve()
    }

    #[test]
    fn defaults_are_local_with_a_random_token() {
        let a = parse(&["--token-file", "/dev/null/none"]);
        assert!(
            a.unwrap_err()
                .to_string()
                .contains("cannot read token file")
        );
        let s = parse(&[]).unwrap();
        assert_eq!(s.bind.to_string(), "127.0.0.1");
        assert_eq!(s.port, 8765);
        if std::env::var_os("KAMEN_TOKEN").is_none() {
            assert!(s.publish_token_generated);
            assert_eq!(s.publish_token.len(), 32);
            assert_ne!(s.publish_token, parse(&[]).unwrap().publish_token);
        }
        assert!(s.web_root.ends_with("animator-web/dist"));
        assert!(s.avatar_dirs[0].ends_with("assets/avatars"));
    }

    #[test]
    fn token_file_first_line_is_the_token() {
        let path = std::env::temp_dir().join(format!("kamen-token-{}", std::process::id()));
        std::fs::write(&path, "  s3cret \nignored\n").unwrap();
        let s = parse(&["--token", "other", "--token-file", path.to_str().unwrap()]).unwrap();
        assert_eq!(s.publish_token, "s3cret", "the file wins");
        assert!(!s.publish_token_generated);
        std::fs::write(&path, "\n").unwrap();
        let err = parse(&["--token-file", path.to_str().unwrap()]).unwrap_err();
        assert!(err.to_string().contains("is empty"), "{err}");
        std::fs::remove_file(path).unwrap();
    }

    #[test]
    fn bad_values_are_refused() {
        assert!(parse(&["--tls-cert", "a.pem"]).is_err());
        assert!(parse(&["--allow-origin", "not an origin"]).is_err());
        assert!(parse(&["--ping-interval", "10s", "--idle-timeout", "5s"]).is_err());
        assert!(parse(&["--subscriber-queue", "0"]).is_err());
        for flag in [
            "--handshake-timeout",
            "--ping-interval",
            "--slow-subscriber-timeout",
        ] {
            let err = parse(&[flag, "0s"]).unwrap_err().to_string();
            assert_eq!(err, format!("{flag} must be longer than 0"));
        }
        assert!(parse(&["--idle-timeout", "0ms"]).is_err());
        let s = parse(&[
            "--handshake-timeout",
            "250ms",
            "--avatars",
            "a",
            "--avatars",
            "b",
        ])
        .unwrap();
        assert_eq!(s.limits.handshake_timeout, Duration::from_millis(250));
        assert_eq!(s.avatar_dirs, [PathBuf::from("a"), PathBuf::from("b")]);
    }

    #[test]
    fn nats_urls_and_their_credentials() {
        assert!(parse(&[]).unwrap().nats.is_none() || std::env::var_os("KAMEN_NATS").is_some());
        let s = parse(&["--nats", "nats://a:4222, tls://u:p@b:4222,nats://tok@c"]).unwrap();
        let nats = s.nats.unwrap();
        assert_eq!(nats.urls.len(), 3);
        assert_eq!(nats.user_password, Some(("u".into(), "p".into())));
        assert_eq!(nats.token.as_deref(), Some("tok"));
        assert_eq!(nats.lease_ttl, Duration::from_secs(10));
        let s = parse(&["--nats", "nats://tok@c", "--nats-token", "flag"]).unwrap();
        assert_eq!(
            s.nats.unwrap().token.as_deref(),
            Some("flag"),
            "the flag wins"
        );
        assert_eq!(redacted("tls://u:p@b:4222/x"), "tls://***@b:4222/x");
        assert_eq!(redacted("nats://b:4222"), "nats://b:4222");
        let err = parse(&["--nats", "nats://a", "--nats-lease-ttl", "500ms"]).unwrap_err();
        assert_eq!(err.to_string(), "--nats-lease-ttl must be at least 1s");
        assert!(parse(&["--nats-optional"]).is_err(), "needs --nats");
        assert!(parse(&["--nats", "nats://a", "--nats-cert", "c.pem"]).is_err());
        assert!(parse(&["--nats", "nats://a", "--nats-replicas", "0"]).is_err());
    }
}
