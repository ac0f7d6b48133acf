//! Puts the stages together: source → capture thread → inference thread → outputs, with the
//! preview on the main thread.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicU32, Ordering};
use std::thread;
use std::time::Duration;

use crate::analysis::Analyzer;
use crate::cli::{Cli, Input, Settings, SourceSpec, clean_id};
use crate::config::{TrackerConfig, default_profile_path, load_profile};
use crate::control::Control;
use crate::error::TrackerError;
use crate::handoff::Handoff;
use crate::idle::{IDLE_FPS, IdleFace};
use crate::log;
use crate::outputs::Outputs;
use crate::pipeline::{IdlePlayback, Pipeline, Replay};
use crate::preview::{self, PreviewFrame};
use crate::publish::{PublishReport, Publisher};
use crate::record::JsonlWriter;
use crate::source::{Capture, Frame, Source};
use crate::stats::Snapshot;
use crate::vmc::VmcSender;

/// Frames a video may run ahead of inference.
const VIDEO_QUEUE: usize = 4;
/// How long a stop waits for the capture thread: one stuck in a read of a stalled stream only
/// returns at OpenCV's timeout (tens of seconds), and is left to end with the process.
const CAPTURE_GRACE: Duration = Duration::from_secs(1);

pub fn run(cli: Cli) -> Result<(), TrackerError> {
    let settings = Settings::from_cli(cli)?;
    let config = TrackerConfig::load(settings.config.as_deref())?;
    if settings.print_config {
        println!("{}", config.to_json());
        return Ok(());
    }
    let control = Arc::new(Control::default());
    install_interrupt_handler(&control)?;
    match settings.input.clone() {
        Input::Replay(path) => replay(&settings, &config, &control, &path),
        Input::Track(spec) => track(&settings, &config, &control, &spec),
        Input::Idle { seconds, seed } => idle(&settings, &config, &control, seconds, seed),
    }
}

/// First Ctrl-C (or SIGTERM): stop cleanly. Second: leave at once.
fn install_interrupt_handler(control: &Arc<Control>) -> Result<(), TrackerError> {
    let control = Arc::clone(control);
    let count = AtomicU32::new(0);
    ctrlc::set_handler(move || {
        if count.fetch_add(1, Ordering::SeqCst) == 0 {
            log::info("stopping (press Ctrl-C again to quit at once)");
            control.stop();
        } else {
            std::process::exit(130);
        }
    })
    .map_err(|e| TrackerError::Output {
        what: "Ctrl-C handler".into(),
        reason: e.to_string(),
    })
}

fn open_outputs(
    settings: &Settings,
    config: &TrackerConfig,
    control: &Arc<Control>,
) -> Result<Outputs, TrackerError> {
    let jsonl = settings
        .jsonl
        .as_deref()
        .map(JsonlWriter::create)
        .transpose()?;
    let vmc = settings
        .vmc
        .map(|target| VmcSender::new(target, config.vmc.clone()))
        .transpose()?;
    let publisher = match &settings.publish {
        Some(target) => {
            let control = Arc::clone(control);
            let publisher = Publisher::start(target.clone(), move || control.stop())?;
            publisher.wait_first_attempt();
            Some(publisher)
        }
        None => None,
    };
    Ok(Outputs::new(jsonl, vmc, publisher, settings.format))
}

fn replay(
    settings: &Settings,
    config: &TrackerConfig,
    control: &Arc<Control>,
    path: &Path,
) -> Result<(), TrackerError> {
    if !path.is_file() {
        return Err(TrackerError::MissingFile(path.to_path_buf()));
    }
    if let Some(jsonl) = &settings.jsonl
        && jsonl.canonicalize().ok() == path.canonicalize().ok()
    {
        return Err(TrackerError::Usage(
            "--jsonl would overwrite the recording being replayed".into(),
        ));
    }
    let outputs = open_outputs(settings, config, control)?;
    log::info(&format!("replaying {}", path.display()));
    play(outputs, |outputs| {
        Replay {
            path,
            looping: settings.looping,
            fast: settings.fast,
            source_id: settings.source_id.clone(),
            control,
        }
        .run(outputs)
    })
}

fn idle(
    settings: &Settings,
    config: &TrackerConfig,
    control: &Arc<Control>,
    seconds: Option<f64>,
    seed: u64,
) -> Result<(), TrackerError> {
    let outputs = open_outputs(settings, config, control)?;
    log::info(&format!(
        "generating an idle face at {IDLE_FPS} fps (seed {seed}){}",
        match seconds {
            Some(s) => format!(" for {s} s"),
            None => String::new(),
        }
    ));
    play(outputs, |outputs| {
        IdlePlayback {
            face: IdleFace::new(seed, config.rig.clone()),
            duration: seconds.map(Duration::from_secs_f64),
            source_id: clean_id(settings.source_id.as_deref().unwrap_or("idle")),
            control,
        }
        .run(outputs)
    })
}

/// Runs a source that feeds the outputs itself (a replay, the idle face), then closes the
/// outputs and prints the summary.
fn play(
    mut outputs: Outputs,
    run: impl FnOnce(&mut Outputs) -> Result<Snapshot, TrackerError>,
) -> Result<(), TrackerError> {
    let result = run(&mut outputs);
    let report = outputs.finish();
    let figures = result?;
    summarize(&figures, report?.as_ref(), 0);
    Ok(())
}

