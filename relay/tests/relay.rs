//! The relay's rules, each checked with real websocket clients against a relay in this process.

mod common;

use std::time::{Duration, Instant};

use common::*;
use futures_util::{SinkExt, StreamExt};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio_rustls::rustls;
use tokio_tungstenite::tungstenite::Message;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn delivers_every_frame_in_order_to_many_subscribers_byte_for_byte() {
    let relay = start(&["--max-publish-rate", "100000", "--subscriber-queue", "1024"]).await;
    let mut subs = Vec::new();
    for _ in 0..25 {
        subs.push(subscriber(&relay, "many").await.0);
    }
    let mut publisher = publisher(&relay, "many").await;
    // Odd but valid formatting and an unknown field: subscribers must get exactly these bytes.
    let sent: Vec<String> = (0..400)
        .map(|seq| frame(seq).replacen('{', "{ \"extra\": [1, 2],  ", 1))
        .collect();
    let readers: Vec<_> = subs
        .into_iter()
        .map(|mut ws| {
            tokio::spawn(async move {
                let back: serde_json::Value =
                    serde_json::from_str(&next_text(&mut ws).await).unwrap();
                assert_eq!(back["type"], "publisher_back");
                let mut got = Vec::new();
                while got.len() < 400 {
                    got.push(next_text(&mut ws).await);
                }
                got
            })
        })
        .collect();
    for text in &sent {
        send(&mut publisher, text.clone()).await;
    }
    for reader in readers {
        assert_eq!(reader.await.unwrap(), sent);
    }
    assert_eq!(
        metric(&relay, "kamen_relay_messages_in_total{role=\"publisher\"}").await,
        400.0
    );
    relay.shutdown().await;
}

#[tokio::test]
async fn publishing_needs_the_token() {
    let relay = start(&[]).await;
    let base = ws_url(relay.local_addr(), "/ws/pub/c");
    assert_eq!(refused_status(connect(&base).await), 401);
    assert_eq!(
        refused_status(connect(&format!("{base}?token=wrong")).await),
        401
    );
    let almost = &TOKEN[..TOKEN.len() - 1];
    assert_eq!(
        refused_status(connect(&format!("{base}?token={almost}")).await),
        401
    );
    let bearer = format!("Bearer {}x", TOKEN);
    assert_eq!(
        refused_status(connect_with(&base, &[("authorization", &bearer)]).await),
        401
    );
    assert_eq!(
        metric(
            &relay,
            "kamen_relay_rejected_total{reason=\"unauthorized\"}"
        )
        .await,
        4.0
    );
    // The right token works both ways, the scheme in any case (RFC 7235).
    for scheme in ["Bearer", "bearer", "BEARER"] {
        let bearer = format!("{scheme} {TOKEN}");
        let ws = connect_with(&base, &[("authorization", &bearer)])
            .await
            .unwrap();
        drop(ws);
        wait_until("the publisher to leave", || async {
            metric(&relay, "kamen_relay_connections{role=\"publisher\"}").await == 0.0
        })
        .await;
    }
    connect(&format!("{base}?token={TOKEN}")).await.unwrap();
    relay.shutdown().await;
}

#[tokio::test]
async fn second_publisher_is_refused_with_1008() {
    let relay = start(&[]).await;
    let (mut sub, _) = subscriber(&relay, "one").await;
    let mut first = publisher(&relay, "one").await;
    let mut second = publisher(&relay, "one").await;
    let (code, reason, _) = close_frame(&mut second).await;
    assert_eq!(code, 1008);
    assert!(reason.contains("already has a publisher"), "{reason}");
    assert_eq!(
        metric(
            &relay,
            "kamen_relay_rejected_total{reason=\"publisher_busy\"}"
        )
        .await,
        1.0
    );
    // The first one is undisturbed.
    send(&mut first, frame(1)).await;
    assert!(next_text(&mut sub).await.contains("publisher_back"));
    assert_eq!(seq_of(&next_text(&mut sub).await), 1);
    relay.shutdown().await;
}

