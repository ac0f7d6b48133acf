//! The relay's HTTP surface, checked with real clients against a relay in this process: which
//! pages and names it answers, files, health and metrics, TLS, connection limits and timeouts.

mod common;

use std::time::{Duration, Instant};

use common::*;
use futures_util::StreamExt;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio_rustls::rustls;
use tokio_tungstenite::tungstenite::Message;

#[tokio::test]
async fn websockets_from_other_origins_are_refused() {
    let relay = start(&["--allow-origin", "http://studio.example:8080"]).await;
    let addr = relay.local_addr();
    let sub = ws_url(addr, "/ws/sub/o");
    let publish = ws_url(addr, &format!("/ws/pub/o?token={TOKEN}"));
    for origin in ["http://evil.example", "null", &format!("https://{addr}")] {
        assert_eq!(
            refused_status(connect_with(&sub, &[("origin", origin)]).await),
            403,
            "{origin}"
        );
        assert_eq!(
            refused_status(connect_with(&publish, &[("origin", origin)]).await),
            403
        );
    }
    // A name rebound to 127.0.0.1 is refused even when Host agrees with Origin (by the Host
    // rule, before the origin is looked at).
    let rebound = [
        ("origin", "http://evil.example:1"),
        ("host", "evil.example:1"),
    ];
    assert_eq!(refused_status(connect_with(&sub, &rebound).await), 421);
    for (reason, n) in [("origin", 6.0), ("host", 1.0)] {
        let sample = format!("kamen_relay_rejected_total{{reason=\"{reason}\"}}");
        assert_eq!(metric(&relay, &sample).await, n, "{reason}");
    }
    // The relay's own page, a listed origin and programs without Origin are accepted.
    connect_with(&sub, &[("origin", &format!("http://{addr}"))])
        .await
        .unwrap();
    connect_with(&sub, &[("origin", "http://studio.example:8080")])
        .await
        .unwrap();
    connect(&sub).await.unwrap();
    relay.shutdown().await;
}

#[tokio::test]
async fn healthz_and_metrics_report_what_happened() {
    let relay = start(&[]).await;
    let addr = relay.local_addr();
    let (mut sub_a, _) = subscriber(&relay, "stats").await;
    let (_sub_b, _) = subscriber(&relay, "stats").await;
    let mut publisher = publisher(&relay, "stats").await;
    for seq in 0..5 {
        send(&mut publisher, frame(seq)).await;
    }
    next_text(&mut sub_a).await;
    for seq in 0..5 {
        assert_eq!(seq_of(&next_text(&mut sub_a).await), seq);
    }
    let _ = refused_status(connect(&ws_url(addr, "/ws/pub/stats")).await);
    let _ = refused_status(connect(&ws_url(addr, "/ws/sub/bad%20name")).await);

    let (status, body) = http_text(addr, "/healthz").await;
    assert_eq!(status, 200);
    let health: serde_json::Value = serde_json::from_str(&body).unwrap();
    assert_eq!(health["status"], "ok");
    assert_eq!(health["connections"]["publisher"], 1);
    assert_eq!(health["connections"]["subscriber"], 2);
    assert_eq!(
        health["channels"],
        serde_json::json!([{ "name": "stats", "publisher": true, "remote_publisher": false, "subscribers": 2 }])
    );

    // 5 frames in; to each of 2 subscribers: welcome, back, 5 frames.
    wait_until("all messages out", || async {
        metric(
            &relay,
            "kamen_relay_messages_out_total{role=\"subscriber\"}",
        )
        .await
            == 14.0
    })
    .await;
    let (_, text) = http_text(addr, "/metrics").await;
    for (sample, value) in [
        ("kamen_relay_messages_in_total{role=\"publisher\"}", 5.0),
        ("kamen_relay_connections{role=\"subscriber\"}", 2.0),
        ("kamen_relay_connections{role=\"publisher\"}", 1.0),
        (
            "kamen_relay_connections_accepted_total{role=\"subscriber\"}",
            2.0,
        ),
        ("kamen_relay_rejected_total{reason=\"unauthorized\"}", 1.0),
        ("kamen_relay_rejected_total{reason=\"bad_channel\"}", 1.0),
        ("kamen_relay_channel_publisher{channel=\"stats\"}", 1.0),
        ("kamen_relay_channel_subscribers{channel=\"stats\"}", 2.0),
    ] {
        assert_eq!(sample_value(&text, sample), value, "{sample}\n{text}");
    }
    assert!(
        text.contains("# TYPE kamen_relay_dropped counter"),
        "{text}"
    );
    relay.shutdown().await;
}

