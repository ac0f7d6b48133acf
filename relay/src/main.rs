use std::process::ExitCode;

use clap::Parser;
use kamen_relay::{Args, Relay};
use tokio::signal::unix::{SignalKind, signal};
use tracing_subscriber::EnvFilter;

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        // async-nats logs every failed reconnection attempt; the relay logs each change of the
        // connection's state once instead.
        .with_env_filter(
            EnvFilter::try_from_default_env().unwrap_or_else(|_| "info,async_nats=off".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let args = Args::parse();
    match run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("kamen-relay: error: {err:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(args: Args) -> anyhow::Result<()> {
    let settings = args.resolve()?;
    // Each websocket is a file descriptor: allow as many as the hard limit does.
    if let Err(err) = rlimit::increase_nofile_limit(u64::MAX) {
        tracing::warn!("cannot raise the open-file limit: {err}");
    }
    let runtime = tokio::runtime::Runtime::new()?;
    runtime.block_on(async {
        let mut terminate = signal(SignalKind::terminate())?;
        let relay = Relay::start(settings).await?;
        print!("{}", relay.banner());
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {}
            _ = terminate.recv() => {}
        }
        tracing::info!("stopping: closing every connection");
        relay.shutdown().await;
        Ok(())
    })
}