fn track(
    settings: &Settings,
    config: &TrackerConfig,
    control: &Arc<Control>,
    spec: &SourceSpec,
) -> Result<(), TrackerError> {
    let source = Source::open(spec, &settings.camera)?;
    let is_image = matches!(source, Source::Image { .. });
    let profile_path = settings.profile.clone().or_else(default_profile_path);
    let profile = match &profile_path {
        Some(path) => load_profile(path)?,
        None => None,
    };
    if let (Some(path), None, false) = (&settings.profile, &profile, settings.calibrate) {
        return Err(TrackerError::Profile {
            path: path.clone(),
            reason: "no such file (create it with --calibrate)".into(),
        });
    }
    let source_id = settings
        .source_id
        .clone()
        .unwrap_or_else(|| spec.default_id());
    let analyzer = Analyzer::new(
        &config
            .mesh
            .mesh_config(is_image, settings.threads, settings.model),
        config.rig.clone(),
        profile,
        clean_id(&source_id),
    )?;
    log::info(&format!("tracking {}", source.describe()));
    let preview_on = settings.preview
        && match preview::display_problem() {
            None => true,
            Some(problem) => {
                log::info(&format!("{problem}: running without a preview"));
                false
            }
        };
    let outputs = open_outputs(settings, config, control)?;
    let relay = outputs.relay_status();
    let paced = settings.paced(preview_on);
    if settings.looping && !matches!(source, Source::Video(_)) {
        log::warn("--loop applies to videos and replays; ignored");
    }

    let feed: Arc<Handoff<Frame>> = Arc::new(match source {
        Source::Live { .. } => Handoff::latest(),
        _ => Handoff::queue(VIDEO_QUEUE),
    });
    let preview_feed: Option<Arc<Handoff<PreviewFrame>>> =
        preview_on.then(|| Arc::new(Handoff::latest()));

    let capture = Capture {
        stop: control.stop_flag(),
        keep_bgr: preview_on,
    };
    let looping = settings.looping;
    let capture_feed = Arc::clone(&feed);
    let capture_thread = spawn("capture", move || {
        let result = match source {
            Source::Live { name, capture: cap } => capture.live(&name, cap, &capture_feed),
            Source::Video(video) => capture.video(video, paced, looping, &capture_feed),
            Source::Image { bgr, .. } => capture.image(bgr, &capture_feed),
        };
        capture_feed.close();
        result
    })?;

    let pipeline = Pipeline {
        analyzer,
        outputs,
        control: Arc::clone(control),
        preview: preview_feed.clone(),
        progress: !preview_on,
        calibration_frames: if is_image {
            1
        } else {
            config.calibration_frames
        },
        calibrate_at_start: settings.calibrate,
        profile_path,
    };
    let inference_feed = Arc::clone(&feed);
    let inference_preview = preview_feed.clone();
    let inference_thread = spawn("inference", move || {
        let result = pipeline.run(&inference_feed);
        // Unblock the capture thread and end the preview, whatever happened.
        inference_feed.close();
        if let Some(preview) = inference_preview {
            preview.close();
        }
        Ok(result)
    })?;

    if let Some(preview_feed) = &preview_feed {
        preview::run(preview_feed, control, &relay, is_image);
    }
    let (tracked, outputs) = match join(inference_thread) {
        Ok((tracked, outputs)) => (tracked, Some(outputs)),
        Err(panicked) => (Err(panicked), None),
    };
    if tracked.is_err() {
        control.stop();
    }
    // Also after a failure: the relay gets its 1000 close, the recording its last line.
    let report = outputs.map(Outputs::finish).transpose();
    let captured = if control.stopped() {
        join_within(capture_thread, CAPTURE_GRACE)
    } else {
        join(capture_thread)
    };
    let figures = tracked?;
    let report = report?.flatten();
    summarize(&figures, report.as_ref(), feed.replaced());
    // A damaged video is reported after what could be tracked of it.
    captured
}

fn summarize(figures: &Snapshot, report: Option<&PublishReport>, dropped: u64) {
    log::info(&format!(
        "done: {} frames, {} with a face, {:.1} fps mean (inference {:.1} ms per frame)",
        figures.frames, figures.faces, figures.mean_fps, figures.mean_inference_ms
    ));
    if dropped > 0 {
        log::info(&format!(
            "{dropped} frames of the live source skipped while inference was busy (the newest wins)"
        ));
    }
    if let Some(report) = report {
        log::info(&format!(
            "relay: {} of {} frames sent over {} connection{}",
            report.sent,
            report.offered,
            report.connections,
            if report.connections == 1 { "" } else { "s" }
        ));
    }
}

fn spawn<T: Send + 'static>(
    name: &str,
    f: impl FnOnce() -> Result<T, TrackerError> + Send + 'static,
) -> Result<thread::JoinHandle<Result<T, TrackerError>>, TrackerError> {
    thread::Builder::new()
        .name(name.into())
        .spawn(f)
        .map_err(|e| TrackerError::Output {
            what: format!("{name} thread"),
            reason: e.to_string(),
        })
}

/// [`join`], unless the thread is still busy after `grace`: then it is left running.
fn join_within(
    handle: thread::JoinHandle<Result<(), TrackerError>>,
    grace: Duration,
) -> Result<(), TrackerError> {
    let deadline = std::time::Instant::now() + grace;
    while !handle.is_finished() {
        if std::time::Instant::now() >= deadline {
            log::info("the source did not stop in time (a stalled stream?): not waiting for it");
            return Ok(());
        }
        thread::sleep(Duration::from_millis(10));
    }
    join(handle)
}

fn join<T>(handle: thread::JoinHandle<Result<T, TrackerError>>) -> Result<T, TrackerError> {
    let name = handle.thread().name().unwrap_or("worker").to_string();
    handle.join().unwrap_or_else(|_| {
        Err(TrackerError::Output {
            what: format!("{name} thread"),
            reason: "panicked".into(),
        })
    })
}
