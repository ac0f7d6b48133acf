//! Tuning of the rig. Every field has a default; a configuration file sets only what it changes.

use serde::{Deserialize, Serialize};

use crate::filter::OneEuroParams;

/// Everything the rig can be tuned with (the tracker reads it from its configuration).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RigConfig {
    pub smoothing: Smoothing,
    pub eyes: EyeConfig,
    pub mouth: MouthConfig,
    pub brows: BrowConfig,
}

impl RigConfig {
    /// What serde cannot check: filter cutoffs and every range usable (a zero range divides by
    /// zero, a negative cutoff makes the filter diverge). The error names the field.
    pub fn validate(&self) -> Result<(), String> {
        let s = &self.smoothing;
        for (group, p) in [
            ("head_rotation", &s.head_rotation),
            ("head_position", &s.head_position),
            ("blink", &s.blink),
            ("gaze", &s.gaze),
            ("mouth", &s.mouth),
            ("brows", &s.brows),
            ("legacy", &s.legacy),
        ] {
            for (name, value, least) in [
                ("min_cutoff", p.min_cutoff, f64::MIN_POSITIVE),
                ("beta", p.beta, 0.0),
                ("d_cutoff", p.d_cutoff, f64::MIN_POSITIVE),
            ] {
                if !(value.is_finite() && value >= least) {
                    let what = if least > 0.0 { "positive" } else { "0 or more" };
                    return Err(format!(
                        "rig.smoothing.{group}.{name} must be {what}, not {value}"
                    ));
                }
            }
        }
        let (e, m, b) = (&self.eyes, &self.mouth, &self.brows);
        let positive = [
            ("eyes.window_s", e.window_s),
            ("eyes.gaze_range_x", e.gaze_range_x),
            ("eyes.gaze_range_y", e.gaze_range_y),
            ("mouth.open_range", m.open_range),
            ("mouth.wide_range", m.wide_range),
            ("mouth.narrow_range", m.narrow_range),
            ("mouth.smile_rise", m.smile_rise),
            ("mouth.smile_spread", m.smile_spread),
            ("mouth.viseme_sigma", m.viseme_sigma),
            ("brows.raise_range", b.raise_range),
            ("brows.lower_range", b.lower_range),
        ];
        for (name, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(format!("rig.{name} must be positive, not {value}"));
            }
        }
        let finite = [
            ("eyes.half_closed", e.half_closed),
            ("eyes.min_closed", e.min_closed),
            ("eyes.open_percentile", e.open_percentile),
            ("eyes.closed_percentile", e.closed_percentile),
            ("eyes.link_below", e.link_below),
            ("eyes.wink_above", e.wink_above),
            ("eyes.visible_eye_from_deg", e.visible_eye_from_deg),
            ("eyes.visible_eye_full_deg", e.visible_eye_full_deg),
            ("eyes.gaze_hold_blink", e.gaze_hold_blink),
        ];
        for (name, value) in finite {
            if !value.is_finite() {
                return Err(format!("rig.{name} must be a number, not {value}"));
            }
        }
        Ok(())
    }
}

/// One-Euro parameters per group of outputs. Units: rotation in radians, position in metres,
/// everything else in its own 0..1 or −1..1 range.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Smoothing {
    pub head_rotation: OneEuroParams,
    pub head_position: OneEuroParams,
    pub blink: OneEuroParams,
    pub gaze: OneEuroParams,
    pub mouth: OneEuroParams,
    pub brows: OneEuroParams,
    /// The face model's own blendshape scores (Face Landmarker).
    pub shapes: OneEuroParams,
    /// The thesis's values (ratios and angles of very different scales, so speed-adaptation is
    /// off by default: a plain low-pass).
    pub legacy: OneEuroParams,
}

impl Default for Smoothing {
    fn default() -> Self {
        Smoothing {
            head_rotation: OneEuroParams::new(0.8, 8.0, 2.0),
            head_position: OneEuroParams::new(0.8, 20.0, 2.0),
            blink: OneEuroParams::new(0.7, 4.0, 10.0),
            gaze: OneEuroParams::new(1.2, 2.0, 2.0),
            mouth: OneEuroParams::new(2.5, 3.0, 4.0),
            brows: OneEuroParams::new(1.2, 4.0, 2.0),
            shapes: OneEuroParams::new(2.0, 3.0, 4.0),
            legacy: OneEuroParams::new(3.0, 0.0, 1.0),
        }
    }
}

