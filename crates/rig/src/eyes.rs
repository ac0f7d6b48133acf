//! Blinks: the lid opening relative to the user's own open and closed levels, learnt on the fly.

use std::collections::VecDeque;

use crate::config::EyeConfig;

/// Recent samples of one eye's opening, for its robust open and closed levels.
#[derive(Debug, Clone, Default)]
pub(crate) struct EyeRange {
    history: VecDeque<(u64, f32)>,
}

/// Samples in the window before the learnt levels outweigh the profile's.
const PRIOR_SAMPLES: f32 = 5.0;
/// Bound on the history (a 10 s window at 60 fps fits).
const MAX_HISTORY: usize = 1024;

fn percentile(values: &mut [f32], p: f32) -> f32 {
    let k = ((values.len() - 1) as f32 * p.clamp(0.0, 1.0)).round() as usize;
    *values.select_nth_unstable_by(k, f32::total_cmp).1
}

impl EyeRange {
    /// Adds a sample and returns `(open, closed)`: the opening of the open eye, and the fraction
    /// of it taken as fully closed.
    pub fn update(
        &mut self,
        t_us: u64,
        opening: f32,
        profile_open: f32,
        profile_closed: f32,
        config: &EyeConfig,
    ) -> (f32, f32) {
        let window_us = (config.window_s.max(0.0) * 1e6) as u64;
        while let Some(&(t, _)) = self.history.front() {
            if t + window_us < t_us || self.history.len() >= MAX_HISTORY {
                self.history.pop_front();
            } else {
                break;
            }
        }
        self.history.push_back((t_us, opening));
        let mut values: Vec<f32> = self.history.iter().map(|&(_, v)| v).collect();
        let n = values.len() as f32;
        let learnt_open = percentile(&mut values, config.open_percentile);
        let weight = n / (n + PRIOR_SAMPLES);
        let open = (weight * learnt_open + (1.0 - weight) * profile_open).max(1e-6);
        let learnt_closed = percentile(&mut values, config.closed_percentile) / open;
        let closed = learnt_closed.clamp(config.min_closed, profile_closed.max(config.min_closed));
        (open, closed)
    }

    pub fn clear(&mut self) {
        self.history.clear();
    }
}

/// Blink 0..1 from the opening relative to open (`ratio`): 0 at 1 (open), 0.5 at `half`
/// ("visibly shut"), 1 at `closed` (as far as this user's lids close), linear in between.
pub(crate) fn blink_from_ratio(ratio: f32, half: f32, closed: f32) -> f32 {
    let closed = closed.min(half - 0.05);
    let blink = if ratio >= half {
        0.5 * (1.0 - ratio) / (1.0 - half)
    } else {
        0.5 + 0.5 * (half - ratio) / (half - closed)
    };
    blink.clamp(0.0, 1.0)
}

/// The inverse of [`blink_from_ratio`]: the opening (relative to open) that reads as `blink`.
pub(crate) fn ratio_for_blink(blink: f32, half: f32, closed: f32) -> f32 {
    let closed = closed.min(half - 0.05);
    let blink = blink.clamp(0.0, 1.0);
    if blink <= 0.5 {
        1.0 - 2.0 * blink * (1.0 - half)
    } else {
        half - (2.0 * blink - 1.0) * (half - closed)
    }
}

fn smoothstep(edge0: f32, edge1: f32, x: f32) -> f32 {
    let t = ((x - edge0) / (edge1 - edge0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// Blinks of both eyes (`[left, right]`) from their openings relative to open (`ratio`) and
/// their closed levels. The eyes are coupled: similar blinks are linked (both get the blink of the
/// mean opening — MediaPipe often sees one lid lower than the other in a normal blink), a large
/// difference is a wink and kept; when the head is turned far, the near (visible) eye drives
/// both. `camera_yaw` is the head's yaw relative to the camera (radians; > 0: the face turned to
/// its left, so its right eye is the visible one).
pub(crate) fn blinks(
    mut ratio: [f32; 2],
    mut closed: [f32; 2],
    camera_yaw: f32,
    config: &EyeConfig,
) -> [f32; 2] {
    let yaw = camera_yaw.to_degrees();
    let far_weight = smoothstep(
        config.visible_eye_from_deg,
        config.visible_eye_full_deg,
        yaw.abs(),
    );
    let (far, near) = if yaw > 0.0 { (0, 1) } else { (1, 0) };
    ratio[far] += far_weight * (ratio[near] - ratio[far]);
    closed[far] += far_weight * (closed[near] - closed[far]);
    let own = [0, 1].map(|e| blink_from_ratio(ratio[e], config.half_closed, closed[e]));
    let linked = blink_from_ratio(
        0.5 * (ratio[0] + ratio[1]),
        config.half_closed,
        0.5 * (closed[0] + closed[1]),
    );
    let link = 1.0
        - smoothstep(
            config.link_below,
            config.wink_above,
            (own[0] - own[1]).abs(),
        );
    own.map(|b| b + link * (linked - b))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blink_curve_and_coupling() {
        assert_eq!(blink_from_ratio(1.0, 0.6, 0.3), 0.0);
        assert!((blink_from_ratio(0.6, 0.6, 0.3) - 0.5).abs() < 1e-6);
        assert_eq!(blink_from_ratio(0.3, 0.6, 0.3), 1.0);
        for blink in [0.0, 0.2, 0.5, 0.8, 1.0] {
            let ratio = ratio_for_blink(blink, 0.57, 0.3);
            assert!((blink_from_ratio(ratio, 0.57, 0.3) - blink).abs() < 1e-6);
        }
        let config = EyeConfig {
            half_closed: 0.58,
            ..EyeConfig::default()
        };
        let closed = [0.3, 0.3];
        // A wink stays a wink.
        assert_eq!(blinks([0.2, 1.0], closed, 0.0, &config), [1.0, 0.0]);
        // An uneven blink is linked: both get the blink of the mean opening.
        let [l, r] = blinks([0.5, 0.66], closed, 0.0, &config);
        assert!((l - r).abs() < 1e-6 && (l - 0.5).abs() < 1e-6, "{l} {r}");
        // Head turned to its left by 40°: the right eye drives both.
        let [l, r] = blinks([1.0, 0.2], closed, 40f32.to_radians(), &config);
        assert_eq!([l, r], [1.0, 1.0]);
    }

    #[test]
    fn levels_adapt_to_the_user() {
        let config = EyeConfig::default();
        let mut range = EyeRange::default();
        let mut last = (0.0, 0.0);
        for i in 0..100u64 {
            let opening = if i % 25 == 0 { 0.05 } else { 0.4 };
            last = range.update(i * 40_000, opening, 0.3, 0.3, &config);
        }
        assert!((last.0 - 0.4).abs() < 0.01, "{last:?}");
        assert!((last.1 - 0.125).abs() < 0.01, "{last:?}");
    }
}
