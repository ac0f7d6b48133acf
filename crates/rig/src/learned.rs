//! The face model's own 52 ARKit blendshapes (MediaPipe Face Landmarker's learned scores), each
//! read against its rest level so that a resting face reads ~0: the user's calibrated neutral
//! scores when the profile has them, else the level the score rests at, learnt on the fly (a low
//! percentile of the last 30 s — the model gives many shapes a resting score well above 0, such
//! as `eyeSquint*` ≈ 0.4 and `browDown*` ≈ 0.1 on relaxed faces). A learnt level is capped at
//! what a neutral face can rest at ([`rest_ceiling`]), so a face that smiles from the first frame
//! (or a single photo) still reads its smile.

use std::collections::VecDeque;

use kamen_protocol::ARKIT_BLENDSHAPES;

/// The 52 scores in [`ARKIT_BLENDSHAPES`] order.
pub type Scores = [f32; ARKIT_BLENDSHAPES.len()];

/// The index of an ARKit name in [`ARKIT_BLENDSHAPES`].
pub fn index(name: &str) -> usize {
    ARKIT_BLENDSHAPES
        .iter()
        .position(|n| *n == name)
        .unwrap_or_else(|| panic!("{name} is not an ARKit blendshape"))
}

/// The 52 scores from a model's own list: `names[i]` scores `values[i]` (names that are not
/// ARKit's, such as MediaPipe's `_neutral`, are left out; ARKit names the model lacks read 0),
/// and `tongue_out` (MediaPipe's list lacks ARKit's `tongueOut`, its landmark model scores it).
pub fn from_named(names: &[&str], values: &[f32], tongue_out: Option<f32>) -> Scores {
    let mut scores = [0.0; ARKIT_BLENDSHAPES.len()];
    for (name, &v) in names.iter().zip(values) {
        if let Some(i) = ARKIT_BLENDSHAPES.iter().position(|n| n == name) {
            scores[i] = v;
        }
    }
    if let Some(t) = tongue_out {
        scores[index("tongueOut")] = t;
    }
    scores
}

/// Seconds of history the rest levels are learnt from.
const WINDOW_US: u64 = 30_000_000;
/// The percentile of that history a score rests at.
const REST_PERCENTILE: f32 = 0.1;
/// Bound on the history (30 s at 60 fps fits).
const MAX_HISTORY: usize = 2048;

/// The highest level a shape's score rests at on a neutral face. Measured (10th percentile of
/// the Face Landmarker's scores over six GRID speakers and two photos, `kamen-tracker --jsonl`):
/// `eyeSquint*` up to 0.65, `browOuterUp*` 0.51, `eyeLook*` 0.32, `eyeBlink*` 0.15, every other
/// shape ≤ 0.17 and most ≤ 0.02; the ceilings leave a margin above those.
pub fn rest_ceiling(shape: usize) -> f32 {
    let name = ARKIT_BLENDSHAPES[shape];
    if ["eyeSquint", "browOuterUp", "eyeLook"]
        .iter()
        .any(|prefix| name.starts_with(prefix))
    {
        0.75
    } else {
        0.3
    }
}

/// Where each score rests for this user.
#[derive(Debug, Clone, Default)]
pub(crate) struct RestLevels {
    history: VecDeque<(u64, Scores)>,
}

impl RestLevels {
    /// Adds a frame's scores; returns the rest levels: `calibrated` when given, else learnt.
    pub fn update(&mut self, t_us: u64, scores: &Scores, calibrated: Option<&Scores>) -> Scores {
        if let Some(rest) = calibrated {
            return *rest;
        }
        while let Some(&(t, _)) = self.history.front() {
            if t + WINDOW_US < t_us || self.history.len() >= MAX_HISTORY {
                self.history.pop_front();
            } else {
                break;
            }
        }
        self.history.push_back((t_us, *scores));
        let k = ((self.history.len() - 1) as f32 * REST_PERCENTILE).round() as usize;
        let mut column = vec![0f32; self.history.len()];
        std::array::from_fn(|shape| {
            for (c, (_, s)) in column.iter_mut().zip(&self.history) {
                *c = s[shape];
            }
            column
                .select_nth_unstable_by(k, f32::total_cmp)
                .1
                .min(rest_ceiling(shape))
        })
    }

    pub fn clear(&mut self) {
        self.history.clear();
    }
}

/// A score relative to its rest level: 0 at rest, 1 at the model's full score.
pub fn relative(score: f32, rest: f32) -> f32 {
    let rest = rest.clamp(0.0, 0.95);
    ((score - rest) / (1.0 - rest)).clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn named_scores_land_at_their_arkit_index() {
        let s = from_named(
            &["_neutral", "jawOpen", "eyeBlinkLeft"],
            &[0.9, 0.5, 0.25],
            Some(0.7),
        );
        assert_eq!(s[index("jawOpen")], 0.5);
        assert_eq!(s[index("eyeBlinkLeft")], 0.25);
        assert_eq!(s[index("tongueOut")], 0.7);
        assert_eq!(s.iter().sum::<f32>(), 1.45);
    }

    #[test]
    fn a_score_resting_above_zero_reads_zero_and_its_rises_are_kept() {
        let squint = index("eyeSquintLeft");
        let mut rest = RestLevels::default();
        let mut levels = [0.0; 52];
        for i in 0..200u64 {
            let mut s = [0.0; 52];
            // Resting at 0.4, squinting to 0.9 one frame in ten.
            s[squint] = if i % 10 == 0 { 0.9 } else { 0.4 };
            levels = rest.update(i * 40_000, &s, None);
        }
        assert!((levels[squint] - 0.4).abs() < 1e-6);
        assert_eq!(relative(0.4, levels[squint]), 0.0);
        assert!((relative(0.9, levels[squint]) - 0.5 / 0.6).abs() < 1e-6);
        // A calibration wins over what was learnt.
        let calibrated = [0.2; 52];
        assert_eq!(
            rest.update(9_000_000, &[0.0; 52], Some(&calibrated)),
            calibrated
        );
        // A face smiling from the first frame on still smiles.
        let smile = index("mouthSmileLeft");
        let mut grin = [0.0; 52];
        grin[smile] = 0.9;
        let mut fresh = RestLevels::default();
        let levels = fresh.update(0, &grin, None);
        assert_eq!(levels[smile], rest_ceiling(smile));
        assert!(relative(0.9, levels[smile]) > 0.8);
        // History older than the window is forgotten.
        let later = rest.update(60_000_000, &[0.1; 52], None);
        assert_eq!(later[squint], 0.1);
    }
}
