//! The inference stage: takes captured frames, tracks them, and fans the result out to the
//! outputs and the preview. Also the replay loop, which feeds recorded frames to the same
//! outputs, and the idle loop, which feeds them the generated idle face.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use kamen_protocol::RecordedFrame;

use crate::analysis::{Analyzer, Calibration};
use crate::clock::StrictClock;
use crate::config::save_profile;
use crate::control::Control;
use crate::error::TrackerError;
use crate::handoff::{Handoff, Popped};
use crate::idle::{IDLE_FPS, IdleFace};
use crate::log;
use crate::outputs::Outputs;
use crate::preview::{BARS, PreviewFrame, strongest_shapes};
use crate::publish::RelayStatus;
use crate::record::Recording;
use crate::source::{Frame, now_us, sleep_until};
use crate::stats::{Meter, Progress, Snapshot};

/// Progress lines on stderr (when there is no preview window) come this often.
const PROGRESS_EVERY: Duration = Duration::from_secs(2);
/// How often a wait for the next captured frame looks at the stop flag.
const STOP_POLL: Duration = Duration::from_millis(50);

pub struct Pipeline {
    pub analyzer: Analyzer,
    pub outputs: Outputs,
    pub control: Arc<Control>,
    pub preview: Option<Arc<Handoff<PreviewFrame>>>,
    /// Print progress lines (there is no window showing the FPS).
    pub progress: bool,
    pub calibration_frames: usize,
    pub calibrate_at_start: bool,
    /// Where a calibration is saved.
    pub profile_path: Option<PathBuf>,
}

impl Pipeline {
    /// Tracks until the frames end, a stop is requested or something fails. Returns the figures
    /// (or the failure) and, in every case, the outputs, still open for the caller to finish.
    pub fn run(mut self, feed: &Handoff<Frame>) -> (Result<Snapshot, TrackerError>, Outputs) {
        let result = self.track(feed);
        (result, self.outputs)
    }

    fn track(&mut self, feed: &Handoff<Frame>) -> Result<Snapshot, TrackerError> {
        let mut meter = Meter::default();
        let mut progress = Progress::new(PROGRESS_EVERY);
        let relay = self.outputs.relay_status();
        let mut calibration = self.calibrate_at_start.then(|| self.start_calibration());
        while let Some(frame) = next_frame(feed, &self.control) {
            if self.control.take_calibration_request() {
                calibration = Some(self.start_calibration());
            }
            if frame.discontinuity {
                self.analyzer.restart();
            }
            let started = Instant::now();
            let analysis = self.analyzer.analyze(&frame)?;
            let inference = started.elapsed();
            let landmarks = analysis.landmarks.filter(|_| analysis.params.face);
            let face = landmarks.as_deref().map(|landmarks| kamen_rig::FaceInput {
                landmarks,
                shapes: analysis.blendshapes.as_ref().map(|b| &b.0),
            });
            if let (Some(run), Some(face)) = (&mut calibration, face)
                && let Some(profile) = run.push(face, frame.width, frame.height)
            {
                self.finish_calibration(profile)?;
                calibration = None;
            }
            let record = RecordedFrame {
                frame: frame.index,
                t_us: frame.t_us,
                face: landmarks.is_some(),
                landmarks,
                blendshapes: analysis.blendshapes.filter(|_| analysis.params.face),
                params: analysis.params,
                clock: frame.clock,
            };
            self.outputs.emit(&record)?;
            let now = Instant::now();
            meter.record(now, record.face, inference);
            let figures = meter.snapshot();
            if let (Some(preview), Some(bgr)) = (&self.preview, frame.bgr) {
                preview.push(PreviewFrame {
                    bgr,
                    landmarks: record.landmarks,
                    fps: figures.fps,
                    inference_ms: figures.inference_ms,
                    calibration: calibration.as_ref().map(Calibration::progress),
                    shapes: strongest_shapes(&record.params.shapes, BARS),
                });
            }
            if self.progress && progress.due(now) {
                log::info(&progress_line(&figures, &relay));
            }
        }
        if let Some(run) = calibration {
            let (done, needed) = run.progress();
            log::warn(&format!(
                "calibration not finished: {done} of {needed} frames with a face; profile unchanged"
            ));
        }
        Ok(meter.snapshot())
    }

    fn start_calibration(&self) -> Calibration {
        log::info(&format!(
            "calibrating: look straight at the camera with a relaxed, neutral face ({} frames)",
            self.calibration_frames
        ));
        Calibration::new(self.calibration_frames)
    }

    fn finish_calibration(&mut self, profile: kamen_rig::Profile) -> Result<(), TrackerError> {
        if let Some(path) = &self.profile_path {
            save_profile(path, &profile)?;
            log::info(&format!("calibration saved to {}", path.display()));
        } else {
            log::warn("calibration applied but not saved: no config directory (use --profile)");
        }
        self.analyzer.set_profile(profile);
        Ok(())
    }
}

/// The next captured frame; `None` when the source ended or a stop was requested. The wait
/// looks at the stop flag: a stalled stream may deliver nothing until OpenCV's read timeout.
fn next_frame(feed: &Handoff<Frame>, control: &Control) -> Option<Frame> {
    while !control.stopped() {
        match feed.pop_timeout(STOP_POLL) {
            Popped::Item(frame) => return Some(frame),
            Popped::Closed => return None,
            Popped::Empty => {}
        }
    }
    None
}

