//! Cluster benchmark: one publisher at 60 Hz on relay A, N subscribers spread evenly over 1, 2
//! and 3 relays joined through one nats-server, and, in the same run, the same N on one relay
//! without NATS (the baseline). Per relay: latency, loss, order, CPU and memory; the latency the
//! NATS hop adds (subscribers on B against those on A); nats-server's own CPU and memory.
//!
//! Run through `bench/cluster.sh`. One JSON line per (N, configuration), then a summary; the
//! load generator is `relay_common.rs`.

#[path = "relay_common.rs"]
mod relay_common;

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};

use anyhow::{Context, bail};
use clap::Parser;
use relay_common::{
    P99_BOUND_MS, Plan, RunArgs, TOKEN, free_port, measure, merge, stop, wait_for_port,
};
use serde_json::json;

#[derive(Parser)]
struct Cli {
    /// Subscriber counts to run.
    #[arg(long, value_delimiter = ',', default_value = "300,1500,3000")]
    subscribers: Vec<usize>,
    /// Numbers of relays sharing the channel through NATS (0 = one relay without NATS).
    #[arg(long, value_delimiter = ',', default_value = "0,1,2,3")]
    relays: Vec<usize>,
    #[command(flatten)]
    run: RunArgs,
}

/// The processes of one configuration, stopped when dropped.
struct Cluster {
    nats: Option<Child>,
    relays: Vec<(Child, u16)>,
    _store: Option<Scratch>,
}

impl Drop for Cluster {
    fn drop(&mut self) {
        // Relays first (they release their leases), then NATS.
        for (child, _) in &mut self.relays {
            stop(child);
        }
        if let Some(nats) = &mut self.nats {
            stop(nats);
        }
    }
}

struct Scratch(PathBuf);

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn start(relays: usize) -> anyhow::Result<Cluster> {
    let mut cluster = Cluster {
        nats: None,
        relays: Vec::new(),
        _store: None,
    };
    let mut nats_url = None;
    if relays > 0 {
        let port = free_port()?;
        let store =
            std::env::temp_dir().join(format!("kamen-cluster-bench-{}-{port}", std::process::id()));
        std::fs::create_dir_all(&store)?;
        let mut nats = Command::new("nats-server")
            .args(["-a", "127.0.0.1", "-p", &port.to_string(), "-js", "-sd"])
            .arg(&store)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .context("starting nats-server (scripts/setup.sh --cluster installs it)")?;
        wait_for_port(port, &mut nats)?;
        cluster.nats = Some(nats);
        cluster._store = Some(Scratch(store));
        nats_url = Some(format!("nats://127.0.0.1:{port}"));
    }
    for _ in 0..relays.max(1) {
        let port = free_port()?;
        let mut command = Command::new(env!("CARGO_BIN_EXE_kamen-relay"));
        command
            .args(["--token", TOKEN, "--web-root", "/nonexistent", "--port"])
            .arg(port.to_string())
            .args(["--max-connections", "20000"]);
        if let Some(url) = &nats_url {
            command.args(["--nats", url]);
        }
        let mut child = command
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .spawn()?;
        wait_for_port(port, &mut child)?;
        cluster.relays.push((child, port));
    }
    Ok(cluster)
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    rlimit::increase_nofile_limit(u64::MAX).context("raising the open-file limit")?;
    let mut all_delivered = true;
    let mut held = Vec::new();
    for &n in &cli.subscribers {
        let mut alone = None;
        for &relays in &cli.relays {
            let name = if relays == 0 {
                "alone".to_owned()
            } else {
                format!("{relays}_relays")
            };
            eprintln!("[bench] {n} subscribers, {name} ...");
            let mut result = run(n, relays, &cli)?;
            result["config"] = json!(name);
            let (p99, cpu) = (result["p99_ms"].as_f64(), result["relays_cpu_pct"].as_f64());
            if relays == 0 {
                alone = p99.zip(cpu);
            } else if let (Some((p99_alone, cpu_alone)), Some(p99), Some(cpu)) = (alone, p99, cpu) {
                result["p99_over_alone"] = json!((p99 / p99_alone * 100.0).round() / 100.0);
                result["cpu_over_alone"] = json!((cpu / cpu_alone * 100.0).round() / 100.0);
            }
            let delivered = result["lost"] == 0 && result["out_of_order"] == 0;
            all_delivered &= delivered;
            if delivered && p99.is_some_and(|p| p <= P99_BOUND_MS) {
                held.push(json!({"subscribers": n, "config": name}));
            }
            println!("{result}");
        }
    }
    println!(
        "{}",
        json!({
            "bench": "relay_cluster_summary",
            "rate_hz": cli.run.rate,
            "nothing_lost_and_in_order": all_delivered,
            "p99_bound_ms": P99_BOUND_MS,
            "held_p99_bound": held,
        })
    );
    if !all_delivered {
        bail!("frames were lost or reordered (see the lines above)");
    }
    Ok(())
}

