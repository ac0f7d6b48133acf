//! The Face Landmarker's landmark smoothing in video mode with one face
//! (`face_landmarks_detector_graph.cc` → `LandmarksSmoothingCalculator` with a One-Euro filter:
//! min cutoff 0.05, beta 80, derivative cutoff 1). Every axis of every landmark is filtered on
//! its own, in pixels, the speed scaled by the inverse of the face's size; the filter starts
//! over when a frame has no face. The arithmetic follows `one_euro_filter.cc` and
//! `low_pass_filter.cc` (double where they compute in double, float where they store float).

use std::f64::consts::PI;

/// The Face Landmarker's filter settings (`ConfigureLandmarksSmoothingCalculator`), as the
/// float options they come from.
const MIN_CUTOFF: f32 = 0.05;
const BETA: f32 = 80.0;
const DERIVATE_CUTOFF: f32 = 1.0;
/// Frame rate assumed until two timestamps give the real one (the option's default).
const DEFAULT_FREQUENCY: f32 = 30.0;
/// Faces smaller than this (in pixels) are passed through unfiltered.
const MIN_ALLOWED_OBJECT_SCALE: f32 = 1e-6;

/// `LowPassFilter`: values stored as float.
#[derive(Debug, Clone, Default)]
struct LowPass {
    initialized: bool,
    raw: f32,
    stored: f32,
    alpha: f32,
}

impl LowPass {
    fn apply_with_alpha(&mut self, value: f32, alpha: f32) -> f32 {
        // SetAlpha ignores (and logs) an alpha outside [0, 1].
        if (0.0..=1.0).contains(&alpha) {
            self.alpha = alpha;
        }
        let result = if self.initialized {
            // alpha_ * value (float) + (1.0 - alpha_) * stored_value_ (double).
            ((self.alpha * value) as f64 + (1.0 - self.alpha as f64) * self.stored as f64) as f32
        } else {
            self.initialized = true;
            value
        };
        self.raw = value;
        self.stored = result;
        result
    }
}

/// `OneEuroFilter` for one value.
#[derive(Debug, Clone)]
struct OneEuro {
    frequency: f64,
    x: LowPass,
    dx: LowPass,
    last_time_ns: i64,
}

impl OneEuro {
    fn new() -> Self {
        OneEuro {
            frequency: DEFAULT_FREQUENCY as f64,
            x: LowPass::default(),
            dx: LowPass::default(),
            last_time_ns: i64::MIN,
        }
    }

    fn alpha(&self, cutoff: f64) -> f64 {
        let te = 1.0 / self.frequency;
        let tau = 1.0 / (2.0 * PI * cutoff);
        1.0 / (1.0 + tau / te)
    }

    fn apply(&mut self, time_ns: i64, value_scale: f64, value: f64) -> f64 {
        // A timestamp not after the last one leaves the value and the filter as they are.
        if self.last_time_ns >= time_ns {
            return value;
        }
        // The frame rate from the timestamps, except around a zero one (a first frame at 0 keeps
        // the default for the next frame too).
        if self.last_time_ns != 0 && time_ns != 0 {
            self.frequency = 1.0 / ((time_ns - self.last_time_ns) as f64 * 1e-9);
        }
        self.last_time_ns = time_ns;
        let dvalue = if self.x.initialized {
            (value - self.x.raw as f64) * value_scale * self.frequency
        } else {
            0.0
        };
        let derivate_alpha = self.alpha(DERIVATE_CUTOFF as f64) as f32;
        let edvalue = self.dx.apply_with_alpha(dvalue as f32, derivate_alpha) as f64;
        let cutoff = MIN_CUTOFF as f64 + BETA as f64 * edvalue.abs();
        let alpha = self.alpha(cutoff) as f32;
        self.x.apply_with_alpha(value as f32, alpha) as f64
    }
}

/// Smooths one face's landmarks across video frames (normalized coordinates in and out).
#[derive(Debug, Clone, Default)]
pub(crate) struct LandmarkSmoother {
    /// x, y, z filters per landmark; empty until the first face after a reset.
    filters: Vec<[OneEuro; 3]>,
}

impl LandmarkSmoother {
    /// Forgets the face (MediaPipe resets on a frame without landmarks).
    pub(crate) fn reset(&mut self) {
        self.filters.clear();
    }

