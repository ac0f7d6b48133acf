//! The HTTP surface: websockets, the API, metrics and static files.

use std::path::PathBuf;
use std::sync::Arc;

use axum::extract::ws::{WebSocket, WebSocketUpgrade};
use axum::extract::{FromRequestParts, Path, Query, Request, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{MethodRouter, get};
use axum::{Extension, Json, Router};
use kamen_protocol::{MAX_MESSAGE_BYTES, valid_channel_name};
use serde::{Deserialize, Serialize};
use serde_json::json;
use subtle::ConstantTimeEq;
use tower::ServiceExt;
use tower_http::services::{ServeDir, ServeFile};
use tracing::warn;

use crate::cluster::Claim;
use crate::config::Settings;
use crate::files;
use crate::host::Verdict;
use crate::limits::ConnectionPermit;
use crate::metrics::Role;
use crate::session;
use crate::state::{AppState, ConnectionInfo};

/// A subscriber sends pongs and closes only; tungstenite zero-fills this much of its read
/// buffer at every read attempt (one per frame delivered), so it is kept small.
const SUBSCRIBER_READ_BUFFER: usize = 256;

/// How long a new subscriber waits for its channel's link to read the cluster's state (NATS
/// being slow or away, it starts without).
const LINK_READY_WAIT: std::time::Duration = std::time::Duration::from_secs(2);

/// Shown for every page while the animator has not been built.
pub const ANIMATOR_MISSING: &str = "animator not built: run scripts/build-web.sh";

pub fn router(app: AppState) -> Router {
    let mut router = Router::new()
        .route("/ws/pub/{channel}", get(publish))
        .route("/ws/sub/{channel}", get(subscribe))
        .route("/api/avatars", get(avatars))
        .route("/avatars/{*path}", files_in(|s| &s.avatar_dirs))
        .route(
            "/configs/{*path}",
            files_in(|s| std::slice::from_ref(&s.configs_dir)),
        )
        .route("/api/backgrounds", get(backgrounds))
        .route(
            "/backgrounds/{*path}",
            files_in(|s| std::slice::from_ref(&s.backgrounds_dir)),
        )
        .route("/healthz", get(healthz))
        .route("/metrics", get(metrics));
    if app.settings.legacy {
        router = router.route("/", get(legacy_or_index));
    }
    router
        .fallback(web_root)
        .layer(middleware::from_fn_with_state(app.clone(), check_host))
        .with_state(app)
}

/// Every route, websockets included, answers only to this relay's own names (see `host.rs`).
async fn check_host(
    State(app): State<AppState>,
    Extension(conn): Extension<ConnectionInfo>,
    request: Request,
    next: Next,
) -> Response {
    match app
        .hosts
        .check(request.uri(), request.headers(), conn.local.ip())
    {
        Verdict::Serve => next.run(request).await,
        Verdict::Refuse { host, log } => {
            if log {
                warn!(
                    "refused a request for host {host:?} from {} (a DNS rebinding attempt, or \
                     a name of this machine: then start the relay with --allow-host {host}); \
                     further refusals of it are only counted",
                    conn.peer
                );
            }
            refused(
                &app,
                StatusCode::MISDIRECTED_REQUEST,
                "host",
                "this relay does not answer to that host name (see kamen-relay --allow-host)",
            )
        }
    }
}

#[derive(Debug, Deserialize)]
struct WsQuery {
    token: Option<String>,
    takeover: Option<String>,
    /// A publisher's own id, the same across its reconnections.
    session: Option<String>,
}

/// Session ids are short and URL-safe: 1 to 64 of `A-Z a-z 0-9 _ -`.
fn valid_session(id: &str) -> bool {
    (1..=64).contains(&id.len())
        && id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
}

/// The token from `Authorization: Bearer …` (the scheme in any case, RFC 7235), else from
/// `?token=`.
fn presented_token<'a>(headers: &'a HeaderMap, query: &'a WsQuery) -> Option<&'a str> {
    headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| {
            let (scheme, token) = v.trim_start().split_once(' ')?;
            scheme.eq_ignore_ascii_case("bearer").then(|| token.trim())
        })
        .or(query.token.as_deref())
}

