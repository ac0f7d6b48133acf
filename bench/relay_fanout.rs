//! Fan-out benchmark: one publisher at 60 Hz → N subscribers on loopback, kamen-relay side by side
//! with a Python `websockets` server built like the thesis's (bench/thesis_server.py).
//!
//! Run through `bench/relay.sh`. Prints one JSON line per (server, N) and a summary line on
//! stdout; progress on stderr. Latency is measured from the frame's own `t_us` (set just before
//! the publisher sends it) to its arrival at each subscriber, both in this process.
//!
//! The load generator must not be the bottleneck: all subscribers share one current-thread
//! runtime (one core at most), the publisher has its own thread, and the subscriber thread's CPU
//! use is reported next to the server's.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Context, bail};
use clap::Parser;
use futures_util::{SinkExt, StreamExt};
use kamen_protocol::{ARKIT_BLENDSHAPES, Brows, Eyes, FaceFrame, Head, Legacy, Mouth, Visemes};
use serde_json::json;
use tokio::sync::watch;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::protocol::WebSocketConfig;

/// Measured frames have `seq` from here on; warm-up frames are below.
const FIRST_MEASURED: u64 = 1_000_000;
const TOKEN: &str = "bench-token";
/// Latency bound a server must hold (with no loss) to "hold" a given N.
const P99_BOUND_MS: f64 = 10.0;

#[derive(Parser)]
struct Cli {
    /// Subscriber counts to run.
    #[arg(long, value_delimiter = ',', default_value = "1,10,100,1000")]
    subscribers: Vec<usize>,
    /// Measured seconds per run.
    #[arg(long, default_value_t = 10)]
    seconds: u64,
    /// Publisher rate (frames per second).
    #[arg(long, default_value_t = 60)]
    rate: u64,
    /// Python interpreter with `websockets` installed, for the thesis baseline.
    #[arg(long)]
    python: Option<String>,
    /// The thesis-style server script.
    #[arg(long, default_value = concat!(env!("CARGO_MANIFEST_DIR"), "/../bench/thesis_server.py"))]
    thesis_server: String,
    /// Servers to run, in order.
    #[arg(long, value_delimiter = ',', default_value = "thesis,kamen")]
    servers: Vec<String>,
    /// Ignored: cargo passes `--bench` to bench targets.
    #[arg(long, hide = true)]
    bench: bool,
}

struct Server {
    name: &'static str,
    label: &'static str,
    command: Vec<String>,
    sub_path: String,
    pub_path: String,
}

fn servers(cli: &Cli) -> anyhow::Result<Vec<Server>> {
    cli.servers
        .iter()
        .map(|name| match name.as_str() {
            "kamen" => Ok(Server {
                name: "kamen",
                label: "kamen-relay (Rust, tokio + axum/tungstenite, validated channels)",
                command: vec![
                    env!("CARGO_BIN_EXE_kamen-relay").into(),
                    "--token".into(),
                    TOKEN.into(),
                    "--web-root".into(),
                    "/nonexistent".into(),
                ],
                sub_path: "/ws/sub/bench".into(),
                pub_path: format!("/ws/pub/bench?token={TOKEN}"),
            }),
            "thesis" => {
                let python = cli
                    .python
                    .clone()
                    .context("--python is needed for the thesis baseline")?;
                Ok(Server {
                    name: "thesis",
                    label: "thesis design: Python websockets, set of connections + broadcast",
                    command: vec![python, cli.thesis_server.clone()],
                    sub_path: "/".into(),
                    pub_path: "/".into(),
                })
            }
            other => bail!("unknown server {other:?} (kamen, thesis)"),
        })
        .collect()
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    rlimit::increase_nofile_limit(u64::MAX).context("raising the open-file limit")?;
    let servers = servers(&cli)?;
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let mut held: BTreeMap<&str, usize> = BTreeMap::new();
    let mut floor = None;
    for server in &servers {
        held.insert(server.name, 0);
        for &n in &cli.subscribers {
            eprintln!("[bench] {} with {n} subscribers ...", server.name);
            let result = runtime.block_on(run(server, n, &cli))?;
            println!("{result}");
            let holds =
                result["p99_ms"].as_f64().is_some_and(|p| p <= P99_BOUND_MS) && result["lost"] == 0;
            if holds {
                let best = held.get_mut(server.name).unwrap();
                *best = (*best).max(n);
            }
            if server.name == "kamen" && n == 1000 {
                floor = Some(if holds {
                    "met".to_owned()
                } else if result["machine_stalls_over_10ms"] != 0 {
                    format!(
                        "not measurable here: during the run the machine itself woke a sleeping \
                         thread up to {} ms late ({} times over 10 ms)",
                        result["machine_stall_max_ms"], result["machine_stalls_over_10ms"]
                    )
                } else {
                    "not met".to_owned()
                });
            }
        }
    }
    let ratio = match (held.get("kamen"), held.get("thesis")) {
        (Some(&k), Some(&t)) if t > 0 => json!(k as f64 / t as f64),
        _ => json!(null),
    };
    // kamen holding the largest N tried means its own limit is further out.
    let largest_tried = cli.subscribers.iter().copied().max();
    let ratio_is_lower_bound = held.get("kamen").copied() == largest_tried;
    println!(
        "{}",
        json!({
            "bench": "relay_fanout_summary",
            "rate_hz": cli.rate,
            "p99_bound_ms": P99_BOUND_MS,
            "largest_n_held": held,
            "ratio_kamen_over_thesis": ratio,
            "ratio_is_lower_bound": ratio_is_lower_bound,
            "tested_n": cli.subscribers,
            "floor_kamen_1000_at_60hz": floor,
        })
    );
    if floor.as_deref() == Some("not met") {
        bail!("kamen-relay does not hold 1000 subscribers at p99 ≤ {P99_BOUND_MS} ms without loss");
    }
    Ok(())
}