/// One configuration: `relays` relays (0: one without NATS), `n` subscribers spread over them.
fn run(n: usize, relays: usize, cli: &Cli) -> anyhow::Result<serde_json::Value> {
    let cluster = start(relays)?;
    let count = cluster.relays.len();
    let url = |i: usize, path: &str| format!("ws://127.0.0.1:{}{path}", cluster.relays[i].1);
    let mut pids: Vec<u32> = cluster.relays.iter().map(|(c, _)| c.id()).collect();
    pids.extend(cluster.nats.as_ref().map(Child::id));
    let outcome = measure(&Plan {
        subscribers: (0..n).map(|i| url(i % count, "/ws/sub/bench")).collect(),
        publisher: url(0, &format!("/ws/pub/bench?token={TOKEN}")),
        pids,
        rate: cli.run.rate,
        seconds: cli.run.seconds,
        client_threads: cli.run.client_threads,
    })?;
    drop(cluster);
    let mut result = outcome.delivery(|_| true);
    let per_relay: Vec<serde_json::Value> = (0..count)
        .map(|r| {
            let mut relay = outcome.delivery(|i| i % count == r);
            merge(
                &mut relay,
                json!({
                    "cpu_pct": outcome.share_pct(outcome.cpu_s[r]),
                    "peak_rss_mib": mib(outcome.peak_rss_kib[r]),
                }),
            );
            relay
        })
        .collect();
    let relays_cpu: f64 = outcome.cpu_s[..count].iter().sum();
    let received = result["received"].as_u64().unwrap_or(0).max(1);
    merge(
        &mut result,
        json!({
            "bench": "relay_cluster",
            "relays": count,
            "nats": relays > 0,
            "rate_hz": cli.run.rate,
            "seconds": cli.run.seconds,
            "frame_bytes": outcome.frame_bytes,
            "relays_cpu_pct": outcome.share_pct(relays_cpu),
            "relays_cpu_us_per_delivery": (relays_cpu * 1e6 / received as f64 * 100.0).round() / 100.0,
            "per_relay": per_relay,
        }),
    );
    if relays > 0 {
        let nats = count;
        result["nats_server"] = json!({
            "cpu_pct": outcome.share_pct(outcome.cpu_s[nats]),
            "peak_rss_mib": mib(outcome.peak_rss_kib[nats]),
        });
    }
    if count >= 2 {
        // What the hop through NATS adds: subscribers on B (fed by NATS) against those on A
        // (fed by the publisher's own relay), in the same run.
        let (a, b) = (&per_relay[0], &per_relay[1]);
        let added = |key: &str| {
            a[key]
                .as_f64()
                .zip(b[key].as_f64())
                .map(|(a, b)| ((b - a) * 100.0).round() / 100.0)
        };
        result["nats_hop_added_p50_ms"] = json!(added("p50_ms"));
        result["nats_hop_added_p99_ms"] = json!(added("p99_ms"));
    }
    merge(&mut result, outcome.stall_fields());
    Ok(result)
}

fn mib(kib: u64) -> f64 {
    (kib as f64 / 1024.0 * 10.0).round() / 10.0
}
