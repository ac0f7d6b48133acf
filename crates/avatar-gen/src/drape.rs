//! Curves that hang under gravity and slide over an implicit surface without entering it:
//! the paths of hair locks and hoodie strings.

use glam::Vec3;

use crate::shape::gradient_normal;

pub struct DrapeSpec {
    pub start: Vec3,
    pub direction: Vec3,
    /// 0..1: how much each step keeps the previous direction against gravity.
    pub stiffness: f32,
    /// Stop once the curve is this low (world Y) ...
    pub stop_below: f32,
    /// ... or this long.
    pub max_length: f32,
    /// Sideways pull (world direction, scaled by progress²), e.g. to sweep a fringe.
    pub sweep: Vec3,
}

const STEP: f32 = 0.003;

/// Traces the curve; `clearance(progress)` is how far outside `field` it must stay, with
/// progress running 0..1 from the start height down to `stop_below`.
pub fn drape(
    field: &impl Fn(Vec3) -> f32,
    spec: &DrapeSpec,
    clearance: impl Fn(f32) -> f32,
) -> Vec<Vec3> {
    let mut points = vec![spec.start];
    let mut p = spec.start;
    let mut dir = spec.direction.normalize();
    let drop = (spec.start.y - spec.stop_below).max(1e-3);
    let mut length = 0.0;
    while p.y > spec.stop_below && length < spec.max_length {
        let progress = ((spec.start.y - p.y) / drop).clamp(0.0, 1.0);
        let desired = dir * spec.stiffness
            + Vec3::NEG_Y * (1.0 - spec.stiffness)
            + spec.sweep * progress * progress;
        let mut next = p + desired.normalize() * STEP;
        let wanted = clearance(progress);
        for _ in 0..8 {
            let d = field(next) - wanted;
            if d >= 0.0 {
                break;
            }
            next -= gradient_normal(field, next) * d;
        }
        dir = (next - p).normalize_or(dir);
        length += (next - p).length();
        p = next;
        points.push(p);
    }
    points
}

/// `count` points evenly spaced along the polyline (first and last kept).
pub fn resample(points: &[Vec3], count: usize) -> Vec<Vec3> {
    let mut lengths = vec![0.0];
    for w in points.windows(2) {
        lengths.push(lengths.last().copied().unwrap_or(0.0) + (w[1] - w[0]).length());
    }
    let total = *lengths.last().expect("non-empty polyline");
    let mut out = Vec::with_capacity(count);
    let mut seg = 0;
    for i in 0..count {
        let target = total * i as f32 / (count - 1) as f32;
        while seg + 2 < lengths.len() && lengths[seg + 1] < target {
            seg += 1;
        }
        if seg + 1 >= points.len() {
            out.push(points[seg]);
            continue;
        }
        let span = (lengths[seg + 1] - lengths[seg]).max(1e-9);
        let t = ((target - lengths[seg]) / span).clamp(0.0, 1.0);
        out.push(points[seg].lerp(points[seg + 1], t));
    }
    out
}
