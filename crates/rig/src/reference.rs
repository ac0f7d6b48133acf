//! The neutral reference face the head pose is measured against (until a calibration replaces
//! it with the user's own face).
//!
//! `reference_face.json` is derived by `cargo run --release -p kamen-rig --example
//! derive_reference` from the face mesh's landmarks on two public-domain frontal portraits
//! (scikit-image's `astronaut.png`, NASA, and matplotlib's `grace_hopper.jpg`, US Navy) and on
//! their mirror images: the faces are aligned (generalised Procrustes), averaged — with the
//! mirror images the average is left–right symmetric — put in head axes (+X towards the face's
//! left, the symmetry plane at x = 0, +Z the mean direction the portraits were taken from, so a
//! face looking into the camera has pitch 0) and scaled to metres by the average adult
//! interpupillary distance (63 mm).

use std::sync::LazyLock;

use serde::{Deserialize, Serialize};

use crate::geometry::{Camera, Point, back_project, robust_fit};
use crate::landmarks::{self, STABLE};

/// Average adult interpupillary distance, metres.
pub const INTERPUPILLARY_DISTANCE: f64 = 0.063;

/// A face's 478 landmarks in head axes, metres, origin at the centroid of the stable points.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReferenceFace {
    /// Where the points come from.
    pub about: String,
    pub landmarks: Vec<[f32; 3]>,
}

static REFERENCE: LazyLock<ReferenceFace> = LazyLock::new(|| {
    serde_json::from_str(include_str!("reference_face.json")).expect("reference_face.json parses")
});

/// The face that ships with kamen.
pub fn reference() -> &'static ReferenceFace {
    &REFERENCE
}

impl ReferenceFace {
    pub fn points(&self) -> Vec<Point> {
        self.landmarks.iter().map(|p| to_point(*p)).collect()
    }
}

pub(crate) fn to_point(p: [f32; 3]) -> Point {
    Point::new(p[0] as f64, p[1] as f64, p[2] as f64)
}

pub(crate) fn to_array(p: &Point) -> [f32; 3] {
    [p.x as f32, p.y as f32, p.z as f32]
}

/// Left/right landmark pairs (subject's left first) that fix the symmetry plane's normal.
const MIRROR_PAIRS: [(usize, usize); 12] = [
    (263, 33),
    (362, 133),
    (291, 61),
    (473, 468),
    (345, 116),
    (352, 123),
    (280, 50),
    (454, 234),
    (356, 127),
    (327, 98),
    (300, 70),
    (334, 105),
];

/// Averages faces (landmarks with their image size) into a reference face; see the module docs.
pub fn derive(faces: &[(Vec<[f32; 3]>, u32, u32)], about: &str) -> ReferenceFace {
    assert!(!faces.is_empty(), "no faces to derive a reference from");
    let shapes: Vec<Vec<Point>> = faces
        .iter()
        .map(|(l, w, h)| back_project(l, &Camera::for_image(*w, *h), &STABLE))
        .collect();
    let subset = |shape: &[Point]| STABLE.iter().map(|&i| shape[i]).collect::<Vec<_>>();
    // Generalised Procrustes: align every face to the running mean, average, repeat.
    let mut mean = shapes[0].clone();
    for _ in 0..5 {
        let mut sum = vec![Point::zeros(); landmarks::COUNT];
        for shape in &shapes {
            let fit = robust_fit(&subset(shape), &subset(&mean));
            for (s, p) in sum.iter_mut().zip(shape) {
                *s += fit.apply(p);
            }
        }
        mean = sum.into_iter().map(|s| s / shapes.len() as f64).collect();
    }
    // Axes: +X across the symmetry plane, +Z the mean viewing direction, +Y = Z × X.
    let x = MIRROR_PAIRS
        .iter()
        .fold(Point::zeros(), |acc, &(l, r)| acc + (mean[l] - mean[r]))
        .normalize();
    let towards_camera = shapes.iter().fold(Point::zeros(), |acc, shape| {
        let fit = robust_fit(&subset(&mean), &subset(shape));
        acc + fit.rotation.inverse() * Point::z()
    });
    let z = (towards_camera - x * x.dot(&towards_camera)).normalize();
    let y = z.cross(&x);
    let centre = subset(&mean).iter().sum::<Point>() / STABLE.len() as f64;
    let axes: Vec<Point> = mean
        .iter()
        .map(|p| {
            let d = p - centre;
            Point::new(x.dot(&d), y.dot(&d), z.dot(&d))
        })
        .collect();
    let scale =
        INTERPUPILLARY_DISTANCE / (axes[landmarks::IRIS_LEFT] - axes[landmarks::IRIS_RIGHT]).norm();
    ReferenceFace {
        about: about.to_string(),
        landmarks: axes.iter().map(|p| to_array(&(p * scale))).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_reference_is_metric_frontal_and_symmetric() {
        let face = reference().points();
        assert_eq!(face.len(), landmarks::COUNT);
        let ipd = (face[landmarks::IRIS_LEFT] - face[landmarks::IRIS_RIGHT]).norm();
        assert!((ipd - INTERPUPILLARY_DISTANCE).abs() < 1e-4);
        for &(l, r) in &MIRROR_PAIRS {
            let (a, b) = (face[l], face[r]);
            assert!(a.x > 0.0 && b.x < 0.0, "pair {l}/{r} on the wrong sides");
            // Mirror images of each other within 3 mm.
            assert!(
                (a - Point::new(-b.x, b.y, b.z)).norm() < 0.003,
                "pair {l}/{r}"
            );
        }
        // The nose points at the camera (+Z) and the forehead is above the chin.
        assert!(face[1].z > face[landmarks::CHIN].z);
        assert!(face[landmarks::FOREHEAD].y > face[landmarks::CHIN].y);
    }
}
