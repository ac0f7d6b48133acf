//! Frames in: cameras, live streams, video files and images, through OpenCV.
//!
//! A live source is read as fast as it delivers and handed on latest-wins, so a slow inference
//! only ever sees the newest picture; a video file hands on every frame (a blocking queue), paced
//! at the file's own rate when something consumes the frames live.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use kamen_protocol::ClockNote;
use opencv::core::{Mat, MatTraitConst, MatTraitConstManual};
use opencv::prelude::*;
use opencv::{imgcodecs, imgproc, videoio};

use crate::cli::SourceSpec;
use crate::clock::{ContainerClock, StrictClock};
use crate::error::TrackerError;
use crate::handoff::Handoff;

/// One captured picture.
pub struct Frame {
    /// 0-based index in the source (a looped video starts again at 0).
    pub index: u64,
    /// Counts every captured frame, including those a live source dropped.
    pub seq: u64,
    /// Capture time, microseconds since the Unix epoch.
    pub t_us: u64,
    pub width: u32,
    pub height: u32,
    /// Packed RGB, what the face mesh takes.
    pub rgb: Vec<u8>,
    /// The BGR picture, kept only for the preview.
    pub bgr: Option<Mat>,
    /// The first frame after a jump (a loop restarted the video): tracking must start afresh.
    pub discontinuity: bool,
    /// Set when the source's clock could not give `t_us` as it was.
    pub clock: Option<ClockNote>,
}

/// An opened source, ready to be read on a capture thread.
pub enum Source {
    Live {
        name: String,
        capture: videoio::VideoCapture,
    },
    Video(Video),
    Image {
        path: PathBuf,
        bgr: Mat,
    },
}

pub struct Video {
    pub path: PathBuf,
    capture: videoio::VideoCapture,
    pub fps: f64,
    /// Frames the container announces (0 when unknown).
    pub frame_count: u64,
}

/// OpenCV and FFmpeg print their own warnings on stderr (a missing camera, a damaged packet);
/// the tracker reports problems itself, in one line. Users can still ask for them with
/// `OPENCV_LOG_LEVEL` and `OPENCV_FFMPEG_LOGLEVEL`.
pub fn quiet_opencv_logs() {
    if std::env::var_os("OPENCV_LOG_LEVEL").is_none() {
        // OpenCV read its variable when it was loaded: set the level directly.
        let _ = opencv::core::set_log_level(opencv::core::LogLevel::LOG_LEVEL_ERROR);
    }
    if std::env::var_os("OPENCV_FFMPEG_LOGLEVEL").is_none() {
        // Read when the first video is opened. AV_LOG_QUIET.
        // SAFETY: called at the start of main, before any other thread exists.
        unsafe { std::env::set_var("OPENCV_FFMPEG_LOGLEVEL", "-8") };
    }
}

/// The backend for files and streams: FFmpeg where OpenCV has it (trying the others on a file
/// FFmpeg cannot read only adds their error messages).
fn file_backend() -> i32 {
    if videoio::has_backend(videoio::VideoCaptureAPIs::CAP_FFMPEG).unwrap_or(false) {
        videoio::CAP_FFMPEG
    } else {
        videoio::CAP_ANY
    }
}

pub fn now_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as u64)
}

/// What to ask of a camera; OpenCV picks the closest mode the device has.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct CameraMode {
    pub size: Option<(u32, u32)>,
    pub fps: Option<f64>,
}

impl CameraMode {
    fn apply(&self, capture: &mut videoio::VideoCapture) -> Result<(), TrackerError> {
        if let Some((width, height)) = self.size {
            capture.set(videoio::CAP_PROP_FRAME_WIDTH, f64::from(width))?;
            capture.set(videoio::CAP_PROP_FRAME_HEIGHT, f64::from(height))?;
        }
        if let Some(fps) = self.fps {
            capture.set(videoio::CAP_PROP_FPS, fps)?;
        }
        Ok(())
    }
}

impl Source {
    pub fn open(spec: &SourceSpec, camera: &CameraMode) -> Result<Source, TrackerError> {
        match spec {
            SourceSpec::Camera(index) => open_camera(*index, camera),
            SourceSpec::Live(name) => {
                let device = name.starts_with("/dev/");
                if device && !Path::new(name).exists() {
                    return Err(TrackerError::LiveUnavailable(format!(
                        "{name}: no such device"
                    )));
                }
                let api = if device {
                    videoio::CAP_V4L2
                } else {
                    file_backend()
                };
                let mut capture = videoio::VideoCapture::from_file(name, api)?;
                if !capture.is_opened()? {
                    return Err(TrackerError::LiveUnavailable(format!(
                        "{name} could not be opened"
                    )));
                }
                if device {
                    camera.apply(&mut capture)?;
                }
                Ok(Source::Live {
                    name: name.clone(),
                    capture,
                })
            }
            SourceSpec::File(path) => open_file(path),
        }
    }

