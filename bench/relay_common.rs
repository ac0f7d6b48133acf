//! The load generator shared by the relay benchmarks (`relay_fanout.rs`, `relay_cluster.rs`):
//! one publisher at a fixed rate, N websocket subscribers, latency from each frame's own `t_us`
//! to its arrival, loss, order, CPU and memory of the servers, and a stall probe.
//!
//! Subscribers run on `client_threads` current-thread runtimes (one core each at most), the
//! publisher on its own thread. Latency is measured from the frame's `t_us`, set just before the
//! publisher sends it, to its arrival at each subscriber, both in this process.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Context, bail};
use futures_util::{SinkExt, StreamExt};
use kamen_protocol::{ARKIT_BLENDSHAPES, Brows, Eyes, FaceFrame, Head, Legacy, Mouth, Visemes};
use tokio::sync::watch;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::protocol::WebSocketConfig;

#[path = "relay_procs.rs"]
mod procs;
use procs::{cpu_ticks, machine_ticks, ticks_per_second, vm_hwm_kib};
pub use procs::{free_port, stop, wait_for_port};

/// Measured frames have `seq` from here on; warm-up frames are below.
pub const FIRST_MEASURED: u64 = 1_000_000;
pub const TOKEN: &str = "bench-token";
/// Latency bound a server must hold (with no loss) to "hold" a given N.
pub const P99_BOUND_MS: f64 = 10.0;

/// How each run is driven (flattened into each benchmark's command line).
#[derive(clap::Args)]
pub struct RunArgs {
    /// Measured seconds per run.
    #[arg(long, default_value_t = 10)]
    pub seconds: u64,
    /// Publisher rate (frames per second).
    #[arg(long, default_value_t = 60)]
    pub rate: u64,
    /// Threads the subscribers are spread over (each at most one core).
    #[arg(long, default_value_t = 1)]
    pub client_threads: usize,
    /// Ignored: cargo passes `--bench` to bench targets.
    #[arg(long, hide = true)]
    pub bench: bool,
}

/// One measured run: who subscribes where, who publishes where, whose CPU to count.
pub struct Plan {
    /// One websocket URL per subscriber.
    pub subscribers: Vec<String>,
    pub publisher: String,
    /// The servers' processes (relays, nats-server), for CPU and memory.
    pub pids: Vec<u32>,
    pub rate: u64,
    pub seconds: u64,
    pub client_threads: usize,
}

pub struct Outcome {
    /// Per subscriber, in the order of [`Plan::subscribers`].
    pub results: Vec<SubscriberResult>,
    /// CPU seconds of each of [`Plan::pids`] during the measured phase.
    pub cpu_s: Vec<f64>,
    pub peak_rss_kib: Vec<u64>,
    pub wall_s: f64,
    /// This process (subscribers, publisher, probe), 100 % = one core.
    pub loadgen_cpu_pct: f64,
    /// Everything else on the machine meanwhile.
    pub other_cpu_pct: f64,
    pub steal_cpu_pct: f64,
    /// How late the probe woke, microseconds, sorted.
    pub stalls: Vec<u32>,
    pub frames: u64,
    pub frame_bytes: usize,
}

pub struct SubscriberResult {
    pub received: u64,
    pub out_of_order: u64,
    pub latencies_us: Vec<u32>,
    /// The server closed it (e.g. as a slow subscriber): what it did not get is lost.
    pub closed: bool,
}

impl Outcome {
    pub fn share_pct(&self, cpu_s: f64) -> f64 {
        (cpu_s / self.wall_s * 1000.0).round() / 10.0
    }

