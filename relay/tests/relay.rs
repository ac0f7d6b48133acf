//! The relay's channel rules (publishers, subscribers, messages, queues), each checked with real
//! websocket clients against a relay in this process; the HTTP surface is in `http.rs`.

mod common;

use std::time::{Duration, Instant};

use common::*;
use futures_util::SinkExt;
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
        .map(|ws| read_after_back(ws, 400))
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