fn token_matches(presented: Option<&str>, expected: &str) -> bool {
    presented.is_some_and(|p| bool::from(p.as_bytes().ct_eq(expected.as_bytes())))
}

fn refused(app: &AppState, status: StatusCode, reason: &'static str, message: &str) -> Response {
    app.metrics.rejected(reason);
    let mut response = (status, format!("{message}\n")).into_response();
    if status == StatusCode::UNAUTHORIZED {
        response
            .headers_mut()
            .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
    }
    response
}

/// Checks shared by both websocket endpoints: the page's origin and the channel name.
fn check_websocket(app: &AppState, headers: &HeaderMap, channel: &str) -> Result<(), Response> {
    let settings = &app.settings;
    if !crate::origin::allowed(
        headers,
        app.tls(),
        &settings.allow_origins,
        &settings.allow_hosts,
    ) {
        let origin = headers
            .get(header::ORIGIN)
            .and_then(|o| o.to_str().ok())
            .unwrap_or("?");
        warn!(
            "refused a websocket from the page at {origin}; if it is yours, \
             start the relay with --allow-origin {origin}"
        );
        return Err(refused(
            app,
            StatusCode::FORBIDDEN,
            "origin",
            "this page's origin may not open websockets here",
        ));
    }
    if !valid_channel_name(channel) {
        return Err(refused(
            app,
            StatusCode::BAD_REQUEST,
            "bad_channel",
            "channel names are 1 to 64 of A-Z a-z 0-9 _ - .",
        ));
    }
    Ok(())
}

/// Upgrades to a websocket and runs `session` on it. The task is tracked (shutdown waits for its
/// closing handshake) and holds the connection's slot for as long as the websocket lives.
/// Limits: frames and messages no larger than a valid frame, small buffers (a subscriber only
/// ever sends pongs), and a hard cap on what may wait to be written.
fn accept<F, Fut>(
    app: AppState,
    ws: WebSocketUpgrade,
    permit: Option<Arc<ConnectionPermit>>,
    read_buffer: usize,
    session: F,
) -> Response
where
    F: FnOnce(WebSocket, AppState) -> Fut + Send + 'static,
    Fut: Future<Output = ()> + Send + 'static,
{
    let task = app.tasks.token();
    ws.max_message_size(MAX_MESSAGE_BYTES)
        .max_frame_size(MAX_MESSAGE_BYTES)
        .read_buffer_size(read_buffer)
        .write_buffer_size(MAX_MESSAGE_BYTES)
        .max_write_buffer_size(4 * MAX_MESSAGE_BYTES)
        .on_upgrade(move |socket| async move {
            let _held = (task, permit);
            session(socket, app).await;
        })
}

async fn publish(
    State(app): State<AppState>,
    Path(channel): Path<String>,
    Query(query): Query<WsQuery>,
    Extension(conn): Extension<ConnectionInfo>,
    headers: HeaderMap,
    ws: WebSocketUpgrade,
) -> Response {
    if let Err(response) = check_websocket(&app, &headers, &channel) {
        return response;
    }
    if !token_matches(
        presented_token(&headers, &query),
        &app.settings.publish_token,
    ) {
        warn!(
            "refused a publisher from {} without the right token",
            conn.peer
        );
        return refused(
            &app,
            StatusCode::UNAUTHORIZED,
            "unauthorized",
            "publishing needs the relay's token (Authorization: Bearer … or ?token=)",
        );
    }
    if query.session.as_deref().is_some_and(|s| !valid_session(s)) {
        return refused(
            &app,
            StatusCode::BAD_REQUEST,
            "bad_session",
            "session ids are 1 to 64 of A-Z a-z 0-9 _ -",
        );
    }
    let replaceable = query
        .takeover
        .as_deref()
        .is_some_and(|t| matches!(t, "" | "1" | "true" | "yes"));
    let session_id = query.session;
    let permit = Some(conn.permit);
    accept(
        app,
        ws,
        permit,
        2 * MAX_MESSAGE_BYTES,
        move |socket, app| async move {
            let force = app.settings.allow_takeover;
            let session_id = session_id.as_deref();
            if app
                .channels
                .may_publish(&channel, session_id, force)
                .is_err()
            {
                return refuse_busy(app, socket, &channel, "").await;
            }
            // In a cluster, the channel's lease first: one publisher across all relays.
            let lease = match &app.cluster {
                None => None,
                Some(cluster) => match cluster
                    .claim(&channel, session_id, replaceable, force)
                    .await
                {
                    Claim::Granted(lease) => Some(lease),
                    Claim::Busy => {
                        return refuse_busy(app, socket, &channel, " on another relay").await;
                    }
                },
            };
            match app
                .channels
                .publish(&channel, session_id, replaceable, force)
            {
                Ok(publisher) => session::publisher(socket, app, publisher, lease).await,
                // Another publisher got here while the lease was asked for.
                Err(_busy) => refuse_busy(app, socket, &channel, "").await,
            }
        },
    )
}

