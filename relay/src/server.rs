//! Listening, TLS, connection limits, the start banner and graceful shutdown.

use std::io;
use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Once};
use std::time::Duration;

use anyhow::{Context, bail};
use axum::Router;
use axum::extract::Request;
use hyper::body::Incoming;
use hyper_util::rt::{TokioIo, TokioTimer};
use rustls_pki_types::pem::PemObject;
use rustls_pki_types::{CertificateDer, PrivateKeyDer};
use tokio::io::{AsyncRead, AsyncWrite};
use tokio::net::TcpListener;
use tokio::task::JoinHandle;
use tokio_rustls::TlsAcceptor;
use tokio_rustls::rustls;
use tower::ServiceExt;
use tracing::{debug, warn};

use crate::cluster::Cluster;
use crate::config::{Settings, TlsFiles};
use crate::routes::{ANIMATOR_MISSING, router};
use crate::state::{AppState, ConnectionInfo};

/// How long shutdown waits for the closing handshakes of all websockets.
const SHUTDOWN_GRACE: Duration = Duration::from_secs(3);

/// A running relay.
pub struct Relay {
    app: AppState,
    addr: SocketAddr,
    accept: JoinHandle<()>,
}

impl Relay {
    /// Loads the TLS files, binds the port and starts accepting connections.
    pub async fn start(settings: Settings) -> anyhow::Result<Relay> {
        let tls = settings.tls.as_ref().map(load_tls).transpose()?;
        let requested = SocketAddr::new(settings.bind, settings.port);
        let listener = TcpListener::bind(requested)
            .await
            .map_err(|e| bind_error(requested, e))?;
        let addr = listener.local_addr()?;
        let mut app = AppState::new(settings);
        if let Some(nats) = &app.settings.nats {
            let cluster = Cluster::connect(nats, &app.metrics, &app.tasks, &app.shutdown).await?;
            app.cluster = Some(cluster);
        }
        let settings = &app.settings;
        if !settings.web_root.join("index.html").is_file() {
            static ONCE: Once = Once::new();
            ONCE.call_once(|| warn!("{ANIMATOR_MISSING} (no {})", settings.web_root.display()));
        }
        if settings.legacy {
            warn_legacy();
        }
        let accept = tokio::spawn(accept_loop(listener, tls, router(app.clone()), app.clone()));
        Ok(Relay { app, addr, accept })
    }

    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    pub fn settings(&self) -> &Settings {
        &self.app.settings
    }

    /// Closes every websocket with 1001 (going away), waits for the closing handshakes (a few
    /// seconds at most) and stops.
    pub async fn shutdown(self) {
        self.app.shutdown.cancel();
        let _ = self.accept.await;
        self.app.tasks.close();
        if tokio::time::timeout(SHUTDOWN_GRACE, self.app.tasks.wait())
            .await
            .is_err()
        {
            warn!("some connections did not close in time");
        }
        if let Some(cluster) = &self.app.cluster {
            cluster.flush().await;
        }
    }

    /// What to open, printed at start.
    pub fn banner(&self) -> String {
        let s = &self.app.settings;
        let (http, ws) = if s.tls.is_some() {
            ("https", "wss")
        } else {
            ("http", "ws")
        };
        let port = self.addr.port();
        let hosts: Vec<String> = if s.bind.is_unspecified() {
            std::iter::once(loopback_for(s.bind))
                .chain(lan_addresses(s.bind))
                .map(host_for_url)
                .collect()
        } else {
            vec![host_for_url(s.bind)]
        };
        let mut text = format!(
            "kamen-relay {} listening on {}\n",
            env!("CARGO_PKG_VERSION"),
            self.addr
        );
        for host in &hosts {
            text += &format!("  animator   {http}://{host}:{port}/\n");
        }
        let host = hosts.last().expect("at least one host");
        text += &format!(
            "  publish    {ws}://{host}:{port}/ws/pub/<channel>   (tracker default: default)\n"
        );
        text += &format!("  subscribe  {ws}://{host}:{port}/ws/sub/<channel>\n");
        text += &format!("  metrics    {http}://{host}:{port}/metrics\n");
        if s.publish_token_generated {
            text += &format!(
                "  publish token: {}   (random; give it to the tracker with --token, or set KAMEN_TOKEN)\n",
                s.publish_token
            );
        } else {
            text += "  publish token: as given\n";
        }
        if !s.bind.is_loopback() && s.subscriber_token.is_none() {
            text += "  note: subscribers on the LAN need no token (set --subscriber-token to require one)\n";
        }
        text
    }
}

/// The loopback address of an unspecified bind address's family.
fn loopback_for(unspecified: IpAddr) -> IpAddr {
    match unspecified {
        IpAddr::V4(_) => Ipv4Addr::LOCALHOST.into(),
        IpAddr::V6(_) => Ipv6Addr::LOCALHOST.into(),
    }
}

fn host_for_url(ip: IpAddr) -> String {
    match ip {
        IpAddr::V4(v4) => v4.to_string(),
        IpAddr::V6(v6) => format!("[{v6}]"),
    }
}

/// This machine's addresses other devices can reach (IPv4, plus IPv6 when bound to `::`).
fn lan_addresses(bind: IpAddr) -> Vec<IpAddr> {
    let mut ips: Vec<IpAddr> = if_addrs::get_if_addrs()
        .unwrap_or_default()
        .into_iter()
        .filter(|i| !i.is_loopback() && !i.is_link_local() && i.is_oper_up())
        .map(|i| i.ip())
        .filter(|ip| ip.is_ipv4() || bind.is_ipv6())
        .collect();
    ips.sort();
    ips.dedup();
    ips
}