    /// What the source is, for the log.
    pub fn describe(&self) -> String {
        match self {
            Source::Live { name, capture } => {
                let w = capture.get(videoio::CAP_PROP_FRAME_WIDTH).unwrap_or(0.0);
                let h = capture.get(videoio::CAP_PROP_FRAME_HEIGHT).unwrap_or(0.0);
                let fps = capture.get(videoio::CAP_PROP_FPS).unwrap_or(0.0);
                format!("{name} ({w}×{h} at {fps:.0} fps)")
            }
            Source::Video(v) => format!(
                "{} ({} frames at {:.2} fps)",
                v.path.display(),
                v.frame_count,
                v.fps
            ),
            Source::Image { path, bgr } => {
                format!("{} ({}×{} image)", path.display(), bgr.cols(), bgr.rows())
            }
        }
    }
}

fn open_camera(index: u32, mode: &CameraMode) -> Result<Source, TrackerError> {
    let device = format!("/dev/video{index}");
    // V4L2 directly on Linux: other backends (GStreamer) only add start-up time and warnings.
    let api = if cfg!(target_os = "linux") {
        videoio::CAP_V4L2
    } else {
        videoio::CAP_ANY
    };
    let camera_index = i32::try_from(index).unwrap_or(i32::MAX);
    let mut capture = videoio::VideoCapture::new(camera_index, api)?;
    if !capture.is_opened()? {
        let exists = !cfg!(target_os = "linux") || Path::new(&device).exists();
        return Err(if exists {
            TrackerError::CameraUnavailable { index, device }
        } else {
            TrackerError::NoSuchCamera { index, device }
        });
    }
    mode.apply(&mut capture)?;
    Ok(Source::Live {
        name: format!("camera {index}"),
        capture,
    })
}

fn open_file(path: &Path) -> Result<Source, TrackerError> {
    if !path.exists() {
        return Err(TrackerError::MissingFile(path.to_path_buf()));
    }
    if imgcodecs::have_image_reader(path).unwrap_or(false) {
        let bgr = imgcodecs::imread(path, imgcodecs::IMREAD_COLOR)?;
        if bgr.empty() {
            return Err(TrackerError::Unreadable(path.to_path_buf()));
        }
        return Ok(Source::Image {
            path: path.to_path_buf(),
            bgr,
        });
    }
    let capture = videoio::VideoCapture::from_file(path, file_backend())?;
    if !capture.is_opened()? {
        return Err(TrackerError::Unreadable(path.to_path_buf()));
    }
    let fps = capture.get(videoio::CAP_PROP_FPS)?;
    let count = capture.get(videoio::CAP_PROP_FRAME_COUNT)?;
    Ok(Source::Video(Video {
        path: path.to_path_buf(),
        capture,
        fps: if fps.is_finite() && fps > 0.0 && fps <= 1000.0 {
            fps
        } else {
            30.0
        },
        frame_count: if count.is_finite() && count > 0.0 && count < 1e9 {
            count as u64
        } else {
            0
        },
    }))
}

/// BGR (or gray, or BGRA) from OpenCV to packed RGB.
pub fn to_rgb(bgr: &Mat) -> Result<(u32, u32, Vec<u8>), TrackerError> {
    let code = match bgr.channels() {
        1 => imgproc::COLOR_GRAY2RGB,
        4 => imgproc::COLOR_BGRA2RGB,
        _ => imgproc::COLOR_BGR2RGB,
    };
    let mut rgb = Mat::default();
    imgproc::cvt_color_def(bgr, &mut rgb, code)?;
    let data = if rgb.is_continuous() {
        rgb.data_bytes()?.to_vec()
    } else {
        rgb.try_clone()?.data_bytes()?.to_vec()
    };
    Ok((rgb.cols() as u32, rgb.rows() as u32, data))
}

/// Reading frames until the end, a stop request or an error.
pub struct Capture {
    pub stop: Arc<AtomicBool>,
    /// Keep the BGR picture for the preview.
    pub keep_bgr: bool,
}

