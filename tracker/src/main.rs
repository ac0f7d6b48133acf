//! kamen-tracker: camera, video, image or recording in; face frames out to the relay, JSONL
//! files and VMC apps.

mod analysis;
mod app;
mod cli;
mod clock;
mod config;
mod control;
mod error;
mod handoff;
mod idle;
mod log;
mod outputs;
mod pipeline;
mod preview;
mod publish;
mod record;
mod source;
mod stats;
mod vmc;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    source::quiet_opencv_logs();
    match app::run(cli::Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            log::error(&e.to_string());
            ExitCode::from(e.exit_code())
        }
    }
}