/// One run: start the server, connect `n` subscribers and a publisher, warm up, measure, stop.
async fn run(server: &Server, n: usize, cli: &Cli) -> anyhow::Result<serde_json::Value> {
    let port = free_port()?;
    let mut child = Command::new(&server.command[0])
        .args(&server.command[1..])
        .args(["--port", &port.to_string()])
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .spawn()
        .with_context(|| format!("starting {}", server.command.join(" ")))?;
    let addr = SocketAddr::from(([127, 0, 0, 1], port));
    let outcome = match wait_for_port(addr, &mut child).await {
        Ok(()) => measure(server, addr, n, cli, child.id()).await,
        Err(err) => Err(err),
    };
    stop(&mut child);
    let mut result = outcome?;
    result["server"] = json!(server.name);
    result["label"] = json!(server.label);
    Ok(result)
}

async fn measure(
    server: &Server,
    addr: SocketAddr,
    n: usize,
    cli: &Cli,
    pid: u32,
) -> anyhow::Result<serde_json::Value> {
    // tungstenite zero-fills its read buffer up to this size on every read: keep it near one
    // frame, or the load generator spends its time in memset.
    let config = WebSocketConfig::default().read_buffer_size(4096);
    let sub_url = format!("ws://{addr}{}", server.sub_path);
    let mut sockets = Vec::with_capacity(n);
    // A few at a time: the Python server's listen backlog is small.
    for chunk in (0..n).collect::<Vec<_>>().chunks(50) {
        let connects = chunk.iter().map(|_| {
            tokio_tungstenite::connect_async_with_config(sub_url.as_str(), Some(config), true)
        });
        for connected in futures_util::future::join_all(connects).await {
            sockets.push(connected.context("subscriber connect")?.0);
        }
    }
    let frames = cli.seconds * cli.rate;
    let last = FIRST_MEASURED + frames - 1;
    let (warmed, finished) = (Arc::new(AtomicUsize::new(0)), Arc::new(AtomicUsize::new(0)));
    let (stop_tx, stop_rx) = watch::channel(false);
    let subscribers: Vec<_> = sockets
        .into_iter()
        .map(|ws| {
            let counters = (warmed.clone(), finished.clone());
            tokio::spawn(subscriber(ws, last, counters, stop_rx.clone()))
        })
        .collect();

    let (phase_tx, mut phase_rx) = watch::channel(Phase::WarmUp);
    let pub_url = format!("ws://{addr}{}", server.pub_path);
    let (rate, warmed_for_pub, stop_for_pub) = (cli.rate, warmed.clone(), stop_rx.clone());
    let publisher = std::thread::spawn(move || {
        tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()?
            .block_on(publish(
                pub_url,
                rate,
                frames,
                n,
                warmed_for_pub,
                phase_tx,
                stop_for_pub,
            ))
    });

    // CPU over exactly the measured phase.
    let tck = ticks_per_second()?;
    let server_stat = format!("/proc/{pid}/stat");
    wait_phase(&mut phase_rx, Phase::Measuring).await?;
    let probe = StallProbe::start();
    let (server0, loadgen0, self0, machine0, t0) = (
        cpu_ticks(&server_stat)?,
        cpu_ticks("/proc/thread-self/stat")?,
        cpu_ticks("/proc/self/stat")?,
        machine_ticks()?,
        Instant::now(),
    );
    wait_phase(&mut phase_rx, Phase::Done).await?;
    let stalls = probe.finish();
    let wall = t0.elapsed().as_secs_f64();
    let share = |ticks: u64| (ticks as f64 / tck / wall * 1000.0).round() / 10.0;
    let server_ticks = cpu_ticks(&server_stat)? - server0;
    let loadgen_ticks = cpu_ticks("/proc/thread-self/stat")? - loadgen0;
    let self_ticks = cpu_ticks("/proc/self/stat")? - self0;
    let machine = machine_ticks()?;
    // Everything else that ran meanwhile (other programs, the host taking the CPU away): on a
    // shared machine it shows in the tail latencies.
    let others = (machine.busy - machine0.busy).saturating_sub(server_ticks + self_ticks);
    let steal = machine.steal - machine0.steal;

    // Frames still in flight get a grace period; whatever has not arrived then is lost.
    let deadline = Instant::now() + Duration::from_secs(3);
    while finished.load(Ordering::Relaxed) < n && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    stop_tx.send(true)?;
    let mut results = Vec::with_capacity(n);
    for handle in subscribers {
        results.push(handle.await??);
    }
    let peak_rss_kib = vm_hwm_kib(pid)?;
    let frame_bytes = publisher
        .join()
        .map_err(|_| anyhow::anyhow!("publisher thread panicked"))??;

    let expected = frames * n as u64;
    let received: u64 = results.iter().map(|r| r.received).sum();
    let out_of_order: u64 = results.iter().map(|r| r.out_of_order).sum();
    let mut latencies: Vec<u32> = results.into_iter().flat_map(|r| r.latencies_us).collect();
    latencies.sort_unstable();
    let pct = |p| percentile_ms(&latencies, p);
    Ok(json!({
        "bench": "relay_fanout",
        "subscribers": n,
        "rate_hz": cli.rate,
        "seconds": cli.seconds,
        "frame_bytes": frame_bytes,
        "expected": expected,
        "received": received,
        "lost": expected - received.min(expected),
        "out_of_order": out_of_order,
        "p50_ms": pct(0.50),
        "p90_ms": pct(0.90),
        "p99_ms": pct(0.99),
        "max_ms": pct(1.0),
        "server_cpu_pct": share(server_ticks),
        "server_peak_rss_mib": (peak_rss_kib as f64 / 1024.0 * 10.0).round() / 10.0,
        "loadgen_subscriber_thread_cpu_pct": share(loadgen_ticks),
        "other_cpu_pct": share(others),
        "steal_cpu_pct": share(steal),
        "machine_stall_p99_ms": percentile_ms(&stalls, 0.99),
        "machine_stall_max_ms": percentile_ms(&stalls, 1.0),
        "machine_stalls_over_10ms": stalls.iter().filter(|&&us| us > 10_000).count(),
    }))
}