    /// Latency, loss and order over the subscribers `which` selects, as JSON fields.
    pub fn delivery(&self, which: impl Fn(usize) -> bool) -> serde_json::Value {
        let picked: Vec<&SubscriberResult> = self
            .results
            .iter()
            .enumerate()
            .filter(|(i, _)| which(*i))
            .map(|(_, r)| r)
            .collect();
        let expected = self.frames * picked.len() as u64;
        let received: u64 = picked.iter().map(|r| r.received).sum();
        let mut latencies: Vec<u32> = picked
            .iter()
            .flat_map(|r| r.latencies_us.iter().copied())
            .collect();
        latencies.sort_unstable();
        let pct = |p| percentile_ms(&latencies, p);
        serde_json::json!({
            "subscribers": picked.len(),
            "expected": expected,
            "received": received,
            "lost": expected - received.min(expected),
            "out_of_order": picked.iter().map(|r| r.out_of_order).sum::<u64>(),
            "closed_by_server": picked.iter().filter(|r| r.closed).count(),
            "p50_ms": pct(0.50),
            "p90_ms": pct(0.90),
            "p99_ms": pct(0.99),
            "max_ms": pct(1.0),
        })
    }

    /// The stall probe's figures, to print beside every latency.
    pub fn stall_fields(&self) -> serde_json::Value {
        serde_json::json!({
            "machine_stall_p99_ms": percentile_ms(&self.stalls, 0.99),
            "machine_stall_max_ms": percentile_ms(&self.stalls, 1.0),
            "machine_stalls_over_10ms": self.stalls.iter().filter(|&&us| us > 10_000).count(),
            "loadgen_cpu_pct": self.loadgen_cpu_pct,
            "other_cpu_pct": self.other_cpu_pct,
            "steal_cpu_pct": self.steal_cpu_pct,
        })
    }
}

/// Connects the subscribers, warms up (every subscriber has a frame, then one more second),
/// measures `rate × seconds` frames, waits 3 s for stragglers, and gathers everything.
pub fn measure(plan: &Plan) -> anyhow::Result<Outcome> {
    let n = plan.subscribers.len();
    let frames = plan.seconds * plan.rate;
    let last = FIRST_MEASURED + frames - 1;
    let (warmed, finished) = (Arc::new(AtomicUsize::new(0)), Arc::new(AtomicUsize::new(0)));
    let (stop_tx, stop_rx) = watch::channel(false);
    let threads = plan.client_threads.clamp(1, n.max(1));
    let (connected_tx, connected_rx) = std::sync::mpsc::channel();
    // Subscriber i runs on thread i % threads; results come back with their index.
    let clients: Vec<_> = (0..threads)
        .map(|t| {
            let urls: Vec<(usize, String)> = plan
                .subscribers
                .iter()
                .enumerate()
                .filter(|(i, _)| i % threads == t)
                .map(|(i, u)| (i, u.clone()))
                .collect();
            let counters = (warmed.clone(), finished.clone());
            let (stop, connected) = (stop_rx.clone(), connected_tx.clone());
            std::thread::spawn(move || {
                tokio::runtime::Builder::new_current_thread()
                    .enable_all()
                    .build()?
                    .block_on(run_subscribers(urls, last, counters, stop, connected))
            })
        })
        .collect();
    drop(connected_tx);
    for _ in 0..threads {
        connected_rx
            .recv()
            .context("a subscriber thread failed to connect")??;
    }

    let (phase_tx, mut phase_rx) = watch::channel(Phase::WarmUp);
    let (url, rate, warmed_for_pub, stop_for_pub) = (
        plan.publisher.clone(),
        plan.rate,
        warmed.clone(),
        stop_rx.clone(),
    );
    let publisher = std::thread::spawn(move || {
        tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()?
            .block_on(publish(
                url,
                rate,
                frames,
                n,
                warmed_for_pub,
                phase_tx,
                stop_for_pub,
            ))
    });

    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let tck = ticks_per_second()?;
    let stats: Vec<String> = plan
        .pids
        .iter()
        .map(|p| format!("/proc/{p}/stat"))
        .collect();
    let servers = |stats: &[String]| -> anyhow::Result<Vec<u64>> {
        stats.iter().map(|s| cpu_ticks(s)).collect()
    };
    runtime.block_on(wait_phase(&mut phase_rx, Phase::Measuring))?;
    let probe = StallProbe::start();
    let (servers0, self0, machine0, t0) = (
        servers(&stats)?,
        cpu_ticks("/proc/self/stat")?,
        machine_ticks()?,
        Instant::now(),
    );
    runtime.block_on(wait_phase(&mut phase_rx, Phase::Done))?;
    let stalls = probe.finish();
    let wall_s = t0.elapsed().as_secs_f64();
    let servers1 = servers(&stats)?;
    let self_ticks = cpu_ticks("/proc/self/stat")? - self0;
    let machine = machine_ticks()?;
    let server_ticks: Vec<u64> = servers1.iter().zip(&servers0).map(|(a, b)| a - b).collect();
    let others = (machine.busy - machine0.busy)
        .saturating_sub(server_ticks.iter().sum::<u64>() + self_ticks);
    let share = |ticks: u64| (ticks as f64 / tck / wall_s * 1000.0).round() / 10.0;

    // Frames still in flight get a grace period; whatever has not arrived then is lost.
    let deadline = Instant::now() + Duration::from_secs(3);
    while finished.load(Ordering::Relaxed) < n && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(10));
    }
    stop_tx.send(true)?;
    let mut results: Vec<Option<SubscriberResult>> = (0..n).map(|_| None).collect();
    for client in clients {
        let done = client
            .join()
            .map_err(|_| anyhow::anyhow!("a subscriber thread panicked"))??;
        for (i, result) in done {
            results[i] = Some(result);
        }
    }
    let peak_rss_kib = plan
        .pids
        .iter()
        .map(|&p| vm_hwm_kib(p))
        .collect::<anyhow::Result<_>>()?;
    let frame_bytes = publisher
        .join()
        .map_err(|_| anyhow::anyhow!("publisher thread panicked"))??;
    Ok(Outcome {
        results: results.into_iter().map(Option::unwrap).collect(),
        cpu_s: server_ticks.iter().map(|&t| t as f64 / tck).collect(),
        peak_rss_kib,
        wall_s,
        loadgen_cpu_pct: share(self_ticks),
        other_cpu_pct: share(others),
        steal_cpu_pct: share(machine.steal - machine0.steal),
        stalls,
        frames,
        frame_bytes,
    })
}