impl Capture {
    fn frame(
        &self,
        bgr: Mat,
        index: u64,
        seq: u64,
        (t_us, clock): (u64, Option<ClockNote>),
    ) -> Result<Frame, TrackerError> {
        let (width, height, rgb) = to_rgb(&bgr)?;
        Ok(Frame {
            index,
            seq,
            t_us,
            width,
            height,
            rgb,
            bgr: self.keep_bgr.then_some(bgr),
            discontinuity: false,
            clock,
        })
    }

    /// A camera or stream: read continuously, hand on latest-wins.
    pub fn live(
        &self,
        name: &str,
        mut capture: videoio::VideoCapture,
        out: &Handoff<Frame>,
    ) -> Result<(), TrackerError> {
        let mut seq = 0u64;
        let mut failures = 0u32;
        let mut clock = StrictClock::default();
        while !self.stop.load(Ordering::Relaxed) {
            let mut bgr = Mat::default();
            let ok = capture.read(&mut bgr)?;
            let t_us = now_us();
            if !ok || bgr.empty() {
                // A camera may hiccup; one that stays silent for ~2 s is gone.
                failures += 1;
                if failures > 40 {
                    return Err(TrackerError::LiveUnavailable(format!(
                        "{name} stopped delivering frames (unplugged, or taken by another program?)"
                    )));
                }
                std::thread::sleep(Duration::from_millis(50));
                continue;
            }
            failures = 0;
            let frame = self.frame(bgr, seq, seq, clock.stamp(t_us))?;
            seq += 1;
            if !out.push(frame) {
                break;
            }
        }
        Ok(())
    }

    /// A video file: every frame, paced at the file's rate when `paced`. Timestamps follow the
    /// file's own clock, so a `--fast` run records the same timing as a paced one.
    pub fn video(
        &self,
        mut video: Video,
        paced: bool,
        looping: bool,
        out: &Handoff<Frame>,
    ) -> Result<(), TrackerError> {
        let start_us = now_us();
        let start = Instant::now();
        let mut seq = 0u64;
        let mut stamps = StrictClock::default();
        // Where the current pass starts on the timeline (µs after `start`).
        let mut pass_offset_us = 0u64;
        let mut pass = 0u32;
        loop {
            let mut index = 0u64;
            let mut container = ContainerClock::new(video.fps);
            let mut last_pos_us = 0u64;
            while !self.stop.load(Ordering::Relaxed) {
                let mut bgr = Mat::default();
                if !video.capture.read(&mut bgr)? || bgr.empty() {
                    break;
                }
                let (pos_us, container_note) =
                    container.next(video.capture.get(videoio::CAP_PROP_POS_MSEC)?);
                last_pos_us = pos_us;
                let offset_us = pass_offset_us + pos_us;
                if paced {
                    sleep_until(start + Duration::from_micros(offset_us), &self.stop);
                }
                let (t_us, nudged) = stamps.stamp(start_us + offset_us);
                let mut frame = self.frame(bgr, index, seq, (t_us, nudged.or(container_note)))?;
                frame.discontinuity = pass > 0 && index == 0;
                index += 1;
                seq += 1;
                if !out.push(frame) {
                    return Ok(());
                }
            }
            if self.stop.load(Ordering::Relaxed) {
                break;
            }
            if pass == 0 {
                check_complete(&video, index)?;
            }
            if !looping || index == 0 {
                break;
            }
            pass += 1;
            pass_offset_us += last_pos_us + container.interval_us();
            video.capture = videoio::VideoCapture::from_file(&video.path, file_backend())?;
        }
        Ok(())
    }

    /// An image: one frame.
    pub fn image(&self, bgr: Mat, out: &Handoff<Frame>) -> Result<(), TrackerError> {
        out.push(self.frame(bgr, 0, 0, (now_us(), None))?);
        Ok(())
    }
}

/// A video that stops decoding well before the frames its container announces is damaged.
fn check_complete(video: &Video, decoded: u64) -> Result<(), TrackerError> {
    let expected = video.frame_count;
    if decoded == 0 {
        return Err(TrackerError::NoFrames(video.path.clone()));
    }
    // Containers without an index estimate their length from the bit rate: allow 10 %.
    if expected > 0 && (decoded as f64) < 0.9 * expected as f64 {
        return Err(TrackerError::CorruptVideo {
            path: video.path.clone(),
            decoded,
            expected,
        });
    }
    Ok(())
}

/// Sleeps until `deadline`, waking early when asked to stop.
pub fn sleep_until(deadline: Instant, stop: &AtomicBool) {
    const SLICE: Duration = Duration::from_millis(50);
    loop {
        let now = Instant::now();
        if now >= deadline || stop.load(Ordering::Relaxed) {
            return;
        }
        std::thread::sleep((deadline - now).min(SLICE));
    }
}
