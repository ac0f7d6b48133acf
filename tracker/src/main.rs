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
    one_malloc_arena();
    source::quiet_opencv_logs();
    match app::run(cli::Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            log::error(&e.to_string());
            ExitCode::from(e.exit_code())
        }
    }
}

/// glibc gives each thread that allocates (OpenCV's decoder, the inference runtime's pool) its own
/// heap arena; their idle free pages were 12 MB of the tracker's peak memory. One arena costs no
/// measurable speed here: the threads allocate little once running.
fn one_malloc_arena() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: called first in main, before any other thread exists or allocates.
    unsafe {
        libc::mallopt(libc::M_ARENA_MAX, 1);
    }
}