/// Connects `urls` (a few at a time: the Python server's listen backlog is small), reports
/// that, then reads until the last frame or the stop signal.
async fn run_subscribers(
    urls: Vec<(usize, String)>,
    last: u64,
    counters: (Arc<AtomicUsize>, Arc<AtomicUsize>),
    stop: watch::Receiver<bool>,
    connected: std::sync::mpsc::Sender<anyhow::Result<()>>,
) -> anyhow::Result<Vec<(usize, SubscriberResult)>> {
    // tungstenite zero-fills its read buffer up to this size on every read: keep it near one
    // frame, or the load generator spends its time in memset.
    let config = WebSocketConfig::default().read_buffer_size(4096);
    let mut sockets = Vec::with_capacity(urls.len());
    for chunk in urls.chunks(50) {
        let connects = chunk.iter().map(|(_, url)| {
            tokio_tungstenite::connect_async_with_config(url.as_str(), Some(config), true)
        });
        let results = futures_util::future::join_all(connects).await;
        for (result, (i, _)) in results.into_iter().zip(chunk) {
            match result {
                Ok((ws, _)) => sockets.push((*i, ws)),
                Err(err) => {
                    let _ = connected.send(Err(anyhow::anyhow!("subscriber connect: {err}")));
                    bail!("a subscriber could not connect");
                }
            }
        }
    }
    let _ = connected.send(Ok(()));
    let tasks: Vec<_> = sockets
        .into_iter()
        .map(|(i, ws)| {
            let (counters, stop) = (counters.clone(), stop.clone());
            tokio::spawn(async move { subscriber(ws, last, counters, stop).await.map(|r| (i, r)) })
        })
        .collect();
    let mut results = Vec::with_capacity(tasks.len());
    for task in tasks {
        results.push(task.await??);
    }
    Ok(results)
}

