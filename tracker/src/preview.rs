//! The preview window (OpenCV highgui): the frame, its landmarks, FPS, inference time and the
//! relay state, and on `b` the strongest blendshapes as bars. Keys: `q`/Esc quit, `m` mirrors,
//! `b` shows or hides the bars, `c` calibrates. It runs on the main thread
//! (the GUI toolkit wants that) and takes frames latest-wins, so drawing never slows tracking.

use std::collections::BTreeMap;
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
    /// The strongest shapes sent on the wire, strongest first ([`strongest_shapes`]).
    pub shapes: Vec<(String, f32)>,
}

/// How many shapes the bars show.
pub const BARS: usize = 10;

/// The `n` strongest of a frame's shapes, strongest first (ties by name, so bars do not jump).
pub fn strongest_shapes(shapes: &BTreeMap<String, f32>, n: usize) -> Vec<(String, f32)> {
    let mut ranked: Vec<(&String, f32)> = shapes.iter().map(|(k, v)| (k, *v)).collect();
    ranked.sort_by(|a, b| b.1.total_cmp(&a.1).then_with(|| a.0.cmp(b.0)));
    ranked
        .into_iter()
        .take(n)
        .map(|(k, v)| (k.clone(), v))
        .collect()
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
    let mut view = View::default();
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
                view.mirrored = !view.mirrored;
                redraw = true;
            }
            0x62 => {
                view.bars = !view.bars;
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
            highgui::imshow(WINDOW, &render(frame, view, relay.get())?)?;
        }
    }
    Ok(())
}

/// What the user toggled.
#[derive(Debug, Clone, Copy, Default)]
struct View {
    mirrored: bool,
    bars: bool,
}

fn render(frame: &PreviewFrame, view: View, relay: RelayState) -> Result<Mat, TrackerError> {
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
    if view.mirrored {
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
    lines.push("q quit  m mirror  b shapes  c calibrate".into());
    let scale = (f64::from(img.cols()) / 640.0).clamp(0.4, 1.0);
    let line_height = (28.0 * scale) as i32;
    let band = Rect::new(0, 0, img.cols(), line_height * lines.len() as i32 + 6);
    shade(&mut img, band)?;
    for (i, text) in lines.iter().enumerate() {
        label(
            &mut img,
            text,
            Point::new(6, line_height * (i as i32 + 1) - 4),
            scale,
        )?;
    }
    if view.bars && !frame.shapes.is_empty() {
        draw_bars(&mut img, &frame.shapes, band.height, scale)?;
    }
    Ok(img)
}

/// The shapes as bars, in a shaded column at the right under the text band.
fn draw_bars(
    img: &mut Mat,
    shapes: &[(String, f32)],
    top: i32,
    scale: f64,
) -> Result<(), TrackerError> {
    let row = (22.0 * scale) as i32;
    let width = (img.cols() / 2).min((300.0 * scale) as i32);
    let height = (row * shapes.len() as i32 + 6).min(img.rows() - top);
    if width <= 0 || height <= 0 {
        return Ok(());
    }
    let left = img.cols() - width;
    shade(img, Rect::new(left, top, width, height))?;
    let bar_left = left + width / 2;
    let bar_room = f64::from(width / 2 - 6);
    for (i, (name, value)) in shapes.iter().enumerate() {
        let y = top + row * i as i32 + 3;
        if y + row > top + height {
            break;
        }
        label(img, name, Point::new(left + 4, y + row - 6), 0.9 * scale)?;
        let length = (bar_room * f64::from(value.clamp(0.0, 1.0))).round() as i32;
        if length > 0 {
            let bar = Rect::new(bar_left, y + 3, length, row - 6);
            let color = Scalar::new(80.0, 230.0, 80.0, 0.0);
            imgproc::rectangle(img, bar, color, -1, imgproc::LINE_8, 0)?;
        }
    }
    Ok(())
}

/// Darkens `area` so that text over it reads on any picture.
fn shade(img: &mut Mat, area: Rect) -> Result<(), TrackerError> {
    let mut roi = Mat::roi_mut(img, area)?;
    let mut shaded = Mat::default();
    roi.convert_to(&mut shaded, -1, 0.45, 0.0)?;
    shaded.copy_to(&mut roi)?;
    Ok(())
}

fn label(img: &mut Mat, text: &str, at: Point, scale: f64) -> Result<(), TrackerError> {
    imgproc::put_text(
        img,
        text,
        at,
        imgproc::FONT_HERSHEY_SIMPLEX,
        0.6 * scale,
        Scalar::new(255.0, 255.0, 255.0, 0.0),
        1,
        imgproc::LINE_AA,
        false,
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_strongest_shapes_come_first_and_ties_keep_their_order() {
        let shapes: BTreeMap<String, f32> = [
            ("jawOpen", 0.6),
            ("eyeBlinkLeft", 0.9),
            ("b", 0.1),
            ("a", 0.1),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        let names: Vec<String> = strongest_shapes(&shapes, 3)
            .into_iter()
            .map(|(k, _)| k)
            .collect();
        assert_eq!(names, ["eyeBlinkLeft", "jawOpen", "a"]);
    }

    #[test]
    fn the_bars_are_drawn_only_when_asked_and_as_long_as_their_values() {
        let bgr =
            Mat::new_rows_cols_with_default(288, 360, core::CV_8UC3, Scalar::all(128.0)).unwrap();
        let frame = PreviewFrame {
            bgr,
            landmarks: None,
            fps: 25.0,
            inference_ms: 5.0,
            calibration: None,
            shapes: vec![("jawOpen".into(), 1.0), ("eyeBlinkLeft".into(), 0.25)],
        };
        let green_in_row = |img: &Mat, row: i32| -> i32 {
            (0..img.cols())
                .filter(|&x| {
                    let p = img.at_2d::<core::Vec3b>(row, x).unwrap();
                    p[1] > 200 && p[0] < 120 && p[2] < 120
                })
                .count() as i32
        };
        let relay = RelayState::Off;
        let plain = render(&frame, View::default(), relay).unwrap();
        let with_bars = render(
            &frame,
            View {
                bars: true,
                ..View::default()
            },
            relay,
        )
        .unwrap();
        // The text band is 3 lines of 28 px × 0.5625 (a 360-px-wide picture), then the bars.
        let scale = 360.0 / 640.0;
        let top = (28.0 * scale) as i32 * 3 + 6;
        let row = (22.0 * scale) as i32;
        let (first, second) = (top + 3 + row / 2, top + row + 3 + row / 2);
        assert_eq!(green_in_row(&plain, first), 0);
        let (long, short) = (
            green_in_row(&with_bars, first),
            green_in_row(&with_bars, second),
        );
        assert!(
            long > 60 && (long as f32 / short as f32 - 4.0).abs() < 0.5,
            "{long} {short}"
        );
    }
}