#[tokio::test]
async fn silent_connections_and_idle_websockets_are_closed() {
    let relay = start(&[
        "--handshake-timeout",
        "300ms",
        "--ping-interval",
        "100ms",
        "--idle-timeout",
        "400ms",
    ])
    .await;
    // A TCP connection that never sends a request is closed after the handshake timeout.
    let started = Instant::now();
    let mut raw = TcpStream::connect(relay.local_addr()).await.unwrap();
    let mut buf = [0u8; 64];
    let n = tokio::time::timeout(WAIT, raw.read(&mut buf))
        .await
        .unwrap()
        .unwrap_or(0);
    assert_eq!(n, 0, "the relay closes without a response");
    let waited = started.elapsed();
    assert!(
        waited >= Duration::from_millis(250) && waited < Duration::from_secs(3),
        "{waited:?}"
    );
    wait_until("the handshake timeout counted", || async {
        metric(
            &relay,
            "kamen_relay_rejected_total{reason=\"handshake_timeout\"}",
        )
        .await
            == 1.0
    })
    .await;
    // An idle keep-alive connection is closed the same way, but it is no failed handshake.
    let mut keep_alive = TcpStream::connect(relay.local_addr()).await.unwrap();
    let request = format!(
        "GET /healthz HTTP/1.1\r\nHost: {}\r\n\r\n",
        relay.local_addr()
    );
    keep_alive.write_all(request.as_bytes()).await.unwrap();
    let mut response = Vec::new();
    tokio::time::timeout(WAIT, keep_alive.read_to_end(&mut response))
        .await
        .unwrap()
        .unwrap();
    assert!(response.starts_with(b"HTTP/1.1 200"));
    assert_eq!(
        metric(
            &relay,
            "kamen_relay_rejected_total{reason=\"handshake_timeout\"}"
        )
        .await,
        1.0
    );

    // A websocket that never answers pings (this client is not read, so it cannot pong).
    let (mut sub, _) = subscriber(&relay, "idle").await;
    wait_until("the idle subscriber to be closed", || async {
        metric(&relay, "kamen_relay_closed_total{reason=\"idle_timeout\"}").await == 1.0
    })
    .await;
    let (code, reason, _) = close_frame(&mut sub).await;
    assert_eq!((code, reason.as_str()), (1001, "idle timeout"));

    // A client that does answer stays connected across many ping intervals.
    let (mut live, _) = subscriber(&relay, "idle").await;
    let until = Instant::now() + Duration::from_millis(1200);
    while let Ok(message) = tokio::time::timeout_at(until.into(), live.next()).await {
        assert!(matches!(message, Some(Ok(Message::Ping(_)))), "{message:?}");
    }
    assert_eq!(
        metric(&relay, "kamen_relay_closed_total{reason=\"idle_timeout\"}").await,
        1.0
    );
    relay.shutdown().await;
}

#[tokio::test]
async fn connections_beyond_the_limit_are_refused() {
    let relay = start(&["--max-connections", "3"]).await;
    let url = ws_url(relay.local_addr(), "/ws/sub/lim");
    let (_a, _) = subscriber(&relay, "lim").await;
    let (mut b, _) = subscriber(&relay, "lim").await;
    let (_c, _) = subscriber(&relay, "lim").await;
    assert!(
        connect(&url).await.is_err(),
        "a fourth connection is refused"
    );
    assert!(try_http_get(relay.local_addr(), "/healthz").await.is_none());
    b.close(None).await.unwrap();
    while b.next().await.is_some() {}
    // The slot frees once the relay has seen the close: retry until a request gets through.
    let deadline = Instant::now() + WAIT;
    let metrics = loop {
        if let Some((_, body)) = try_http_get(relay.local_addr(), "/metrics").await {
            break String::from_utf8(body).unwrap();
        }
        assert!(Instant::now() < deadline, "no slot freed");
        tokio::time::sleep(Duration::from_millis(10)).await;
    };
    let refused = sample_value(
        &metrics,
        "kamen_relay_rejected_total{reason=\"connection_limit\"}",
    );
    assert!(refused >= 2.0, "{refused}");
    connect(&url).await.unwrap();
    relay.shutdown().await;
}