pub fn progress_line(figures: &Snapshot, relay: &RelayStatus) -> String {
    format!(
        "{} frames, {} with a face, {:.1} fps, inference {:.1} ms, relay {}",
        figures.frames,
        figures.faces,
        figures.fps,
        figures.inference_ms,
        relay.get().label()
    )
}

/// Publishes a recording at its original pace (or as fast as possible), with `seq` renumbered
/// and `t_us` re-stamped to now, so that receivers see a live source.
pub struct Replay<'a> {
    pub path: &'a Path,
    pub looping: bool,
    pub fast: bool,
    pub source_id: Option<String>,
    pub control: &'a Control,
}

impl Replay<'_> {
    pub fn run(&self, outputs: &mut Outputs) -> Result<Snapshot, TrackerError> {
        let mut meter = Meter::default();
        let mut progress = Progress::new(PROGRESS_EVERY);
        let relay = outputs.relay_status();
        let start = Instant::now();
        let stop = self.control.stop_flag();
        let mut seq = 0u64;
        let mut clock = StrictClock::default();
        // Where the current pass starts on the replay's timeline.
        let mut pass_offset = Duration::ZERO;
        loop {
            let mut first_t_us = None;
            let mut last_rel = Duration::ZERO;
            let mut frames_in_pass = 0u64;
            for record in Recording::open(self.path)? {
                if self.control.stopped() {
                    return Ok(meter.snapshot());
                }
                let mut record = record?;
                let first = *first_t_us.get_or_insert(record.t_us);
                let rel = Duration::from_micros(record.t_us.saturating_sub(first));
                last_rel = rel;
                if !self.fast {
                    sleep_until(start + pass_offset + rel, &stop);
                }
                let (t_us, note) = clock.stamp(now_us());
                record.t_us = t_us;
                record.clock = note;
                record.params.t_us = t_us;
                record.params.seq = seq;
                if let Some(id) = &self.source_id {
                    record.params.source.clone_from(id);
                }
                outputs.emit(&record)?;
                seq += 1;
                frames_in_pass += 1;
                let now = Instant::now();
                meter.record(now, record.face, Duration::ZERO);
                if progress.due(now) {
                    log::info(&progress_line(&meter.snapshot(), &relay));
                }
            }
            if frames_in_pass == 0 {
                return Err(TrackerError::Recording {
                    path: self.path.to_path_buf(),
                    line: 0,
                    reason: "no frames in the recording".into(),
                });
            }
            if !self.looping || self.control.stopped() {
                return Ok(meter.snapshot());
            }
            // The next pass starts one mean frame interval after this one's last frame.
            let interval = if frames_in_pass > 1 {
                last_rel / (frames_in_pass - 1) as u32
            } else {
                Duration::from_millis(40)
            };
            pass_offset += last_rel + interval;
        }
    }
}

/// Publishes the generated idle face in real time, [`IDLE_FPS`] frames a second, until stopped
/// or `duration` is over. Frames the machine was too busy to send on time are skipped (as a live
/// camera's would be): the motion keeps to the clock and `seq` still counts up by one.
pub struct IdlePlayback<'a> {
    pub face: IdleFace,
    pub duration: Option<Duration>,
    pub source_id: String,
    pub control: &'a Control,
}

impl IdlePlayback<'_> {
    /// The face at `t` from the start, and how long it took to make.
    fn generate(&mut self, t: Duration) -> (kamen_rig::FaceParams, Duration) {
        let started = Instant::now();
        let params = self.face.at(t.as_secs_f64());
        (params, started.elapsed())
    }

    pub fn run(mut self, outputs: &mut Outputs) -> Result<Snapshot, TrackerError> {
        let fps = u64::from(IDLE_FPS);
        let frame_time = |index: u64| Duration::from_nanos(index * 1_000_000_000 / fps);
        let frame_at =
            |elapsed: Duration| (elapsed.as_nanos() * u128::from(fps) / 1_000_000_000) as u64;
        let duration = self.duration;
        let over = |index: u64| duration.is_some_and(|d| frame_time(index) >= d);
        let mut meter = Meter::default();
        let mut progress = Progress::new(PROGRESS_EVERY);
        let relay = outputs.relay_status();
        let stop = self.control.stop_flag();
        // Each frame is generated ahead and sent at its time.
        let mut index = 0u64;
        let mut seq = 0u64;
        let mut next = self.generate(frame_time(index));
        let mut clock = StrictClock::default();
        let start = Instant::now();
        while !over(index) {
            sleep_until(start + frame_time(index), &stop);
            if self.control.stopped() {
                break;
            }
            let due = frame_at(start.elapsed());
            if due > index {
                index = due;
                if over(index) {
                    break;
                }
                next = self.generate(frame_time(index));
            }
            let (params, generated) = next;
            let (t_us, note) = clock.stamp(now_us());
            let record = RecordedFrame {
                frame: index,
                t_us,
                face: true,
                landmarks: None,
                blendshapes: None,
                params: params.to_frame(seq, t_us, &self.source_id),
                clock: note,
            };
            outputs.emit(&record)?;
            seq += 1;
            let now = Instant::now();
            meter.record(now, true, generated);
            if progress.due(now) {
                log::info(&progress_line(&meter.snapshot(), &relay));
            }
            index += 1;
            next = self.generate(frame_time(index));
        }
        Ok(meter.snapshot())
    }
}