/// `p` (0..=1) of sorted microseconds, in milliseconds.
fn percentile_ms(sorted_us: &[u32], p: f64) -> Option<f64> {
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

struct SubscriberResult {
    received: u64,
    out_of_order: u64,
    latencies_us: Vec<u32>,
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
            Some(Err(err)) => bail!("subscriber: {err}"),
            None => break,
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
fn face_frame(seq: u64) -> String {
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

fn now_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_micros() as u64
}

fn free_port() -> anyhow::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

async fn wait_for_port(addr: SocketAddr, child: &mut Child) -> anyhow::Result<()> {
    let deadline = Instant::now() + Duration::from_secs(20);
    while tokio::net::TcpStream::connect(addr).await.is_err() {
        if let Some(status) = child.try_wait()? {
            bail!("the server exited at start ({status})");
        }
        if Instant::now() > deadline {
            bail!("no server on {addr} after 20 s");
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    Ok(())
}

/// SIGTERM, then SIGKILL if it does not exit within 5 s.
fn stop(child: &mut Child) {
    let _ = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status();
    let deadline = Instant::now() + Duration::from_secs(5);
    while Instant::now() < deadline {
        if let Ok(Some(_)) = child.try_wait() {
            return;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = child.kill();
    let _ = child.wait();
}

/// utime + stime of a /proc stat file, in clock ticks.
fn cpu_ticks(path: &str) -> anyhow::Result<u64> {
    let stat = std::fs::read_to_string(path).with_context(|| format!("reading {path}"))?;
    // Fields after the parenthesised command name; utime and stime are the 14th and 15th.
    let rest = &stat[stat.rfind(')').context("stat format")? + 2..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    Ok(fields[11].parse::<u64>()? + fields[12].parse::<u64>()?)
}

fn ticks_per_second() -> anyhow::Result<f64> {
    let out = Command::new("getconf").arg("CLK_TCK").output()?;
    Ok(String::from_utf8(out.stdout)?.trim().parse()?)
}

struct MachineTicks {
    busy: u64,
    steal: u64,
}

/// All CPUs' busy (not idle, not waiting for I/O) and stolen time from /proc/stat, in ticks.
fn machine_ticks() -> anyhow::Result<MachineTicks> {
    let stat = std::fs::read_to_string("/proc/stat")?;
    let fields: Vec<u64> = stat
        .lines()
        .next()
        .context("/proc/stat")?
        .split_whitespace()
        .skip(1)
        .map(str::parse)
        .collect::<Result<_, _>>()?;
    // user nice system idle iowait irq softirq steal (guest time is inside user).
    let (idle, iowait, steal) = (fields[3], fields[4], fields[7]);
    Ok(MachineTicks {
        busy: fields[..8].iter().sum::<u64>() - idle - iowait - steal,
        steal,
    })
}

fn vm_hwm_kib(pid: u32) -> anyhow::Result<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status"))?;
    let line = status
        .lines()
        .find(|l| l.starts_with("VmHWM:"))
        .context("no VmHWM")?;
    Ok(line
        .split_whitespace()
        .nth(1)
        .context("VmHWM value")?
        .parse()?)
}