/// Eyelids and gaze.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EyeConfig {
    /// Opening (relative to the user's open eye) at which `blink` is 0.5: "visibly shut".
    pub half_closed: f32,
    /// Lowest opening ever taken as "fully closed" (`blink` = 1); the user's own closed opening is
    /// learnt from their blinks, between this and the profile's value.
    pub min_closed: f32,
    /// Seconds of history for the adaptive open/closed levels.
    pub window_s: f32,
    /// Percentile of the recent openings taken as "open" (robust to blinks and squints).
    pub open_percentile: f32,
    /// Percentile taken as "closed" (the bottom of the user's blinks).
    pub closed_percentile: f32,
    /// Blink values closer than this are linked (both eyes get their mean: MediaPipe often sees
    /// one lid lower than the other in a normal blink)…
    pub link_below: f32,
    /// …and further apart than this are a wink, kept as is (blended in between).
    pub wink_above: f32,
    /// Above this |yaw| (degrees) the far eye is foreshortened: the near eye drives both…
    pub visible_eye_from_deg: f32,
    /// …fully from this |yaw| on (blended in between).
    pub visible_eye_full_deg: f32,
    /// Iris offset (fraction of eye width) for gaze x = ±1.
    pub gaze_range_x: f32,
    /// Iris offset (fraction of eye width) for gaze y = ±1.
    pub gaze_range_y: f32,
    /// Gaze is held while `blink` is above this (the iris is hidden).
    pub gaze_hold_blink: f32,
}

impl Default for EyeConfig {
    fn default() -> Self {
        EyeConfig {
            half_closed: 0.57,
            min_closed: 0.1,
            window_s: 10.0,
            open_percentile: 0.8,
            closed_percentile: 0.02,
            link_below: 0.4,
            wink_above: 0.7,
            visible_eye_from_deg: 25.0,
            visible_eye_full_deg: 35.0,
            gaze_range_x: 0.18,
            gaze_range_y: 0.10,
            gaze_hold_blink: 0.5,
        }
    }
}

/// Mouth. Lengths in units of the neutral outer eye-corner distance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MouthConfig {
    /// Inner-lip gap above the closed baseline at which `open` = 1.
    pub open_range: f32,
    /// Relative widening of the mouth at which `wide` = 1.
    pub wide_range: f32,
    /// Relative narrowing at which pucker/funnel = 1.
    pub narrow_range: f32,
    /// Corner rise at which `smile` = 1.
    pub smile_rise: f32,
    /// Corner outward pull at which `smile` = 1.
    pub smile_spread: f32,
    /// Width of the viseme prototypes in (open, width) space.
    pub viseme_sigma: f32,
}

impl Default for MouthConfig {
    fn default() -> Self {
        MouthConfig {
            open_range: 0.4,
            wide_range: 0.15,
            narrow_range: 0.25,
            smile_rise: 0.06,
            smile_spread: 0.06,
            viseme_sigma: 0.35,
        }
    }
}

/// Brows. Heights in units of the neutral outer eye-corner distance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BrowConfig {
    /// Rise at which `up` = 1.
    pub raise_range: f32,
    /// Drop at which `up` = −1.
    pub lower_range: f32,
}

impl Default for BrowConfig {
    fn default() -> Self {
        BrowConfig {
            raise_range: 0.08,
            lower_range: 0.05,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unusable_ranges_and_cutoffs_are_named() {
        assert_eq!(RigConfig::default().validate(), Ok(()));
        let mut c = RigConfig::default();
        c.mouth.open_range = 0.0;
        assert_eq!(
            c.validate().unwrap_err(),
            "rig.mouth.open_range must be positive, not 0"
        );
        let mut c = RigConfig::default();
        c.smoothing.head_rotation.min_cutoff = -1.0;
        assert_eq!(
            c.validate().unwrap_err(),
            "rig.smoothing.head_rotation.min_cutoff must be positive, not -1"
        );
        let mut c = RigConfig::default();
        c.smoothing.gaze.beta = -0.5;
        assert!(
            c.validate()
                .unwrap_err()
                .contains("gaze.beta must be 0 or more")
        );
    }
}