#[tokio::test]
async fn takeover_replaces_a_publisher_that_allowed_it() {
    let relay = start(&[]).await;
    let addr = relay.local_addr();
    let (mut sub, _) = subscriber(&relay, "t").await;
    let url = ws_url(addr, &format!("/ws/pub/t?token={TOKEN}&takeover=1"));
    let mut first = connect(&url).await.unwrap();
    send(&mut first, frame(1)).await;
    let mut second = publisher(&relay, "t").await;
    let (code, reason, _) = close_frame(&mut first).await;
    assert_eq!(
        (code, reason.contains("replaced")),
        (1008, true),
        "{reason}"
    );
    send(&mut second, frame(2)).await;
    let texts: Vec<String> = [
        next_text(&mut sub).await,
        next_text(&mut sub).await,
        next_text(&mut sub).await,
    ]
    .into();
    assert!(texts[0].contains("publisher_back"));
    assert_eq!((seq_of(&texts[1]), seq_of(&texts[2])), (1, 2));
    // The second publisher did not allow takeover: a third is refused.
    let mut third = connect(&url).await.unwrap();
    assert_eq!(close_frame(&mut third).await.0, 1008);
    relay.shutdown().await;

    // With --allow-takeover any publisher can be replaced.
    let relay = start(&["--allow-takeover"]).await;
    let mut first = publisher(&relay, "t").await;
    let _second = publisher(&relay, "t").await;
    assert!(close_frame(&mut first).await.1.contains("replaced"));
    relay.shutdown().await;
}

#[tokio::test]
async fn a_publisher_reconnecting_with_its_session_replaces_its_stale_connection() {
    let relay = start(&[]).await;
    let addr = relay.local_addr();
    let url = |query: &str| ws_url(addr, &format!("/ws/pub/rc?token={TOKEN}{query}"));
    let (mut sub, _) = subscriber(&relay, "rc").await;
    // A tracker whose network dropped: its connection stays open on the relay, silent.
    let mut stale = connect(&url("&session=s1")).await.unwrap();
    send(&mut stale, frame(1)).await;
    assert!(next_text(&mut sub).await.contains("publisher_back"));
    assert_eq!(seq_of(&next_text(&mut sub).await), 1);
    // Another tracker, with another session or none, is still refused.
    for other in ["&session=s2", ""] {
        let mut ws = connect(&url(other)).await.unwrap();
        let (code, reason, _) = close_frame(&mut ws).await;
        assert_eq!(code, 1008, "{other:?}");
        assert!(reason.contains("already has a publisher"), "{reason}");
    }
    // The same tracker reconnecting replaces its stale connection.
    let mut again = connect(&url("&session=s1")).await.unwrap();
    send(&mut again, frame(2)).await;
    assert_eq!(
        seq_of(&next_text(&mut sub).await),
        2,
        "no publisher_gone in between"
    );
    let (code, reason, _) = close_frame(&mut stale).await;
    assert_eq!(
        (code, reason.contains("replaced")),
        (1008, true),
        "{reason}"
    );
    send(&mut again, frame(3)).await;
    assert_eq!(seq_of(&next_text(&mut sub).await), 3);
    for (sample, value) in [
        ("kamen_relay_rejected_total{reason=\"publisher_busy\"}", 2.0),
        ("kamen_relay_closed_total{reason=\"taken_over\"}", 1.0),
    ] {
        assert_eq!(metric(&relay, sample).await, value, "{sample}");
    }
    wait_until("the stale connection to be gone", || async {
        metric(&relay, "kamen_relay_connections{role=\"publisher\"}").await == 1.0
    })
    .await;
    // A session id must be short and URL-safe.
    let too_long = "x".repeat(65);
    for bad in ["", "a%20b", "a/b", &too_long] {
        let status = refused_status(connect(&url(&format!("&session={bad}"))).await);
        assert_eq!(status, 400, "{bad:?}");
    }
    assert_eq!(
        metric(&relay, "kamen_relay_rejected_total{reason=\"bad_session\"}").await,
        4.0
    );
    relay.shutdown().await;
}