async fn refuse_busy(app: AppState, socket: WebSocket, channel: &str, elsewhere: &str) {
    app.metrics.rejected("publisher_busy");
    warn!("refused a second publisher on channel {channel:?}{elsewhere}");
    let reason = format!("channel {channel:?} already has a publisher{elsewhere}");
    session::refuse(socket, session::POLICY, reason).await;
}

async fn subscribe(
    State(app): State<AppState>,
    Path(channel): Path<String>,
    Query(query): Query<WsQuery>,
    Extension(conn): Extension<ConnectionInfo>,
    headers: HeaderMap,
    ws: WebSocketUpgrade,
) -> Response {
    if let Err(response) = check_websocket(&app, &headers, &channel) {
        return response;
    }
    if let Some(expected) = &app.settings.subscriber_token
        && !conn.peer.ip().to_canonical().is_loopback()
        && !token_matches(presented_token(&headers, &query), expected)
    {
        return refused(
            &app,
            StatusCode::UNAUTHORIZED,
            "subscriber_unauthorized",
            "subscribing from another machine needs the subscriber token (?token=)",
        );
    }
    accept(
        app,
        ws,
        Some(conn.permit),
        SUBSCRIBER_READ_BUFFER,
        move |socket, app| async move {
            let sub = app.channels.subscribe(&channel);
            // In a cluster: the channel's publisher elsewhere and its latest frame, first.
            let link = app.cluster.as_ref().map(|c| c.join(&sub.channel));
            if let Some(link) = &link {
                link.ready(LINK_READY_WAIT).await;
            }
            session::subscriber(socket, app, sub, link).await;
        },
    )
}

/// `/` in `--legacy` mode: the thesis's websocket, or the animator page for a plain GET.
async fn legacy_or_index(State(app): State<AppState>, request: Request) -> Response {
    let wants_websocket = request
        .headers()
        .get(header::UPGRADE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.eq_ignore_ascii_case("websocket"));
    if !wants_websocket {
        return web_root(State(app), request).await;
    }
    let (mut parts, _body) = request.into_parts();
    let ws = match WebSocketUpgrade::from_request_parts(&mut parts, &app).await {
        Ok(ws) => ws,
        Err(rejection) => return rejection.into_response(),
    };
    let permit = parts
        .extensions
        .get::<ConnectionInfo>()
        .map(|c| c.permit.clone());
    accept(app, ws, permit, 2 * MAX_MESSAGE_BYTES, session::legacy)
}

async fn web_root(State(app): State<AppState>, request: Request) -> Response {
    let root = &app.settings.web_root;
    if !root.join("index.html").is_file() {
        return (StatusCode::NOT_FOUND, format!("{ANIMATOR_MISSING}\n")).into_response();
    }
    match ServeDir::new(root).oneshot(request).await {
        Ok(response) => response.into_response(),
        Err(never) => match never {},
    }
}

async fn avatars(State(app): State<AppState>) -> Response {
    let settings = app.settings.clone();
    listing(move || files::list_avatars(&settings.avatar_dirs, &settings.configs_dir)).await
}

async fn backgrounds(State(app): State<AppState>) -> Response {
    let dir = app.settings.backgrounds_dir.clone();
    listing(move || files::list_backgrounds(&dir)).await
}

