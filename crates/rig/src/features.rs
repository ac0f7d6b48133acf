//! Raw geometric measurements of one face, taken in the head frame (the landmarks with the head
//! pose undone, in the reference face's metres), so they do not change when the head turns, tilts
//! or moves. Lengths are in units of the neutral face's outer eye-corner distance.

use serde::{Deserialize, Serialize};

use crate::geometry::Point;
use crate::landmarks::{self, Eye, LEFT_EYE, RIGHT_EYE};

/// What the rig measures on a face before mapping it to parameters. Per-side pairs are
/// `[left, right]` (the subject's).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Measurements {
    /// Lid gap over eye width.
    pub eye_opening: [f32; 2],
    /// Iris centre relative to the eye corners' midpoint, over eye width: `[x, y]`, +x towards the
    /// subject's left, +y up.
    pub iris: [[f32; 2]; 2],
    /// Inner-lip gap.
    pub mouth_gap: f32,
    /// Distance between the mouth corners.
    pub mouth_width: f32,
    /// Height of each mouth corner above the lips' line (a third of the way from the upper to the
    /// lower inner lip, where a relaxed corner sits whatever the jaw does).
    pub corner_height: [f32; 2],
    /// How far each corner is from the face's midline.
    pub corner_spread: [f32; 2],
    /// Height of the inner and outer half of each brow: `[[inner, outer]; 2]`.
    pub brow_height: [[f32; 2]; 2],
}

fn xy_distance(a: &Point, b: &Point) -> f64 {
    (a.x - b.x).hypot(a.y - b.y)
}

fn eye(points: &[Point], eye: &Eye) -> (f32, [f32; 2]) {
    let (a, b) = (
        &points[eye.corner_image_left],
        &points[eye.corner_image_right],
    );
    let width = xy_distance(a, b).max(1e-9);
    let gap = eye
        .lids
        .iter()
        .map(|&(top, bottom)| xy_distance(&points[top], &points[bottom]))
        .sum::<f64>()
        / eye.lids.len() as f64;
    let (ux, uy) = ((b.x - a.x) / width, (b.y - a.y) / width);
    let centre = (a + b) / 2.0;
    let iris = points[eye.iris] - centre;
    let along = (iris.x * ux + iris.y * uy) / width;
    let up = (-iris.x * uy + iris.y * ux) / width;
    ((gap / width) as f32, [along as f32, up as f32])
}

fn mean_height(points: &[Point], indices: &[usize]) -> f64 {
    indices.iter().map(|&i| points[i].y).sum::<f64>() / indices.len() as f64
}

/// Measures a face given in the head frame; `unit` is the neutral eye-corner distance.
pub fn measure(points: &[Point], unit: f64) -> Measurements {
    let (open_l, iris_l) = eye(points, &LEFT_EYE);
    let (open_r, iris_r) = eye(points, &RIGHT_EYE);
    let gap = landmarks::INNER_LIPS
        .iter()
        .map(|&(top, bottom)| xy_distance(&points[top], &points[bottom]))
        .sum::<f64>()
        / landmarks::INNER_LIPS.len() as f64;
    let (upper, lower) = (
        &points[landmarks::UPPER_INNER_LIP],
        &points[landmarks::LOWER_INNER_LIP],
    );
    let lips_line = (2.0 * upper.y + lower.y) / 3.0;
    let (left, right) = (
        &points[landmarks::MOUTH_CORNER_LEFT],
        &points[landmarks::MOUTH_CORNER_RIGHT],
    );
    let u = |v: f64| (v / unit) as f32;
    Measurements {
        eye_opening: [open_l, open_r],
        iris: [iris_l, iris_r],
        mouth_gap: u(gap),
        mouth_width: u(xy_distance(left, right)),
        corner_height: [u(left.y - lips_line), u(right.y - lips_line)],
        corner_spread: [u(left.x), u(-right.x)],
        brow_height: [
            [
                u(mean_height(points, &landmarks::BROW_LEFT_INNER)),
                u(mean_height(points, &landmarks::BROW_LEFT_OUTER)),
            ],
            [
                u(mean_height(points, &landmarks::BROW_RIGHT_INNER)),
                u(mean_height(points, &landmarks::BROW_RIGHT_OUTER)),
            ],
        ],
    }
}

/// Median of each measurement over several frames (a calibration capture).
pub fn median(samples: &[Measurements]) -> Measurements {
    let med = |f: &dyn Fn(&Measurements) -> f32| {
        let mut v: Vec<f32> = samples.iter().map(f).collect();
        v.sort_by(f32::total_cmp);
        v[v.len() / 2]
    };
    let pair = |f: &dyn Fn(&Measurements, usize) -> f32| [med(&|m| f(m, 0)), med(&|m| f(m, 1))];
    Measurements {
        eye_opening: pair(&|m, s| m.eye_opening[s]),
        iris: [pair(&|m, k| m.iris[0][k]), pair(&|m, k| m.iris[1][k])],
        mouth_gap: med(&|m| m.mouth_gap),
        mouth_width: med(&|m| m.mouth_width),
        corner_height: pair(&|m, s| m.corner_height[s]),
        corner_spread: pair(&|m, s| m.corner_spread[s]),
        brow_height: [
            pair(&|m, k| m.brow_height[0][k]),
            pair(&|m, k| m.brow_height[1][k]),
        ],
    }
}