async fn subscriber<S>(
    mut ws: tokio_tungstenite::WebSocketStream<S>,
    last: u64,
    (warmed, finished): (Arc<AtomicUsize>, Arc<AtomicUsize>),
    mut stop: watch::Receiver<bool>,
) -> anyhow::Result<SubscriberResult>
where
    S: tokio::io::AsyncRead + tokio::io::AsyncWrite + Unpin,
{
    let mut result = SubscriberResult {
        received: 0,
        out_of_order: 0,
        latencies_us: Vec::with_capacity((last - FIRST_MEASURED + 1) as usize),
        closed: false,
    };
    let mut is_warm = false;
    let mut previous = 0;
    // Made once, not per message: each `wait_for` registers with the channel.
    let stopped = stop.wait_for(|s| *s);
    tokio::pin!(stopped);
    loop {
        let message = tokio::select! {
            message = ws.next() => message,
            _ = &mut stopped => break,
        };
        let text = match message {
            Some(Ok(Message::Text(text))) => text,
            Some(Ok(_)) => continue,
            // Dropped by the server (a slow subscriber): counted, the run goes on.
            Some(Err(_)) | None => {
                result.closed = true;
                break;
            }
        };
        let now = now_us();
        // Control messages (kamen's welcome, publisher_back) carry no seq.
        let (Some(seq), Some(t_us)) = (
            number_after(&text, "\"seq\":"),
            number_after(&text, "\"t_us\":"),
        ) else {
            continue;
        };
        if !is_warm {
            is_warm = true;
            warmed.fetch_add(1, Ordering::Relaxed);
        }
        if seq < FIRST_MEASURED {
            continue;
        }
        if seq <= previous {
            result.out_of_order += 1;
        }
        previous = seq;
        result.received += 1;
        result
            .latencies_us
            .push(now.saturating_sub(t_us).min(u64::from(u32::MAX)) as u32);
        if seq == last {
            finished.fetch_add(1, Ordering::Relaxed);
            break;
        }
    }
    Ok(result)
}

/// The unsigned integer after `key` in a compact JSON text (our own frames: `"seq":12,`).
fn number_after(text: &str, key: &str) -> Option<u64> {
    let start = text.find(key)? + key.len();
    let digits = text[start..].bytes().take_while(u8::is_ascii_digit).count();
    text[start..start + digits].parse().ok()
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Phase {
    WarmUp,
    Measuring,
    Done,
}

async fn wait_phase(rx: &mut watch::Receiver<Phase>, phase: Phase) -> anyhow::Result<()> {
    tokio::time::timeout(Duration::from_secs(120), rx.wait_for(|p| *p >= phase))
        .await
        .context("the publisher stalled")?
        .context("the publisher failed")?;
    Ok(())
}

/// Warm-up frames until every subscriber has seen one (plus a second), then `frames` measured
/// frames at `rate`. Returns the size of a frame.
async fn publish(
    url: String,
    rate: u64,
    frames: u64,
    subscribers: usize,
    warmed: Arc<AtomicUsize>,
    phase: watch::Sender<Phase>,
    mut stop: watch::Receiver<bool>,
) -> anyhow::Result<usize> {
    // Without TCP_NODELAY, Nagle and delayed ACKs hold a frame for up to 40 ms.
    let (ws, _) = tokio_tungstenite::connect_async_with_config(url.as_str(), None, true)
        .await
        .context("publisher connect")?;
    let (mut sink, mut stream) = ws.split();
    // The thesis's server echoes everything to the sender too: keep reading.
    tokio::spawn(async move { while let Some(Ok(_)) = stream.next().await {} });
    let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / rate as f64));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
    let started = Instant::now();
    let mut warm_since = None;
    let mut seq = 0;
    loop {
        tick.tick().await;
        sink.send(Message::text(face_frame(seq))).await?;
        seq += 1;
        if warmed.load(Ordering::Relaxed) == subscribers {
            let since = *warm_since.get_or_insert_with(Instant::now);
            if since.elapsed() >= Duration::from_secs(1) {
                break;
            }
        } else if started.elapsed() > Duration::from_secs(60) {
            bail!(
                "only {} of {subscribers} subscribers got a frame in 60 s",
                warmed.load(Ordering::Relaxed)
            );
        }
    }
    phase.send(Phase::Measuring)?;
    let mut frame_bytes = 0;
    for i in 0..frames {
        tick.tick().await;
        let text = face_frame(FIRST_MEASURED + i);
        frame_bytes = text.len();
        sink.send(Message::text(text)).await?;
    }
    phase.send(Phase::Done)?;
    // Stay connected until the subscribers have what is in flight.
    let _ = stop.wait_for(|s| *s).await;
    Ok(frame_bytes)
}