/// A directory listing as JSON, read off the async workers.
async fn listing<T: Serialize + Send + 'static>(
    list: impl FnOnce() -> T + Send + 'static,
) -> Response {
    match tokio::task::spawn_blocking(list).await {
        Ok(list) => Json(list).into_response(),
        Err(err) => (StatusCode::INTERNAL_SERVER_ERROR, err.to_string()).into_response(),
    }
}

/// `GET <prefix>/{*path}`: the file `path` from the directories `dirs` picks in the settings.
fn files_in(dirs: fn(&Settings) -> &[PathBuf]) -> MethodRouter<AppState> {
    get(
        move |State(app): State<AppState>, Path(path): Path<String>, request: Request| async move {
            serve_from(dirs(&app.settings), &path, request).await
        },
    )
}

async fn serve_from(dirs: &[PathBuf], path: &str, request: Request) -> Response {
    let Some(file) = files::resolve(dirs, path) else {
        return (StatusCode::NOT_FOUND, "no such file\n").into_response();
    };
    match ServeFile::new(file).oneshot(request).await {
        Ok(response) => response.into_response(),
        Err(never) => match never {},
    }
}

async fn healthz(State(app): State<AppState>) -> Response {
    let open = |role| app.metrics.open(role);
    let status = if app.shutdown.is_cancelled() {
        "stopping"
    } else if app.cluster.as_ref().is_some_and(|c| !c.online()) {
        // Serving, but only this relay's own publishers and subscribers.
        "degraded"
    } else {
        "ok"
    };
    let mut health = json!({
        "status": status,
        "version": env!("CARGO_PKG_VERSION"),
        "uptime_s": app.started.elapsed().as_secs(),
        "connections": {
            "tcp": app.limiter.open_connections(),
            "publisher": open(Role::Publisher),
            "subscriber": open(Role::Subscriber),
            "legacy": open(Role::Legacy),
        },
        "channels": app.channels.snapshot(),
    });
    if let Some(cluster) = &app.cluster {
        health["nats"] = cluster.health();
    }
    Json(health).into_response()
}

async fn metrics(State(app): State<AppState>) -> Response {
    (
        [(
            header::CONTENT_TYPE,
            "application/openmetrics-text; version=1.0.0; charset=utf-8",
        )],
        app.metrics.encode(),
    )
        .into_response()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn token_from_header_or_query_compared_exactly() {
        let mut headers = HeaderMap::new();
        let query = |t: Option<&str>| WsQuery {
            token: t.map(Into::into),
            takeover: None,
            session: None,
        };
        assert_eq!(presented_token(&headers, &query(Some("q"))), Some("q"));
        headers.insert(header::AUTHORIZATION, HeaderValue::from_static("Bearer h"));
        assert_eq!(presented_token(&headers, &query(Some("q"))), Some("h"));
        for scheme in ["bearer", "BEARER", "bEaReR"] {
            let value = HeaderValue::from_str(&format!("{scheme}   t2 ")).unwrap();
            headers.insert(header::AUTHORIZATION, value);
            assert_eq!(
                presented_token(&headers, &query(None)),
                Some("t2"),
                "{scheme}"
            );
        }
        // Another scheme is no bearer token: the query's counts (if any).
        headers.insert(
            header::AUTHORIZATION,
            HeaderValue::from_static("Basic dTpw"),
        );
        assert_eq!(presented_token(&headers, &query(Some("q"))), Some("q"));
        headers.insert(
            header::AUTHORIZATION,
            HeaderValue::from_static("Bearertoken"),
        );
        assert_eq!(presented_token(&headers, &query(None)), None);
        assert!(token_matches(Some("secret"), "secret"));
        for wrong in [
            None,
            Some(""),
            Some("secre"),
            Some("secret2"),
            Some("SECRET"),
        ] {
            assert!(!token_matches(wrong, "secret"), "{wrong:?}");
        }
    }

    #[test]
    fn session_ids_are_short_and_url_safe() {
        for good in ["a", "0f3a9c_B-z", &"x".repeat(64)] {
            assert!(valid_session(good), "{good}");
        }
        for bad in ["", &"x".repeat(65), "a b", "a/b", "a.b", "é", "a%20b"] {
            assert!(!valid_session(bad), "{bad}");
        }
    }
}