#[tokio::test]
async fn serves_the_animator_avatars_and_configs() {
    let web = scratch_dir("web");
    std::fs::write(
        web.join("index.html"),
        "<!doctype html><title>kamen</title>",
    )
    .unwrap();
    std::fs::write(web.join("kamen_animator_bg.wasm"), b"\0asm\x01\0\0\0").unwrap();
    let avatars = scratch_dir("avatars");
    std::fs::write(avatars.join("kamen.glb"), b"glTF-bytes").unwrap();
    std::fs::write(avatars.join("robot.vrm"), b"vrm").unwrap();
    let configs = scratch_dir("configs");
    std::fs::write(configs.join("kamen.json"), b"{\"bones\":{}}").unwrap();
    std::fs::write(configs.join("kamen.thesis.json"), b"{}").unwrap();
    let backgrounds = scratch_dir("backgrounds");
    std::fs::write(backgrounds.join("studio.png"), b"png-bytes").unwrap();
    std::fs::write(backgrounds.join("dusk.png"), b"png").unwrap();
    std::fs::write(backgrounds.join("notes.txt"), b"not a background").unwrap();
    let relay = start(&[
        "--web-root",
        web.to_str().unwrap(),
        "--avatars",
        avatars.to_str().unwrap(),
        "--configs",
        configs.to_str().unwrap(),
        "--backgrounds",
        backgrounds.to_str().unwrap(),
    ])
    .await;
    let addr = relay.local_addr();
    let (status, body) = http_text(addr, "/").await;
    assert_eq!((status, body.contains("<title>kamen</title>")), (200, true));
    let (status, wasm) = http_get(addr, "/kamen_animator_bg.wasm").await;
    assert_eq!(
        (status, wasm.as_slice()),
        (200, b"\0asm\x01\0\0\0".as_slice())
    );

    let (status, list) = http_text(addr, "/api/avatars").await;
    assert_eq!(status, 200);
    let list: serde_json::Value = serde_json::from_str(&list).unwrap();
    assert_eq!(
        list,
        serde_json::json!([
            { "name": "kamen", "url": "/avatars/kamen.glb", "configs": [
                { "name": "kamen", "url": "/configs/kamen.json" },
                { "name": "kamen.thesis", "url": "/configs/kamen.thesis.json" } ] },
            { "name": "robot", "url": "/avatars/robot.vrm", "configs": [] }
        ])
    );
    assert_eq!(
        http_get(addr, "/avatars/kamen.glb").await,
        (200, b"glTF-bytes".to_vec())
    );
    assert_eq!(
        http_get(addr, "/configs/kamen.json").await.1,
        b"{\"bones\":{}}"
    );
    let (status, list) = http_text(addr, "/api/backgrounds").await;
    assert_eq!((status, list.as_str()), (200, r#"["dusk","studio"]"#));
    assert_eq!(
        http_get(addr, "/backgrounds/studio.png").await,
        (200, b"png-bytes".to_vec())
    );
    for bad in [
        "/avatars/../configs/kamen.json",
        "/avatars/%2e%2e/configs/kamen.json",
        "/avatars/missing.glb",
    ] {
        assert_eq!(http_get(addr, bad).await.0, 404, "{bad}");
    }
    relay.shutdown().await;

    // Without a built animator the API still works and `/` says what to do.
    let relay = start(&["--avatars", avatars.to_str().unwrap()]).await;
    let (status, body) = http_text(relay.local_addr(), "/").await;
    assert_eq!(status, 404);
    assert!(body.contains("scripts/build-web.sh"), "{body}");
    assert_eq!(
        http_get(relay.local_addr(), "/avatars/robot.vrm").await.0,
        200
    );
    relay.shutdown().await;
}

#[tokio::test]
async fn tls_serves_wss_and_https() {
    let dir = scratch_dir("tls");
    let generated = rcgen::generate_simple_self_signed(vec!["localhost".to_owned()]).unwrap();
    let (cert, key) = (dir.join("cert.pem"), dir.join("key.pem"));
    std::fs::write(&cert, generated.cert.pem()).unwrap();
    std::fs::write(&key, generated.signing_key.serialize_pem()).unwrap();
    let relay = start(&[
        "--tls-cert",
        cert.to_str().unwrap(),
        "--tls-key",
        key.to_str().unwrap(),
    ])
    .await;
    assert!(
        relay.banner().contains("wss://127.0.0.1:"),
        "{}",
        relay.banner()
    );

    let connector =
        tokio_rustls::TlsConnector::from(kamen_testdata::tls_client_trusting(generated.cert.der()));
    let tls = || async {
        let tcp = TcpStream::connect(relay.local_addr()).await.unwrap();
        let name = rustls::pki_types::ServerName::try_from("localhost").unwrap();
        connector.connect(name, tcp).await.expect("TLS handshake")
    };
    let port = relay.local_addr().port();
    let (mut sub, _) =
        tokio_tungstenite::client_async(format!("wss://localhost:{port}/ws/sub/s"), tls().await)
            .await
            .unwrap();
    assert!(next_text(&mut sub).await.contains("welcome"));
    let (mut publisher, _) = tokio_tungstenite::client_async(
        format!("wss://localhost:{port}/ws/pub/s?token={TOKEN}"),
        tls().await,
    )
    .await
    .unwrap();
    send(&mut publisher, frame(5)).await;
    assert!(next_text(&mut sub).await.contains("publisher_back"));
    assert_eq!(seq_of(&next_text(&mut sub).await), 5);

    let mut https = tls().await;
    https
        .write_all(b"GET /healthz HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n")
        .await
        .unwrap();
    let mut response = String::new();
    https.read_to_string(&mut response).await.unwrap();
    assert!(response.starts_with("HTTP/1.1 200"), "{response}");

    // A plain-text client gets no service from a TLS port.
    assert!(
        connect(&ws_url(relay.local_addr(), "/ws/sub/s"))
            .await
            .is_err()
    );
    relay.shutdown().await;
}

#[tokio::test]
async fn every_route_answers_only_to_its_own_names() {
    let web = scratch_dir("host-web");
    std::fs::write(web.join("index.html"), "<!doctype html>").unwrap();
    let avatars = scratch_dir("host-avatars");
    std::fs::write(avatars.join("paid.vrm"), b"vrm").unwrap();
    let relay = start(&[
        "--legacy",
        "--web-root",
        web.to_str().unwrap(),
        "--avatars",
        avatars.to_str().unwrap(),
        "--allow-host",
        "studio.local",
        "--allow-origin",
        "http://obs.example:8080",
    ])
    .await;
    let addr = relay.local_addr();
    let routes = [
        "/",
        "/index.html",
        "/api/avatars",
        "/avatars/paid.vrm",
        "/api/backgrounds",
        "/configs/kamen.json",
        "/healthz",
        "/metrics",
        "/ws/sub/c",
    ];
    // DNS rebinding: a page whose name now resolves to 127.0.0.1 reads nothing.
    let port = addr.port();
    let foreign = [
        format!("evil.example:{port}"),
        "evil.example".into(),
        "192.0.2.1".into(),
    ];
    for host in &foreign {
        for route in routes {
            let (status, body) = http_get_as(addr, route, host).await;
            assert_eq!(status, 421, "{host} {route}");
            assert!(String::from_utf8_lossy(&body).contains("--allow-host"));
        }
    }
    // Websockets too, the checked ones and the legacy one.
    for path in [
        "/ws/sub/c".to_owned(),
        format!("/ws/pub/c?token={TOKEN}"),
        "/".into(),
    ] {
        let url = ws_url(addr, &path);
        let refused = connect_with(&url, &[("host", "evil.example")]).await;
        assert_eq!(refused_status(refused), 421, "{path}");
    }
    let refusals = (foreign.len() * routes.len() + 3) as f64;
    assert_eq!(
        metric(&relay, "kamen_relay_rejected_total{reason=\"host\"}").await,
        refusals
    );
    // Loopback names and addresses, and the configured ones, are served.
    for host in [
        addr.to_string(),
        format!("localhost:{port}"),
        format!("[::1]:{port}"),
        "127.0.0.2".into(),
        format!("STUDIO.local:{port}"),
        "obs.example".into(),
    ] {
        let (status, body) = http_get_as(addr, "/avatars/paid.vrm", &host).await;
        assert_eq!(
            (status, body.as_slice()),
            (200, b"vrm".as_slice()),
            "{host}"
        );
        let (status, _) = http_get_as(addr, "/api/avatars", &host).await;
        assert_eq!(status, 200, "{host}");
    }
    // A page served under an allowed name may open websockets from that name.
    let sub = ws_url(addr, "/ws/sub/c");
    let studio = format!("studio.local:{port}");
    let page = format!("http://studio.local:{port}");
    let mut ws = connect_with(&sub, &[("host", &studio), ("origin", &page)])
        .await
        .unwrap();
    assert!(next_text(&mut ws).await.contains("welcome"));
    relay.shutdown().await;
}