/// A frame as kamen's tracker sends it: every group, 52 ARKit blendshapes, the thesis's values.
pub fn face_frame(seq: u64) -> String {
    let mut f = FaceFrame::new(seq, now_us(), "bench");
    f.face = true;
    let x = (seq % 100) as f32 / 100.0;
    f.head = Some(Head {
        yaw: 0.2 * x,
        pitch: -0.1,
        roll: 0.05,
        x: 0.01,
        y: -0.02,
        z: 0.0,
    });
    f.eyes = Some(Eyes {
        blink_l: x,
        blink_r: x,
        gaze_l: [0.1, -0.2],
        gaze_r: [0.12, -0.2],
    });
    f.mouth = Some(Mouth {
        open: x,
        wide: 0.3,
        smile_l: 0.1,
        smile_r: 0.1,
        visemes: Visemes {
            a: x,
            o: 0.2,
            ..Visemes::default()
        },
    });
    f.brows = Some(Brows {
        up_l: 0.2,
        up_r: 0.25,
    });
    for name in ARKIT_BLENDSHAPES {
        f.shapes.insert(name.to_string(), x);
    }
    f.legacy = Some(Legacy {
        gap: 0.03,
        rot: 0.01,
        nod: 3.5,
        turn: -10.0,
        blink_l: 0.3,
        blink_r: 0.3,
        eye_l_h: 0.5,
        eye_r_h: 0.5,
        eye_l_v: 0.4,
        eye_r_v: 0.6,
    });
    f.to_json()
}

/// Adds the fields of `from` (an object) to `into`.
pub fn merge(into: &mut serde_json::Value, from: serde_json::Value) {
    if let (Some(into), serde_json::Value::Object(from)) = (into.as_object_mut(), from) {
        into.extend(from);
    }
}

/// `p` (0..=1) of sorted microseconds, in milliseconds.
pub fn percentile_ms(sorted_us: &[u32], p: f64) -> Option<f64> {
    let i = ((sorted_us.len() as f64 * p) as usize).min(sorted_us.len().checked_sub(1)?);
    Some(f64::from(sorted_us[i]) / 1000.0)
}

/// A thread that sleeps 1 ms at a time and records how late it wakes: what the machine itself
/// (other programs, the hypervisor) does to any thread's timing during the run. It sleeps, so
/// it costs next to nothing.
struct StallProbe {
    stop: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<Vec<u32>>,
}

impl StallProbe {
    fn start() -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let stopped = stop.clone();
        let thread = std::thread::spawn(move || {
            let mut late_us = Vec::with_capacity(20_000);
            while !stopped.load(Ordering::Relaxed) {
                let t = Instant::now();
                std::thread::sleep(Duration::from_millis(1));
                let late = t.elapsed().saturating_sub(Duration::from_millis(1));
                late_us.push(late.as_micros().min(u128::from(u32::MAX)) as u32);
            }
            late_us
        });
        StallProbe { stop, thread }
    }

    /// Sorted lateness in microseconds.
    fn finish(self) -> Vec<u32> {
        self.stop.store(true, Ordering::Relaxed);
        let mut late = self.thread.join().expect("the stall probe panicked");
        late.sort_unstable();
        late
    }
}

pub fn now_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_micros() as u64
}
