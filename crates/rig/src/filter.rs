//! The One-Euro filter (Casiez, Roussel & Vogel, CHI 2012): a low-pass filter whose cutoff
//! rises with the signal's speed, so a still face stops jittering while a quick turn or a blink
//! passes with little lag.
//!
//! Written here rather than taken from a crate: the published ones are unmaintained or pinned to
//! an older nalgebra, and kamen needs serde-configurable parameters and real timestamps.

use std::f64::consts::TAU;

use serde::{Deserialize, Serialize};

/// Parameters of one filter. `min_cutoff` (Hz) sets the smoothing of a still signal (lower =
/// smoother), `beta` how fast the cutoff opens with speed (higher = less lag), `d_cutoff` (Hz)
/// the smoothing of the speed estimate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OneEuroParams {
    /// `false` passes values through unfiltered.
    pub enabled: bool,
    pub min_cutoff: f64,
    pub beta: f64,
    pub d_cutoff: f64,
}

impl Default for OneEuroParams {
    fn default() -> Self {
        OneEuroParams {
            enabled: true,
            min_cutoff: 1.0,
            beta: 0.0,
            d_cutoff: 1.0,
        }
    }
}

impl OneEuroParams {
    pub const fn new(min_cutoff: f64, beta: f64, d_cutoff: f64) -> Self {
        OneEuroParams {
            enabled: true,
            min_cutoff,
            beta,
            d_cutoff,
        }
    }
}

/// One filtered value.
#[derive(Debug, Clone, Default)]
pub struct OneEuro {
    state: Option<State>,
}

#[derive(Debug, Clone, Copy)]
struct State {
    value: f64,
    speed: f64,
}

fn alpha(cutoff: f64, dt: f64) -> f64 {
    let tau = 1.0 / (TAU * cutoff);
    1.0 / (1.0 + tau / dt)
}

impl OneEuro {
    /// Filters `value`, sampled `dt` seconds after the previous one.
    pub fn filter(&mut self, value: f64, dt: f64, params: &OneEuroParams) -> f64 {
        if !value.is_finite() {
            // A degenerate frame must not poison every later one (NaN stays NaN).
            return self.state.map_or(value, |s| s.value);
        }
        let state = match self.state {
            Some(state) if params.enabled && dt > 0.0 => {
                let raw_speed = (value - state.value) / dt;
                let speed = state.speed + alpha(params.d_cutoff, dt) * (raw_speed - state.speed);
                let cutoff = params.min_cutoff + params.beta * speed.abs();
                State {
                    value: state.value + alpha(cutoff, dt) * (value - state.value),
                    speed,
                }
            }
            _ => State { value, speed: 0.0 },
        };
        self.state = Some(state);
        state.value
    }

    /// Forgets the past: the next value passes unfiltered.
    pub fn reset(&mut self) {
        self.state = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smooths_noise_and_follows_a_ramp() {
        let params = OneEuroParams::new(1.0, 0.5, 1.0);
        let mut f = OneEuro::default();
        let noisy: Vec<f64> = (0..200)
            .map(|i| if i % 2 == 0 { 0.01 } else { -0.01 })
            .collect();
        let out: Vec<f64> = noisy
            .iter()
            .map(|&v| f.filter(v, 1.0 / 30.0, &params))
            .collect();
        let spread = out[100..].iter().fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(spread < 0.004, "{spread}");
        // A fast ramp opens the cutoff: the output stays close behind.
        let mut g = OneEuro::default();
        let mut last = 0.0;
        for i in 0..30 {
            last = g.filter(i as f64 * 0.1, 1.0 / 30.0, &params);
        }
        assert!((2.9 - last).abs() < 0.25, "{last}");
        let off = OneEuroParams {
            enabled: false,
            ..params
        };
        assert_eq!(g.filter(7.0, 1.0 / 30.0, &off), 7.0);
    }

    #[test]
    fn a_non_finite_sample_leaves_the_state_alone() {
        let params = OneEuroParams::new(1.0, 0.5, 1.0);
        let mut f = OneEuro::default();
        assert!(
            f.filter(f64::NAN, 1.0 / 30.0, &params).is_nan(),
            "nothing to hold yet"
        );
        f.filter(0.5, 1.0 / 30.0, &params);
        assert_eq!(f.filter(f64::NAN, 1.0 / 30.0, &params), 0.5);
        assert_eq!(f.filter(f64::INFINITY, 1.0 / 30.0, &params), 0.5);
        let next = f.filter(0.5, 1.0 / 30.0, &params);
        assert!((next - 0.5).abs() < 1e-12, "{next}");
    }
}