fn warn_legacy() {
    let line = "!".repeat(78);
    eprintln!(
        "{line}\n!! --legacy: the thesis's websocket is open on `/`. ANY client can send ANY\n\
         !! message to EVERY client there, unchecked and without a token. Use it only to\n\
         !! drive the original thesis programs on a trusted network.\n{line}"
    );
    warn!("legacy mode is on: `/` relays every message from anyone to everyone");
}

fn bind_error(addr: SocketAddr, err: io::Error) -> anyhow::Error {
    let why = match err.kind() {
        io::ErrorKind::AddrInUse => {
            "the port is already in use (another kamen-relay?); choose another with --port".into()
        }
        io::ErrorKind::AddrNotAvailable => "this machine has no such address; see --bind".into(),
        io::ErrorKind::PermissionDenied => {
            "permission denied (ports below 1024 need privileges)".into()
        }
        _ => err.to_string(),
    };
    anyhow::anyhow!("cannot listen on {addr}: {why}")
}

fn load_tls(files: &TlsFiles) -> anyhow::Result<TlsAcceptor> {
    let cert_path = files.cert.display();
    let certs = CertificateDer::pem_file_iter(&files.cert)
        .and_then(|certs| certs.collect::<Result<Vec<_>, _>>())
        .with_context(|| format!("cannot read the TLS certificate {cert_path}"))?;
    if certs.is_empty() {
        bail!("no certificate in {cert_path}");
    }
    let key = PrivateKeyDer::from_pem_file(&files.key)
        .with_context(|| format!("cannot read the TLS key {}", files.key.display()))?;
    let provider = Arc::new(rustls::crypto::aws_lc_rs::default_provider());
    let mut config = rustls::ServerConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .context("TLS setup")?
        .with_no_client_auth()
        .with_single_cert(certs, key)
        .with_context(|| {
            format!(
                "the TLS key {} does not fit the certificate {cert_path}",
                files.key.display()
            )
        })?;
    config.alpn_protocols = vec![b"http/1.1".to_vec()];
    Ok(TlsAcceptor::from(Arc::new(config)))
}

async fn accept_loop(
    listener: TcpListener,
    tls: Option<TlsAcceptor>,
    router: Router,
    app: AppState,
) {
    loop {
        let (stream, peer) = tokio::select! {
            _ = app.shutdown.cancelled() => return,
            accepted = listener.accept() => match accepted {
                Ok(accepted) => accepted,
                Err(err) => {
                    // Usually out of file descriptors: wait for some to close.
                    warn!("accept failed: {err}");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
        };
        let permit = match app.limiter.try_acquire(peer.ip()) {
            Ok(permit) => Arc::new(permit),
            Err(refusal) => {
                app.metrics.rejected("connection_limit");
                debug!("refused a connection from {peer}: {refusal:?} limit");
                continue;
            }
        };
        let _ = stream.set_nodelay(true);
        let Ok(local) = stream.local_addr() else {
            continue;
        };
        let info = ConnectionInfo {
            peer,
            local,
            permit,
        };
        let (tls, router, app2) = (tls.clone(), router.clone(), app.clone());
        app.tasks.spawn(async move {
            let handshake = app2.settings.limits.handshake_timeout;
            match tls {
                None => serve_http(stream, info, router, app2).await,
                Some(acceptor) => {
                    match tokio::time::timeout(handshake, acceptor.accept(stream)).await {
                        Ok(Ok(stream)) => serve_http(stream, info, router, app2).await,
                        Ok(Err(err)) => {
                            app2.metrics.rejected("tls");
                            debug!("TLS handshake with {peer} failed: {err}");
                        }
                        Err(_) => app2.metrics.rejected("handshake_timeout"),
                    }
                }
            }
        });
    }
}

/// Serves HTTP/1.1 (and websocket upgrades) on one connection.
async fn serve_http<S>(stream: S, info: ConnectionInfo, router: Router, app: AppState)
where
    S: AsyncRead + AsyncWrite + Unpin + Send + 'static,
{
    // A keep-alive connection that served requests also ends on the header timeout: only one
    // that never completed a request counts as a failed handshake.
    let served = Arc::new(AtomicBool::new(false));
    let served_in_service = served.clone();
    let service = hyper::service::service_fn(move |mut request: Request<Incoming>| {
        served_in_service.store(true, Ordering::Relaxed);
        request.extensions_mut().insert(info.clone());
        router.clone().oneshot(request)
    });
    let mut builder = hyper::server::conn::http1::Builder::new();
    builder
        .timer(TokioTimer::new())
        .header_read_timeout(app.settings.limits.handshake_timeout);
    let connection = builder
        .serve_connection(TokioIo::new(stream), service)
        .with_upgrades();
    tokio::pin!(connection);
    tokio::select! {
        result = connection.as_mut() => {
            if let Err(err) = result {
                if err.is_timeout() && !served.load(Ordering::Relaxed) {
                    app.metrics.rejected("handshake_timeout");
                }
                debug!("HTTP connection ended: {err}");
            }
        }
        _ = app.shutdown.cancelled() => {
            connection.as_mut().graceful_shutdown();
            let _ = tokio::time::timeout(SHUTDOWN_GRACE, connection).await;
        }
    }
}
