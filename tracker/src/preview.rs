//! The preview window (OpenCV highgui): the frame, its landmarks, FPS, inference time and the
//! relay state. Keys: `q`/Esc quit, `m` mirrors, `c` calibrates. It runs on the main thread
//! (the GUI toolkit wants that) and takes frames latest-wins, so drawing never slows tracking.

use std::time::Duration;

use opencv::core::{self, Mat, Point, Rect, Scalar};
use opencv::prelude::*;
use opencv::{highgui, imgproc};

use crate::control::Control;
use crate::error::TrackerError;
use crate::handoff::{Handoff, Popped};
use crate::log;
use crate::publish::{RelayState, RelayStatus};

const WINDOW: &str = "kamen-tracker";

/// What one preview picture shows.
pub struct PreviewFrame {
    pub bgr: Mat,
    pub landmarks: Option<Vec<[f32; 3]>>,
    pub fps: f64,
    pub inference_ms: f64,
    /// Calibration progress: frames captured of frames needed.
    pub calibration: Option<(usize, usize)>,
}

/// Why there can be no preview, if there cannot. OpenCV's GUI aborts the whole process when
/// it cannot reach a display, so the display is tried first.
pub fn display_problem() -> Option<String> {
    if !cfg!(target_os = "linux") {
        return None;
    }
    let display = std::env::var("DISPLAY").unwrap_or_default();
    if display.is_empty() {
        return Some("no display (DISPLAY is not set)".into());
    }
    match x11rb::connect(Some(&display)) {
        Ok(_) => None,
        Err(e) => Some(format!("cannot open display {display} ({e})")),
    }
}

/// Runs the window until the frames end (or, with `hold_last`, until the user quits).
pub fn run(feed: &Handoff<PreviewFrame>, control: &Control, relay: &RelayStatus, hold_last: bool) {
    if let Err(e) = show(feed, control, relay, hold_last) {
        log::warn(&format!("preview closed: {e}; tracking goes on without it"));
    }
    feed.close();
    let _ = highgui::destroy_all_windows();
}

fn show(
    feed: &Handoff<PreviewFrame>,
    control: &Control,
    relay: &RelayStatus,
    hold_last: bool,
) -> Result<(), TrackerError> {
    // GUI_NORMAL: no Qt toolbar and status bar, just the picture.
    highgui::named_window(
        WINDOW,
        highgui::WINDOW_AUTOSIZE | highgui::WINDOW_KEEPRATIO | highgui::WINDOW_GUI_NORMAL,
    )?;
    let mut mirrored = false;
    let mut last: Option<PreviewFrame> = None;
    let mut ended = false;
    while !control.stopped() {
        let mut redraw = false;
        if !ended {
            match feed.pop_timeout(Duration::from_millis(10)) {
                Popped::Item(frame) => {
                    last = Some(frame);
                    redraw = true;
                }
                Popped::Empty => {}
                Popped::Closed if hold_last => ended = true,
                Popped::Closed => return Ok(()),
            }
        }
        let key = highgui::wait_key(if ended { 30 } else { 1 })?;
        match key & 0xff {
            _ if key < 0 => {}
            27 | 0x71 => {
                control.stop();
                return Ok(());
            }
            0x6d => {
                mirrored = !mirrored;
                redraw = true;
            }
            0x63 => control.request_calibration(),
            _ => {}
        }
        if highgui::get_window_property(WINDOW, highgui::WND_PROP_VISIBLE)? < 1.0 {
            control.stop();
            return Ok(());
        }
        if let (true, Some(frame)) = (redraw, &last) {
            highgui::imshow(WINDOW, &render(frame, mirrored, relay.get())?)?;
        }
    }
    Ok(())
}

fn render(frame: &PreviewFrame, mirrored: bool, relay: RelayState) -> Result<Mat, TrackerError> {
    let mut img = frame.bgr.try_clone()?;
    if let Some(points) = &frame.landmarks {
        for (i, p) in points.iter().enumerate() {
            // The ten iris points stand out from the mesh.
            let (color, radius) = if i >= 468 {
                (Scalar::new(0.0, 200.0, 255.0, 0.0), 2)
            } else {
                (Scalar::new(80.0, 230.0, 80.0, 0.0), 1)
            };
            let center = Point::new(p[0].round() as i32, p[1].round() as i32);
            imgproc::circle(&mut img, center, radius, color, -1, imgproc::LINE_8, 0)?;
        }
    }
    if mirrored {
        let mut flipped = Mat::default();
        core::flip(&img, &mut flipped, 1)?;
        img = flipped;
    }
    let face = if frame.landmarks.is_some() {
        "face"
    } else {
        "no face"
    };
    let mut lines = vec![
        format!("{:.1} fps  {:.1} ms  {face}", frame.fps, frame.inference_ms),
        format!("relay: {}", relay.label()),
    ];
    if let Some((done, needed)) = frame.calibration {
        lines.push(format!("calibrating {done}/{needed}: neutral face"));
    }
    lines.push("q quit  m mirror  c calibrate".into());
    let scale = (f64::from(img.cols()) / 640.0).clamp(0.4, 1.0);
    let line_height = (28.0 * scale) as i32;
    let band = Rect::new(0, 0, img.cols(), line_height * lines.len() as i32 + 6);
    let mut roi = Mat::roi_mut(&mut img, band)?;
    let mut shaded = Mat::default();
    roi.convert_to(&mut shaded, -1, 0.45, 0.0)?;
    shaded.copy_to(&mut roi)?;
    drop(roi);
    for (i, text) in lines.iter().enumerate() {
        imgproc::put_text(
            &mut img,
            text,
            Point::new(6, line_height * (i as i32 + 1) - 4),
            imgproc::FONT_HERSHEY_SIMPLEX,
            0.6 * scale,
            Scalar::new(255.0, 255.0, 255.0, 0.0),
            1,
            imgproc::LINE_AA,
            false,
        )?;
    }
    Ok(img)
}