#[tokio::test]
async fn invalid_messages_are_refused_counted_and_never_forwarded() {
    let relay = start(&[]).await;
    let valid = frame(7);
    let cases: Vec<(&str, Message, u16, &str)> = vec![
        (
            "too_large",
            Message::text(format!("{{\"pad\":\"{}\"}}", "x".repeat(20_000))),
            1008,
            "larger",
        ),
        ("json", Message::text("{\"v\":1,"), 1007, "JSON"),
        (
            "json",
            Message::text(valid.replace("0.2", "NaN")),
            1007,
            "JSON",
        ),
        (
            "schema",
            Message::text(valid.replace("\"seq\":7", "\"seq\":\"7\"")),
            1007,
            "schema",
        ),
        (
            "version",
            Message::text(valid.replace("\"v\":1", "\"v\":2")),
            1008,
            "version",
        ),
        (
            "range",
            Message::text(valid.replace("\"blink_l\":0.2", "\"blink_l\":1.5")),
            1007,
            "eyes.blink_l",
        ),
        (
            "range",
            Message::text(valid.replace("\"yaw\":0.1", "\"yaw\":1e300")),
            1007,
            "head.yaw",
        ),
        (
            "binary",
            Message::binary(valid.clone().into_bytes()),
            1003,
            "binary",
        ),
        // The wire format's promises, to the letter: one value per key at any depth, unknown
        // fields bounded like known ones, no `type` that would pass for a control message.
        (
            "duplicate_key",
            Message::text(valid.replace("\"open\":0.7", "\"open\":5,\"open\":0.7")),
            1007,
            "duplicate key `mouth.open`",
        ),
        (
            "range",
            Message::text(valid.replacen(
                '{',
                &format!("{{\"note\":\"{}\\u0007\",", "x".repeat(5000)),
                1,
            )),
            1007,
            "`note`: 5001 bytes",
        ),
        (
            "range",
            Message::text(valid.replacen('{', "{\"note\":\"bell\\u0007\",", 1)),
            1007,
            "control characters",
        ),
        (
            "reserved_type",
            Message::text(valid.replacen('{', "{\"type\":\"publisher_gone\",", 1)),
            1008,
            "top-level `type`",
        ),
        (
            "structure",
            Message::text(valid.replacen('{', "{\"deep\":[[[[[[[[[1]]]]]]]]],", 1)),
            1007,
            "nested deeper",
        ),
    ];
    let (mut sub, _) = subscriber(&relay, "bad").await;
    for (reason, message, code, says) in cases {
        let mut publisher = publisher(&relay, "bad").await;
        send(&mut publisher, valid.clone()).await;
        publisher.send(message).await.unwrap();
        let (got_code, got_reason, _) = close_frame(&mut publisher).await;
        assert_eq!(got_code, code, "{reason}: {got_reason}");
        assert!(got_reason.contains(says), "{reason}: {got_reason}");
        // The subscriber sees back, the valid frame, gone — nothing of the bad message.
        assert!(next_text(&mut sub).await.contains("publisher_back"));
        assert_eq!(next_text(&mut sub).await, valid);
        assert!(
            next_text(&mut sub).await.contains("publisher_gone"),
            "{reason}"
        );
    }
    let rejected = |r: &str| format!("kamen_relay_rejected_total{{reason=\"{r}\"}}");
    for (reason, n) in [
        ("too_large", 1.0),
        ("json", 2.0),
        ("schema", 1.0),
        ("version", 1.0),
        ("range", 4.0),
        ("binary", 1.0),
        ("duplicate_key", 1.0),
        ("reserved_type", 1.0),
        ("structure", 1.0),
    ] {
        assert_eq!(metric(&relay, &rejected(reason)).await, n, "{reason}");
    }
    assert_eq!(
        metric(&relay, "kamen_relay_messages_in_total{role=\"publisher\"}").await,
        13.0
    );
    relay.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flood_is_capped_at_the_publish_rate() {
    let relay = start(&["--max-publish-rate", "200", "--subscriber-queue", "1024"]).await;
    let (mut sub, _) = subscriber(&relay, "flood").await;
    let mut publisher = publisher(&relay, "flood").await;
    assert!(next_text(&mut sub).await.contains("publisher_back"));
    let started = Instant::now();
    let sent = 2000u64;
    for seq in 0..sent {
        publisher.feed(Message::text(frame(seq))).await.unwrap();
    }
    publisher.flush().await.unwrap();
    // Everything sent was either forwarded or dropped for the rate.
    wait_until("every flooded message to be accounted for", || async {
        let forwarded = metric(&relay, "kamen_relay_messages_in_total{role=\"publisher\"}").await;
        let dropped = metric(&relay, "kamen_relay_dropped_total{reason=\"rate_limit\"}").await;
        forwarded + dropped == sent as f64
    })
    .await;
    let elapsed = started.elapsed().as_secs_f64();
    let forwarded = metric(&relay, "kamen_relay_messages_in_total{role=\"publisher\"}").await;
    // A burst of a quarter second, then the rate.
    let allowed = 50.0 + 200.0 * elapsed;
    assert!(
        forwarded <= allowed + 1.0,
        "{forwarded} forwarded in {elapsed:.2} s"
    );
    assert!(forwarded >= 50.0, "{forwarded}");
    // The publisher stays connected and what passed reaches the subscriber in order.
    let mut last = None;
    for _ in 0..forwarded as usize {
        let seq = seq_of(&next_text(&mut sub).await);
        assert!(last.is_none_or(|l| seq > l));
        last = Some(seq);
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    send(&mut publisher, frame(sent)).await;
    assert_eq!(seq_of(&next_text(&mut sub).await), sent);
    relay.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_slow_subscriber_skips_to_the_latest_while_others_get_every_frame() {
    let relay = start(&[
        "--max-publish-rate",
        "100000",
        "--slow-subscriber-timeout",
        "20s",
    ])
    .await;
    let mut slow = stalled_subscriber(&relay, "lag").await;
    let (mut reader, _) = subscriber(&relay, "lag").await;
    let mut publisher = publisher(&relay, "lag").await;
    assert!(next_text(&mut reader).await.contains("publisher_back"));
    // Lockstep with the reader, so it keeps up; `slow` reads nothing meanwhile and its socket
    // fills (7 MB is more than the kernel buffers of one connection on loopback).
    let total = 600;
    for seq in 0..total {
        send(&mut publisher, big_frame(seq, 12_000)).await;
        assert_eq!(
            seq_of(&next_text(&mut reader).await),
            seq,
            "the reader lost a frame"
        );
    }
    // Now `slow` reads: the welcome, the frames that were already on their way, then straight
    // to the newest one — what fell out of its queue is counted, not buffered.
    assert!(next_text(&mut slow).await.contains("welcome"));
    assert!(next_text(&mut slow).await.contains("publisher_back"));
    let mut seen = Vec::new();
    while seen.last() != Some(&(total - 1)) {
        seen.push(seq_of(&next_text(&mut slow).await));
    }
    assert!(seen.windows(2).all(|w| w[0] < w[1]), "in order");
    let lagged = metric(&relay, "kamen_relay_dropped_total{reason=\"lagged\"}").await;
    assert!(lagged > 0.0, "the slow subscriber must have lost frames");
    assert_eq!(
        seen.len() as f64 + lagged,
        total as f64,
        "every frame delivered or counted"
    );
    relay.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_subscriber_that_stops_reading_is_closed_after_the_timeout() {
    let relay = start(&[
        "--max-publish-rate",
        "100000",
        "--slow-subscriber-timeout",
        "300ms",
    ])
    .await;
    let stalled = stalled_subscriber(&relay, "stall").await;
    let (mut reader, _) = subscriber(&relay, "stall").await;
    let mut publisher = publisher(&relay, "stall").await;
    assert!(next_text(&mut reader).await.contains("publisher_back"));
    let mut seq = 0;
    while metric(
        &relay,
        "kamen_relay_closed_total{reason=\"slow_subscriber\"}",
    )
    .await
        < 1.0
    {
        for _ in 0..50 {
            send(&mut publisher, big_frame(seq, 12_000)).await;
            assert_eq!(
                seq_of(&next_text(&mut reader).await),
                seq,
                "the reader lost a frame"
            );
            seq += 1;
        }
        assert!(seq < 20_000, "the stalled subscriber was never closed");
    }
    wait_until("only the reader left", || async {
        metric(&relay, "kamen_relay_connections{role=\"subscriber\"}").await == 1.0
    })
    .await;
    drop(stalled);
    relay.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_publisher_that_stops_reading_is_counted_as_idle_not_as_a_slow_subscriber() {
    let relay = start(&[
        "--ping-interval",
        "100ms",
        "--idle-timeout",
        "60s",
        "--slow-subscriber-timeout",
        "300ms",
    ])
    .await;
    let path = format!("/ws/pub/deaf?token={TOKEN}");
    let mut deaf = stalled_client(&relay, &path).await;
    // The relay answers every ping with a pong; unread, they fill this socket until the relay's
    // own pings cannot be written.
    let ping = Message::Ping(vec![7; 125].into());
    for _ in 0..2000 {
        let mut sent = true;
        for _ in 0..100 {
            sent &= deaf.feed(ping.clone()).await.is_ok();
        }
        if !sent || deaf.flush().await.is_err() {
            break;
        }
        if metric(&relay, "kamen_relay_closed_total{reason=\"idle_timeout\"}").await > 0.0 {
            break;
        }
    }
    wait_until("the deaf publisher to be closed", || async {
        metric(&relay, "kamen_relay_connections{role=\"publisher\"}").await == 0.0
    })
    .await;
    let closed = |r: &str| format!("kamen_relay_closed_total{{reason=\"{r}\"}}");
    assert_eq!(metric(&relay, &closed("idle_timeout")).await, 1.0);
    assert_eq!(metric(&relay, &closed("slow_subscriber")).await, 0.0);
    relay.shutdown().await;
}

#[tokio::test]
async fn a_late_joiner_gets_the_latest_frame_at_once() {
    let relay = start(&[]).await;
    let mut publisher = publisher(&relay, "late").await;
    for seq in 1..=3 {
        send(&mut publisher, frame(seq)).await;
    }
    wait_until("three frames in", || async {
        metric(&relay, "kamen_relay_messages_in_total{role=\"publisher\"}").await == 3.0
    })
    .await;
    let (mut sub, welcome) = subscriber(&relay, "late").await;
    assert_eq!(welcome["publisher"], true);
    assert_eq!(welcome["channel"], "late");
    assert_eq!(seq_of(&next_text(&mut sub).await), 3);
    send(&mut publisher, frame(4)).await;
    assert_eq!(seq_of(&next_text(&mut sub).await), 4);
    relay.shutdown().await;
}

#[tokio::test]
async fn subscribers_hear_when_the_publisher_goes_and_comes_back() {
    let relay = start(&[]).await;
    let (mut sub, welcome) = subscriber(&relay, "gb").await;
    assert_eq!(welcome["publisher"], false);
    for round in 0..2 {
        let mut publisher = publisher(&relay, "gb").await;
        let back: serde_json::Value = serde_json::from_str(&next_text(&mut sub).await).unwrap();
        assert_eq!(
            (back["type"].as_str(), back["channel"].as_str()),
            (Some("publisher_back"), Some("gb"))
        );
        send(&mut publisher, frame(round)).await;
        assert_eq!(seq_of(&next_text(&mut sub).await), round);
        publisher.close(None).await.unwrap();
        let gone: serde_json::Value = serde_json::from_str(&next_text(&mut sub).await).unwrap();
        assert_eq!(gone["type"], "publisher_gone");
    }
    assert_eq!(
        metric(&relay, "kamen_relay_channel_publisher{channel=\"gb\"}").await,
        0.0
    );
    assert_eq!(
        metric(&relay, "kamen_relay_channel_subscribers{channel=\"gb\"}").await,
        1.0
    );
    relay.shutdown().await;
}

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
async fn legacy_mode_broadcasts_everything_to_everyone_like_the_thesis() {
    let relay = start(&["--legacy"]).await;
    let url = ws_url(relay.local_addr(), "/");
    let mut clients = Vec::new();
    for _ in 0..3 {
        clients.push(connect(&url).await.unwrap());
    }
    wait_until("three legacy clients", || async {
        metric(&relay, "kamen_relay_connections{role=\"legacy\"}").await == 3.0
    })
    .await;
    // No token, no validation: any text from anyone reaches everyone, the sender included.
    send(&mut clients[0], "{\"gap\": 0.1, \"anything\": true}").await;
    send(&mut clients[2], "not even json").await;
    for client in &mut clients {
        assert_eq!(
            next_text(client).await,
            "{\"gap\": 0.1, \"anything\": true}"
        );
        assert_eq!(next_text(client).await, "not even json");
    }
    // The checked endpoints still work beside it.
    let (_sub, _) = subscriber(&relay, "default").await;
    relay.shutdown().await;

    // Without --legacy there is no websocket on `/`.
    let relay = start(&[]).await;
    assert_eq!(
        refused_status(connect(&ws_url(relay.local_addr(), "/")).await),
        404
    );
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
async fn shutdown_closes_every_websocket_with_going_away() {
    let relay = start(&[]).await;
    let (mut sub, _) = subscriber(&relay, "bye").await;
    let mut publisher = publisher(&relay, "bye").await;
    let stop = tokio::spawn(relay.shutdown());
    for ws in [&mut sub, &mut publisher] {
        let (code, reason, _) = close_frame(ws).await;
        assert_eq!((code, reason.as_str()), (1001, "server shutting down"));
    }
    tokio::time::timeout(WAIT, stop).await.unwrap().unwrap();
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
