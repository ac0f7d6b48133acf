//! Relays as a cluster through a real nats-server (Debian's 2.9, started by each test on a
//! random loopback port with JetStream in a scratch directory): the real `kamen-relay` binaries,
//! real websocket clients.

mod common;

use std::time::{Duration, Instant};

use common::*;
use futures_util::{SinkExt, StreamExt};
use tokio_tungstenite::tungstenite::Message;

/// Short leases, so that a killed relay's channel frees within the test's patience.
const TTL: &str = "2s";

fn cluster_member(nats: &NatsServer, extra: &[&str]) -> RelayProcess {
    cluster_member_at(&nats.url(), extra)
}

fn cluster_member_at(url: &str, extra: &[&str]) -> RelayProcess {
    let mut args = vec![
        "--nats",
        url,
        "--nats-lease-ttl",
        TTL,
        "--max-publish-rate",
        "100000",
    ];
    args.extend_from_slice(extra);
    RelayProcess::start_logging(&args, "info")
}

fn three(nats: &NatsServer) -> [RelayProcess; 3] {
    [(); 3].map(|()| cluster_member(nats, &[]))
}

async fn publisher_with(relay: &impl Target, channel: &str, query: &str) -> Ws {
    let url = ws_url(
        relay.addr(),
        &format!("/ws/pub/{channel}?token={TOKEN}{query}"),
    );
    connect(&url).await.expect("publisher connects")
}

/// The next message that is not a frame of `seq` below `from` (for streams being drained).
async fn next_json(ws: &mut Ws) -> serde_json::Value {
    serde_json::from_str(&next_text(ws).await).unwrap()
}

