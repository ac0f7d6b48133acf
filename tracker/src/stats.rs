//! Frame rate and timing figures for the preview, the progress lines and the summary.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

/// The frame rate shown live is measured over this window.
const FPS_WINDOW: Duration = Duration::from_secs(1);

#[derive(Debug, Default)]
pub struct Meter {
    first: Option<Instant>,
    last: Option<Instant>,
    frames: u64,
    faces: u64,
    inference: Duration,
    last_inference: Duration,
    recent: VecDeque<Instant>,
}

/// The figures at one moment.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Snapshot {
    pub frames: u64,
    pub faces: u64,
    /// Frames per second over the last second.
    pub fps: f64,
    /// Frames per second since the first frame.
    pub mean_fps: f64,
    pub inference_ms: f64,
    pub mean_inference_ms: f64,
}

impl Meter {
    /// Counts one processed frame that finished at `now`.
    pub fn record(&mut self, now: Instant, face: bool, inference: Duration) {
        self.first.get_or_insert(now);
        self.last = Some(now);
        self.frames += 1;
        self.faces += u64::from(face);
        self.inference += inference;
        self.last_inference = inference;
        self.recent.push_back(now);
        while self
            .recent
            .front()
            .is_some_and(|&t| now.duration_since(t) > FPS_WINDOW)
        {
            self.recent.pop_front();
        }
    }

    pub fn snapshot(&self) -> Snapshot {
        let rate = |frames: usize, span: Duration| {
            if frames > 1 && !span.is_zero() {
                (frames - 1) as f64 / span.as_secs_f64()
            } else {
                0.0
            }
        };
        let fps = match (self.recent.front(), self.recent.back()) {
            (Some(&a), Some(&b)) => rate(self.recent.len(), b - a),
            _ => 0.0,
        };
        let mean_fps = match (self.first, self.last) {
            (Some(a), Some(b)) => rate(self.frames as usize, b - a),
            _ => 0.0,
        };
        Snapshot {
            frames: self.frames,
            faces: self.faces,
            fps,
            mean_fps,
            inference_ms: self.last_inference.as_secs_f64() * 1e3,
            mean_inference_ms: if self.frames > 0 {
                self.inference.as_secs_f64() * 1e3 / self.frames as f64
            } else {
                0.0
            },
        }
    }
}

/// Prints a progress line at most every `every`.
#[derive(Debug)]
pub struct Progress {
    every: Duration,
    next: Option<Instant>,
}

impl Progress {
    pub fn new(every: Duration) -> Self {
        Progress { every, next: None }
    }

    /// Whether a line is due at `now` (the first one comes `every` after the first call).
    pub fn due(&mut self, now: Instant) -> bool {
        match self.next {
            None => {
                self.next = Some(now + self.every);
                false
            }
            Some(next) if now >= next => {
                self.next = Some(now + self.every);
                true
            }
            Some(_) => false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_rates_and_means() {
        let t0 = Instant::now();
        let mut meter = Meter::default();
        // 51 frames 20 ms apart (50 fps), every other one with a face, 5 ms inference.
        for i in 0..51u32 {
            meter.record(
                t0 + Duration::from_millis(20) * i,
                i % 2 == 0,
                Duration::from_millis(5),
            );
        }
        let s = meter.snapshot();
        assert_eq!(s.frames, 51);
        assert_eq!(s.faces, 26);
        assert!((s.mean_fps - 50.0).abs() < 1e-6, "{}", s.mean_fps);
        assert!((s.fps - 50.0).abs() < 1e-6, "{}", s.fps);
        assert!((s.mean_inference_ms - 5.0).abs() < 1e-9);
        // Then a stall: the live rate follows, the mean moves less.
        meter.record(
            t0 + Duration::from_millis(3000),
            true,
            Duration::from_millis(9),
        );
        let s = meter.snapshot();
        assert_eq!(s.fps, 0.0, "one frame in the last second");
        assert!((s.mean_fps - 51.0 / 3.0).abs() < 1e-6, "{}", s.mean_fps);
        assert!((s.inference_ms - 9.0).abs() < 1e-9);
    }

    #[test]
    fn empty_meter_reports_zero() {
        assert_eq!(Meter::default().snapshot(), Snapshot::default());
    }

    #[test]
    fn progress_is_periodic() {
        let t0 = Instant::now();
        let mut p = Progress::new(Duration::from_secs(2));
        assert!(!p.due(t0));
        assert!(!p.due(t0 + Duration::from_secs(1)));
        assert!(p.due(t0 + Duration::from_secs(2)));
        assert!(!p.due(t0 + Duration::from_secs(3)));
        assert!(p.due(t0 + Duration::from_secs(4)));
    }
}