    /// Filters `landmarks` (normalized to a `width` x `height` image) taken at `timestamp_us`.
    pub(crate) fn apply(
        &mut self,
        landmarks: &mut [[f32; 3]],
        width: u32,
        height: u32,
        timestamp_us: i64,
    ) {
        if self.filters.len() != landmarks.len() {
            self.filters = vec![[OneEuro::new(), OneEuro::new(), OneEuro::new()]; landmarks.len()];
        }
        let (w, h) = (width as f32, height as f32);
        // NormalizedLandmarksToLandmarks: pixels, z scaled like x.
        for p in landmarks.iter_mut() {
            *p = [p[0] * w, p[1] * h, p[2] * w];
        }
        let scale = object_scale(landmarks);
        if scale >= MIN_ALLOWED_OBJECT_SCALE {
            let value_scale = (1.0f32 / scale) as f64;
            let time_ns = timestamp_us.saturating_mul(1000);
            for (p, filters) in landmarks.iter_mut().zip(&mut self.filters) {
                for (v, filter) in p.iter_mut().zip(filters) {
                    *v = filter.apply(time_ns, value_scale, *v as f64) as f32;
                }
            }
        }
        for p in landmarks.iter_mut() {
            *p = [p[0] / w, p[1] / h, p[2] / w];
        }
    }
}

/// `GetObjectScale`: the mean of the width and height of the landmarks' bounding box.
fn object_scale(landmarks: &[[f32; 3]]) -> f32 {
    let (mut x_min, mut x_max, mut y_min, mut y_max) = (f32::MAX, f32::MIN, f32::MAX, f32::MIN);
    for p in landmarks {
        x_min = x_min.min(p[0]);
        x_max = x_max.max(p[0]);
        y_min = y_min.min(p[1]);
        y_max = y_max.max(p[1]);
    }
    ((x_max - x_min) + (y_max - y_min)) / 2.0
}

#[cfg(test)]
mod tests {
    use super::*;

    fn face(offset: f32) -> Vec<[f32; 3]> {
        // A 0.2 x 0.2 square of points, shifted right by `offset`.
        (0..4)
            .map(|i| {
                let (x, y) = ((i % 2) as f32 * 0.2, (i / 2) as f32 * 0.2);
                [0.4 + x + offset, 0.4 + y, 0.01]
            })
            .collect()
    }

    /// Equal but for the rounding of the trip through pixels.
    fn assert_near(a: &[[f32; 3]], b: &[[f32; 3]]) {
        for (p, q) in a.iter().zip(b) {
            for k in 0..3 {
                assert!((p[k] - q[k]).abs() < 1e-6, "{p:?} vs {q:?}");
            }
        }
    }

    #[test]
    fn the_first_frame_starts_the_filter_and_a_still_face_stays_still() {
        let mut s = LandmarkSmoother::default();
        // Frame 0 at t = 0 initializes the filters with its values.
        let mut a = face(0.0);
        s.apply(&mut a, 100, 100, 0);
        assert_near(&a, &face(0.0));
        // Then a 1 px step is damped (the default 30 Hz stands in for the frame rate).
        let mut b = face(0.01);
        s.apply(&mut b, 100, 100, 40_000);
        let moved = (b[0][0] - 0.4) * 100.0;
        assert!(moved > 0.0 && moved < 1.0, "{moved} px");
        let mut c = face(0.0);
        s.apply(&mut c, 100, 100, 80_000);
        assert!(c[0][0] < b[0][0]);
    }

    #[test]
    fn slow_jitter_is_damped_and_a_fast_move_is_followed() {
        let mut s = LandmarkSmoother::default();
        let mut t = 40_000;
        for _ in 0..10 {
            let mut f = face(0.0);
            s.apply(&mut f, 200, 200, t);
            t += 40_000;
        }
        // A 0.2 px jitter barely moves the output (alpha ~0.01 at rest).
        let mut f = face(0.001);
        s.apply(&mut f, 200, 200, t);
        t += 40_000;
        let moved = (f[0][0] - 0.4) * 200.0;
        assert!(moved > 0.0 && moved < 0.1, "{moved} px");
        // A 20 px jump is followed almost entirely (alpha ~0.94 when moving fast).
        let mut f = face(0.1);
        s.apply(&mut f, 200, 200, t);
        let moved = (f[0][0] - 0.4) * 200.0;
        assert!(moved > 15.0 && moved <= 20.0, "{moved} px");
    }

    #[test]
    fn stale_timestamps_pass_values_through_and_reset_starts_over() {
        let mut s = LandmarkSmoother::default();
        for t in [40_000, 80_000, 120_000] {
            let mut f = face(0.0);
            s.apply(&mut f, 100, 100, t);
        }
        let mut f = face(0.05);
        s.apply(&mut f, 100, 100, 120_000);
        assert_near(&f, &face(0.05));
        // Without the reset the next frame would be pulled back towards the old position.
        s.reset();
        let mut f = face(0.05);
        s.apply(&mut f, 100, 100, 160_000);
        assert_near(&f, &face(0.05));
    }
}