/// Whether a subscriber receives nothing for `quiet` (pings aside).
async fn hears_nothing(ws: &mut Ws, quiet: Duration) -> Result<(), String> {
    let until = Instant::now() + quiet;
    loop {
        match tokio::time::timeout_at(until.into(), ws.next()).await {
            Err(_) => return Ok(()),
            Ok(Some(Ok(Message::Text(text)))) => return Err(text.to_string()),
            Ok(Some(Ok(_))) => continue,
            Ok(other) => return Err(format!("{other:?}")),
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn subscribers_on_every_relay_get_every_frame_in_order() {
    let nats = NatsServer::start(&[]);
    // Queues long enough that no subscriber skips a frame of the burst.
    let relays = [(); 3].map(|()| cluster_member(&nats, &["--subscriber-queue", "1024"]));
    let mut subs = Vec::new();
    for relay in &relays {
        for _ in 0..2 {
            let (ws, welcome) = subscriber(relay, "talk").await;
            assert_eq!(welcome["publisher"], false);
            subs.push(ws);
        }
    }
    let mut publisher = publisher(&relays[0], "talk").await;
    for relay in &relays[1..] {
        wait_until("the other relays to see the publisher", || async {
            let (_, health) = http_text(relay.addr, "/healthz").await;
            let health: serde_json::Value = serde_json::from_str(&health).unwrap();
            assert_eq!(
                (&health["status"], &health["nats"]["connected"]),
                (&"ok".into(), &true.into())
            );
            health["channels"][0]["remote_publisher"] == true
        })
        .await;
    }
    let sent: Vec<String> = (0..300)
        .map(|seq| frame(seq).replacen('{', "{ \"extra\": [1, 2],  ", 1))
        .collect();
    let readers: Vec<_> = subs
        .into_iter()
        .map(|ws| read_after_back(ws, 300))
        .collect();
    for text in &sent {
        send(&mut publisher, text.clone()).await;
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    for reader in readers {
        assert_eq!(
            reader.await.unwrap(),
            sent,
            "every frame, in order, byte for byte"
        );
    }
    let forwarded = metric(&relays[0], "kamen_relay_nats_forwarded_total").await;
    assert_eq!(forwarded, 300.0);
    for relay in &relays[1..] {
        assert_eq!(
            metric(relay, "kamen_relay_nats_received_total").await,
            300.0
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_publisher_per_channel_across_the_cluster() {
    let nats = NatsServer::start(&[]);
    let [a, b, c] = three(&nats);
    let (mut watcher, _) = subscriber(&b, "solo").await;
    let mut first = publisher(&a, "solo").await;
    assert_eq!(next_json(&mut watcher).await["type"], "publisher_back");
    send(&mut first, frame(1)).await;
    assert_eq!(seq_of(&next_text(&mut watcher).await), 1);
    // A second publisher on another relay, or on the same one, is refused with the reason.
    for relay in [&c, &b, &a] {
        let mut second = publisher(relay, "solo").await;
        let (code, reason, _) = close_frame(&mut second).await;
        assert_eq!(code, 1008);
        assert!(reason.contains("already has a publisher"), "{reason}");
    }
    let busy = "kamen_relay_rejected_total{reason=\"publisher_busy\"}";
    assert_eq!(metric(&c, busy).await, 1.0);
    // The first one is undisturbed; once it leaves, a publisher on C is accepted at once.
    send(&mut first, frame(2)).await;
    assert_eq!(seq_of(&next_text(&mut watcher).await), 2);
    first.close(None).await.unwrap();
    assert_eq!(next_json(&mut watcher).await["type"], "publisher_gone");
    let mut next = publisher(&c, "solo").await;
    assert_eq!(next_json(&mut watcher).await["type"], "publisher_back");
    send(&mut next, frame(3)).await;
    assert_eq!(seq_of(&next_text(&mut watcher).await), 3);
    drop(next);
    assert_eq!(next_json(&mut watcher).await["type"], "publisher_gone");

    // Takeover across relays: `?takeover=1` on A, replaced from C.
    let mut open = publisher_with(&a, "solo", "&takeover=1").await;
    assert_eq!(next_json(&mut watcher).await["type"], "publisher_back");
    send(&mut open, frame(10)).await;
    assert_eq!(seq_of(&next_text(&mut watcher).await), 10);
    let mut taker = publisher(&c, "solo").await;
    let (code, reason, _) = close_frame(&mut open).await;
    assert_eq!(code, 1008);
    assert!(
        reason.contains("replaced by a publisher on another relay"),
        "{reason}"
    );
    send(&mut taker, frame(11)).await;
    // The watcher may hear a repeated "back" (skipped) but never the replaced one's frames.
    assert_eq!(seq_of(&next_text(&mut watcher).await), 11);
    drop(taker);
    assert_eq!(next_json(&mut watcher).await["type"], "publisher_gone");

    // A tracker back through another relay with its session replaces its stale connection.
    let mut stale = publisher_with(&a, "solo", "&session=s1").await;
    assert_eq!(next_json(&mut watcher).await["type"], "publisher_back");
    let mut other = publisher_with(&c, "solo", "&session=s2").await;
    assert_eq!(close_frame(&mut other).await.0, 1008);
    let mut again = publisher_with(&c, "solo", "&session=s1").await;
    let (code, reason, _) = close_frame(&mut stale).await;
    assert_eq!(
        (code, reason.contains("replaced")),
        (1008, true),
        "{reason}"
    );
    send(&mut again, frame(20)).await;
    assert_eq!(seq_of(&next_text(&mut watcher).await), 20);
    assert_eq!(metric(&a, "kamen_relay_leases_lost_total").await, 2.0);

    // --allow-takeover on a relay lets its publishers replace any.
    let forcing = cluster_member(&nats, &["--allow-takeover"]);
    let _forced = publisher(&forcing, "solo").await;
    let (code, reason, _) = close_frame(&mut again).await;
    assert_eq!(code, 1008, "{reason}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_late_joiner_on_any_relay_gets_the_latest_frame() {
    let nats = NatsServer::start(&[]);
    let [a, b, c] = three(&nats);
    let mut publisher = publisher(&a, "late").await;
    for seq in 1..=3 {
        send(&mut publisher, frame(seq)).await;
    }
    wait_until("three frames forwarded", || async {
        metric(&a, "kamen_relay_nats_forwarded_total").await == 3.0
    })
    .await;
    let (mut sub, welcome) = subscriber(&b, "late").await;
    assert_eq!(welcome["publisher"], true, "{welcome}");
    assert_eq!(
        seq_of(&next_text(&mut sub).await),
        3,
        "the latest frame at once"
    );
    send(&mut publisher, frame(4)).await;
    assert_eq!(seq_of(&next_text(&mut sub).await), 4);
    // After the publisher left, a newcomer elsewhere still sees the last pose.
    drop(publisher);
    assert_eq!(next_json(&mut sub).await["type"], "publisher_gone");
    let (mut after, welcome) = subscriber(&c, "late").await;
    assert_eq!(welcome["publisher"], false, "{welcome}");
    assert_eq!(seq_of(&next_text(&mut after).await), 4);
    hears_nothing(&mut after, Duration::from_millis(300))
        .await
        .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn frames_resume_everywhere_after_nats_restarts() {
    let mut nats = NatsServer::start(&[]);
    let [a, b, c] = three(&nats);
    let mut subs = Vec::new();
    for relay in [&a, &b, &c] {
        subs.push(subscriber(relay, "live").await.0);
    }
    let tracker = publisher(&a, "live").await;
    // A tracker at 50 Hz, for the whole test; it must never be disconnected.
    let streaming = tokio::spawn(async move {
        let mut publisher = tracker;
        for seq in 0.. {
            if publisher.send(Message::text(frame(seq))).await.is_err() {
                return seq;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        unreachable!()
    });
    let mut last = [0u64; 3];
    let read_until = async |ws: &mut Ws, beyond: u64| loop {
        let text = next_text(ws).await;
        if text.contains("\"seq\"") && seq_of(&text) > beyond {
            return seq_of(&text);
        }
    };
    for (i, ws) in subs.iter_mut().enumerate() {
        last[i] = read_until(ws, 10).await;
    }
    nats.kill();
    wait_until("A to notice", || async {
        metric(&a, "kamen_relay_nats_connected").await == 0.0
    })
    .await;
    let (_, health) = http_text(a.addr, "/healthz").await;
    assert!(health.contains("\"status\":\"degraded\""), "{health}");
    // A's own subscriber keeps getting its own publisher's frames meanwhile.
    let during = read_until(&mut subs[0], last[0] + 25).await;
    nats.restart();
    for (i, ws) in subs.iter_mut().enumerate() {
        last[i] = read_until(ws, during + 10).await;
    }
    assert!(
        !streaming.is_finished(),
        "the publisher was never disconnected"
    );
    for relay in [&a, &b, &c] {
        let (_, health) = http_text(relay.addr, "/healthz").await;
        assert!(health.contains("\"status\":\"ok\""), "{health}");
        assert_eq!(
            metric(relay, "kamen_relay_nats_disconnects_total").await,
            1.0
        );
        let log = relay.log();
        assert_eq!(
            log.matches("lost the connection to NATS").count(),
            1,
            "{log}"
        );
        assert_eq!(log.matches("reconnected to NATS").count(), 1, "{log}");
    }
    assert!(
        metric(
            &a,
            "kamen_relay_nats_dropped_total{reason=\"disconnected\"}"
        )
        .await
            > 0.0
    );
    // The lease survived: a second publisher is still refused.
    let mut second = publisher(&c, "live").await;
    assert_eq!(close_frame(&mut second).await.0, 1008);
    streaming.abort();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_relay_leaves_the_others_serving_and_its_lease_expires() {
    let nats = NatsServer::start(&[]);
    let [a, mut b, c] = three(&nats);
    let (mut on_a, _) = subscriber(&a, "x").await;
    let (mut on_c, _) = subscriber(&c, "x").await;
    let (mut y_on_a, _) = subscriber(&a, "y").await;
    let mut x = publisher(&a, "x").await;
    let mut y = publisher(&b, "y").await;
    send(&mut y, frame(1)).await;
    assert_eq!(next_json(&mut y_on_a).await["type"], "publisher_back");
    assert_eq!(seq_of(&next_text(&mut y_on_a).await), 1);
    for ws in [&mut on_a, &mut on_c] {
        assert_eq!(next_json(ws).await["type"], "publisher_back");
    }
    b.kill();
    let killed = Instant::now();
    // Channel x (published on A) carries on for subscribers on A and C.
    for seq in 2..12 {
        send(&mut x, frame(seq)).await;
        for ws in [&mut on_a, &mut on_c] {
            assert_eq!(seq_of(&next_text(ws).await), seq);
        }
    }
    // y's publisher died with B: while its lease lives, y stays taken; once it expired, the
    // subscribers hear "gone" and a new publisher anywhere is accepted.
    let mut early = publisher(&c, "y").await;
    assert_eq!(close_frame(&mut early).await.0, 1008);
    assert_eq!(next_json(&mut y_on_a).await["type"], "publisher_gone");
    let gone_after = killed.elapsed();
    let mut successor = loop {
        let mut ws = publisher(&c, "y").await;
        if hears_nothing(&mut ws, Duration::from_millis(200))
            .await
            .is_ok()
        {
            break ws;
        }
        assert!(
            killed.elapsed() < Duration::from_secs(8),
            "the lease never expired"
        );
    };
    let free_after = killed.elapsed();
    eprintln!("B killed: gone after {gone_after:?}, channel free after {free_after:?}");
    assert!(
        free_after < Duration::from_secs(4),
        "TTL 2 s: {free_after:?}"
    );
    send(&mut successor, frame(50)).await;
    assert_eq!(next_json(&mut y_on_a).await["type"], "publisher_back");
    assert_eq!(seq_of(&next_text(&mut y_on_a).await), 50);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_input_never_crosses_a_relay() {
    let nats = NatsServer::start(&[]);
    let [a, b, c] = three(&nats);
    let (mut sub, _) = subscriber(&b, "bad").await;
    let mut publisher = publisher(&a, "bad").await;
    assert_eq!(next_json(&mut sub).await["type"], "publisher_back");
    send(&mut publisher, frame(1)).await;
    assert_eq!(seq_of(&next_text(&mut sub).await), 1);
    // Refused at A: never forwarded.
    let duplicate = frame(2).replace("\"open\":0.2", "\"open\":5,\"open\":0.2");
    send(&mut publisher, duplicate).await;
    assert_eq!(close_frame(&mut publisher).await.0, 1007);
    assert_eq!(next_json(&mut sub).await["type"], "publisher_gone");
    // Another NATS client publishing straight to the channel's subjects: B checks again.
    let rogue = async_nats::connect(nats.url()).await.unwrap();
    let mut headers = async_nats::HeaderMap::new();
    headers.insert("Kamen-Publisher", "someone-1");
    let subject = "$KV.kamen_latest.bad";
    let bad_frames = [
        "not json".to_owned(),
        frame(3).replace("\"open\":0.3", "\"open\":0.3,\"open\":9"),
        frame(4).replacen('{', "{\"type\":\"publisher_gone\",", 1),
        frame(5).replacen('{', &format!("{{\"x\":\"{}\",", "y".repeat(5000)), 1),
        frame(6).replace("\"blink_l\":0.2", "\"blink_l\":7"),
    ];
    for text in &bad_frames {
        let payload = text.clone().into_bytes().into();
        rogue
            .publish_with_headers(subject, headers.clone(), payload)
            .await
            .unwrap();
    }
    // Valid, but without a publisher's id; and presence messages that are not ours.
    rogue
        .publish(subject, frame(7).into_bytes().into())
        .await
        .unwrap();
    for junk in [
        "{\"event\":\"back\"}",
        "gone",
        "{\"event\":\"left\",\"publisher\":\"x\"}",
    ] {
        rogue
            .publish("kamen.presence.bad", junk.into())
            .await
            .unwrap();
    }
    rogue.flush().await.unwrap();
    hears_nothing(&mut sub, Duration::from_millis(500))
        .await
        .unwrap();
    let rejected = |reason: &str| format!("kamen_relay_nats_rejected_total{{reason=\"{reason}\"}}");
    for (reason, n) in [
        ("json", 1.0),
        ("duplicate_key", 1.0),
        ("reserved_type", 1.0),
        ("range", 2.0),
        ("no_publisher", 1.0),
        ("presence", 3.0),
    ] {
        assert_eq!(metric(&b, &rejected(reason)).await, n, "{reason}");
    }
    assert_eq!(
        b.log().matches("NATS delivered").count(),
        1,
        "logged once: {}",
        b.log()
    );
    // A late joiner on B gets the last valid frame; on C, whose link reads the bucket, where
    // the junk is now the latest message, nothing.
    let (mut late, _) = subscriber(&b, "bad").await;
    assert_eq!(seq_of(&next_text(&mut late).await), 1);
    let (mut late, _) = subscriber(&c, "bad").await;
    hears_nothing(&mut late, Duration::from_millis(300))
        .await
        .unwrap();
    assert_eq!(metric(&c, &rejected("no_publisher")).await, 1.0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_token_is_required_on_every_relay() {
    let nats = NatsServer::start(&[]);
    let relays = three(&nats);
    for relay in &relays {
        let base = ws_url(relay.addr, "/ws/pub/t");
        assert_eq!(refused_status(connect(&base).await), 401);
        let wrong = format!("{base}?token={}x", TOKEN);
        assert_eq!(refused_status(connect(&wrong).await), 401);
        let bearer = format!("bearer {TOKEN}");
        let mut ws = connect_with(&base, &[("authorization", &bearer)])
            .await
            .unwrap();
        ws.close(None).await.unwrap();
        while ws.next().await.is_some() {}
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn nats_is_needed_at_start_unless_optional_and_then_joined_later() {
    let free = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = free.local_addr().unwrap().port();
    drop(free);
    let url = format!("nats://127.0.0.1:{port}");
    let (status, stderr) = run_to_failure(&["--port", "0", "--nats", &url]);
    assert_eq!(status.code(), Some(1), "{stderr}");
    let lines: Vec<&str> = stderr.lines().collect();
    assert_eq!(lines.len(), 1, "{stderr}");
    assert!(
        lines[0].starts_with("kamen-relay: error: cannot connect to NATS at "),
        "{stderr}"
    );

    let alone = cluster_member_at(&url, &["--nats-optional"]);
    let (_, health) = http_text(alone.addr, "/healthz").await;
    assert!(health.contains("\"status\":\"degraded\""), "{health}");
    // Serves its own publisher and subscribers meanwhile.
    let (mut sub, _) = subscriber(&alone, "solo").await;
    let mut tracker = publisher(&alone, "solo").await;
    send(&mut tracker, frame(1)).await;
    assert_eq!(next_json(&mut sub).await["type"], "publisher_back");
    assert_eq!(seq_of(&next_text(&mut sub).await), 1);
    // NATS comes up: the relay joins, takes its publisher's lease and forwards.
    let nats = NatsServer::start_on(port, &[]);
    wait_until("the relay to join", || async {
        let (_, health) = http_text(alone.addr, "/healthz").await;
        health.contains("\"status\":\"ok\"")
    })
    .await;
    let other = cluster_member(&nats, &[]);
    let mut second = publisher(&other, "solo").await;
    assert_eq!(
        close_frame(&mut second).await.0,
        1008,
        "the lease was taken"
    );
    let (mut remote, welcome) = subscriber(&other, "solo").await;
    assert_eq!(welcome["publisher"], true);
    send(&mut tracker, frame(2)).await;
    let text = next_text(&mut remote).await;
    let text = if text.contains("\"seq\":1,") {
        next_text(&mut remote).await
    } else {
        text
    };
    assert_eq!(seq_of(&text), 2);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn nats_authentication_is_used_and_its_failure_is_one_line() {
    let nats = NatsServer::start(&["--auth", "nats-secret"]);
    let url = nats.url();
    let (status, stderr) = run_to_failure(&["--port", "0", "--nats", &url]);
    assert_eq!(status.code(), Some(1), "{stderr}");
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(
        stderr.contains("cannot connect to NATS at") && stderr.contains("authorization violation"),
        "{stderr}"
    );
    // Credentials in a URL are used, and never shown.
    let with_wrong = format!("nats://wrong-secret@127.0.0.1:{}", nats.port);
    let (_, stderr) = run_to_failure(&["--port", "0", "--nats", &with_wrong]);
    assert!(
        stderr.contains("nats://***@127.0.0.1") && !stderr.contains("wrong-secret"),
        "{stderr}"
    );
    let a = cluster_member(&nats, &["--nats-token", "nats-secret"]);
    let b = cluster_member_at(&format!("nats://nats-secret@127.0.0.1:{}", nats.port), &[]);
    let (mut sub, welcome) = subscriber(&b, "auth").await;
    assert_eq!(welcome["publisher"], false);
    let mut publisher = publisher(&a, "auth").await;
    send(&mut publisher, frame(1)).await;
    let first = next_text(&mut sub).await;
    assert!(first.contains("publisher_back"), "{first}");
    assert_eq!(seq_of(&next_text(&mut sub).await), 1);
}
