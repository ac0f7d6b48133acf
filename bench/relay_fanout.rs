//! Fan-out benchmark: one publisher at 60 Hz → N subscribers on loopback, kamen-relay side by side
//! with a Python `websockets` server built like the thesis's (bench/thesis_server.py).
//!
//! Run through `bench/relay.sh`. Prints one JSON line per (server, N) and a summary line on
//! stdout; progress on stderr. The load generator is `relay_common.rs`.

#[path = "relay_common.rs"]
mod relay_common;

use std::collections::BTreeMap;
use std::process::{Command, Stdio};

use anyhow::{Context, bail};
use clap::Parser;
use relay_common::{
    P99_BOUND_MS, Plan, RunArgs, TOKEN, free_port, measure, merge, stop, wait_for_port,
};
use serde_json::json;

#[derive(Parser)]
struct Cli {
    /// Subscriber counts to run (the grid on which the largest N within the bound is found).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "100,200,300,500,700,1000"
    )]
    subscribers: Vec<usize>,
    #[command(flatten)]
    run: RunArgs,
    /// Python interpreter with `websockets` installed, for the thesis baseline.
    #[arg(long)]
    python: Option<String>,
    /// The thesis-style server script.
    #[arg(long, default_value = concat!(env!("CARGO_MANIFEST_DIR"), "/../bench/thesis_server.py"))]
    thesis_server: String,
    /// Servers to run, in order.
    #[arg(long, value_delimiter = ',', default_value = "thesis,kamen")]
    servers: Vec<String>,
    /// The kamen-relay binary (another build, to compare two versions in one run).
    #[arg(long, default_value = env!("CARGO_BIN_EXE_kamen-relay"))]
    kamen_binary: String,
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
                    cli.kamen_binary.clone(),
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
    let mut held: BTreeMap<&str, usize> = BTreeMap::new();
    let mut floor = None;
    for server in &servers {
        held.insert(server.name, 0);
        for &n in &cli.subscribers {
            eprintln!("[bench] {} with {n} subscribers ...", server.name);
            let result = run(server, n, &cli)?;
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
            "rate_hz": cli.run.rate,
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

/// One run: start the server, measure `n` subscribers, stop it.
fn run(server: &Server, n: usize, cli: &Cli) -> anyhow::Result<serde_json::Value> {
    let port = free_port()?;
    let mut child = Command::new(&server.command[0])
        .args(&server.command[1..])
        .args(["--port", &port.to_string()])
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .spawn()
        .with_context(|| format!("starting {}", server.command.join(" ")))?;
    let outcome = wait_for_port(port, &mut child).and_then(|()| {
        let base = format!("ws://127.0.0.1:{port}");
        measure(&Plan {
            subscribers: vec![format!("{base}{}", server.sub_path); n],
            publisher: format!("{base}{}", server.pub_path),
            pids: vec![child.id()],
            rate: cli.run.rate,
            seconds: cli.run.seconds,
            client_threads: cli.run.client_threads,
        })
    });
    stop(&mut child);
    let outcome = outcome?;
    let mut result = outcome.delivery(|_| true);
    let cpu_s = outcome.cpu_s[0];
    let received = result["received"].as_u64().unwrap_or(0).max(1);
    let fields = json!({
        "bench": "relay_fanout",
        "server": server.name,
        "label": server.label,
        "rate_hz": cli.run.rate,
        "seconds": cli.run.seconds,
        "frame_bytes": outcome.frame_bytes,
        "server_cpu_pct": outcome.share_pct(cpu_s),
        // The server's whole cost (its threads and the kernel's work for its sockets) per
        // frame delivered to one subscriber.
        "server_cpu_us_per_delivery": (cpu_s * 1e6 / received as f64 * 100.0).round() / 100.0,
        "server_peak_rss_mib": (outcome.peak_rss_kib[0] as f64 / 1024.0 * 10.0).round() / 10.0,
    });
    merge(&mut result, fields);
    merge(&mut result, outcome.stall_fields());
    Ok(result)
}
