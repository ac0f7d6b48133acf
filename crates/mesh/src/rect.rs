//! Face regions: `DetectionsToRectsCalculator`, `RectTransformationCalculator` and
//! `AssociationNormRectCalculator` with the options of MediaPipe's face graphs: FaceMesh's
//! (`face_detection_front_detection_to_roi.pbtxt`, `face_landmark_landmarks_to_roi.pbtxt`,
//! `face_landmark_front_cpu.pbtxt`) and the Face Landmarker's (`face_detector_graph.cc`,
//! `face_landmarks_detector_graph.cc`, `face_landmarker_graph.cc`).

use crate::detection::{Detection, iou};
use crate::warp::RotatedRect;

/// A rotated rectangle normalized to the image (MediaPipe's `NormalizedRect`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct NormRect {
    pub x_center: f32,
    pub y_center: f32,
    pub width: f32,
    pub height: f32,
    /// Radians, in (-pi, pi].
    pub rotation: f32,
}

impl NormRect {
    /// The rectangle in pixels of a `width` x `height` image (MediaPipe's `GetRoi`).
    pub(crate) fn in_pixels(&self, width: usize, height: usize) -> RotatedRect {
        let (w, h) = (width as f32, height as f32);
        RotatedRect {
            center_x: self.x_center * w,
            center_y: self.y_center * h,
            width: self.width * w,
            height: self.height * h,
            rotation: self.rotation,
        }
    }
}

/// Both face graphs grow the rectangle by 1.5 (and square it on its long side in pixels, except
/// the Face Landmarker's rectangle from a detection).
const SCALE: f32 = 1.5;
/// Landmarks whose line gives the face's roll: the outer corners of the two eyes.
const ROLL_FROM_LANDMARKS: (usize, usize) = (33, 263);
/// Detection keypoints whose line gives the roll: the two eyes.
const ROLL_FROM_DETECTION: (usize, usize) = (0, 1);

/// MediaPipe's `NormalizeRadians`: into [-pi, pi).
fn normalize_radians(angle: f32) -> f32 {
    use std::f64::consts::PI;
    (angle as f64 - 2.0 * PI * ((angle as f64 + PI) / (2.0 * PI)).floor()) as f32
}

/// Roll that brings the line from `start` to `end` (normalized points) to horizontal.
fn rotation(start: [f32; 2], end: [f32; 2], width: u32, height: u32) -> f32 {
    let (x0, y0) = (start[0] * width as f32, start[1] * height as f32);
    let (x1, y1) = (end[0] * width as f32, end[1] * height as f32);
    normalize_radians(0.0 - (-(y1 - y0)).atan2(x1 - x0))
}

/// `RectTransformationCalculator` with scale 1.5, no shift, `square_long` when `square`.
fn enlarge(rect: NormRect, width: u32, height: u32, square: bool) -> NormRect {
    let (mut w, mut h) = (rect.width, rect.height);
    if square {
        let long_side = (w * width as f32).max(h * height as f32);
        w = long_side / width as f32;
        h = long_side / height as f32;
    }
    NormRect {
        width: w * SCALE,
        height: h * SCALE,
        ..rect
    }
}

/// The landmark model's ROI for a detection (normalized to the image), squared on its long
/// side when `square` (FaceMesh) or not (the Face Landmarker).
pub(crate) fn from_detection(d: &Detection, width: u32, height: u32, square: bool) -> NormRect {
    let (s, e) = ROLL_FROM_DETECTION;
    let rect = NormRect {
        x_center: d.xmin + d.width / 2.0,
        y_center: d.ymin + d.height / 2.0,
        width: d.width,
        height: d.height,
        rotation: rotation(d.keypoints[s], d.keypoints[e], width, height),
    };
    enlarge(rect, width, height, square)
}

/// The next frame's ROI from this frame's landmarks (normalized x, y): their bounding box,
/// rolled with the eye corners, grown for motion.
pub(crate) fn from_landmarks(landmarks: &[[f32; 3]], width: u32, height: u32) -> NormRect {
    let (mut x_min, mut x_max) = (f32::MAX, f32::MIN);
    let (mut y_min, mut y_max) = (f32::MAX, f32::MIN);
    for l in landmarks {
        x_min = x_min.min(l[0]);
        x_max = x_max.max(l[0]);
        y_min = y_min.min(l[1]);
        y_max = y_max.max(l[1]);
    }
    let (w, h) = (x_max - x_min, y_max - y_min);
    let (s, e) = ROLL_FROM_LANDMARKS;
    let point = |i: usize| [landmarks[i][0], landmarks[i][1]];
    let rect = NormRect {
        x_center: x_min + w / 2.0,
        y_center: y_min + h / 2.0,
        width: w,
        height: h,
        rotation: rotation(point(s), point(e), width, height),
    };
    enlarge(rect, width, height, true)
}

/// Merges rects in the order given, as MediaPipe's association does: each rect added replaces
/// the earlier ones it overlaps by more than `min_similarity` IoU (rotation ignored). FaceMesh
/// passes detections then tracked faces (0.5: tracked faces win over fresh detections of
/// themselves), the Face Landmarker tracked faces then detections (`min_tracking_confidence`).
pub(crate) fn associate<T>(
    items: impl IntoIterator<Item = (NormRect, T)>,
    min_similarity: f32,
) -> Vec<(NormRect, T)> {
    let boxed = |r: &NormRect| {
        [
            r.x_center - r.width / 2.0,
            r.y_center - r.height / 2.0,
            r.width,
            r.height,
        ]
    };
    let mut out: Vec<(NormRect, T)> = Vec::new();
    for (rect, tag) in items {
        out.retain(|(prev, _)| iou(boxed(&rect), boxed(prev)) <= min_similarity);
        out.push((rect, tag));
    }
    out
}

/// `GetRotatedSubRectToRectTransformMatrix`: the row-major 4x4 matrix from points normalized to
/// the rotated rectangle `roi` (pixels) to points normalized to the `width` x `height` image
/// (z scaled like x).
pub(crate) fn sub_rect_to_image_matrix(
    roi: &RotatedRect,
    width: usize,
    height: usize,
) -> [f32; 16] {
    let (a, b) = (roi.width, roi.height);
    let (d, c) = roi.rotation.sin_cos();
    let (e, f) = (roi.center_x, roi.center_y);
    let (g, h) = (1.0 / width as f32, 1.0 / height as f32);
    let mut m = [0f32; 16];
    m[0] = a * c * g;
    m[1] = -b * d * g;
    m[3] = (-0.5 * a * c + 0.5 * b * d + e) * g;
    m[4] = a * d * h;
    m[5] = b * c * h;
    m[7] = (-0.5 * b * c - 0.5 * a * d + f) * h;
    m[10] = a * g;
    m[15] = 1.0;
    m
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f32::consts::{FRAC_PI_2, PI};

    #[test]
    fn radians_wrap_into_minus_pi_to_pi() {
        assert!((normalize_radians(3.0 * FRAC_PI_2) + FRAC_PI_2).abs() < 1e-6);
        assert!((normalize_radians(-3.0 * FRAC_PI_2) - FRAC_PI_2).abs() < 1e-6);
        assert_eq!(normalize_radians(0.25), 0.25);
    }

    #[test]
    fn level_eyes_give_no_roll_and_a_tilted_line_does() {
        assert_eq!(rotation([0.2, 0.5], [0.6, 0.5], 100, 100), 0.0);
        // End point lower on screen (y grows down): the face is rolled clockwise.
        let r = rotation([0.2, 0.2], [0.6, 0.6], 100, 100);
        assert!((r - PI / 4.0).abs() < 1e-6, "{r}");
        // Pixel aspect matters: the same normalized points on a wide image roll less.
        assert!(rotation([0.2, 0.2], [0.6, 0.6], 200, 100) < r);
    }

    #[test]
    fn detection_rect_is_squared_in_pixels_and_grown() {
        let d = Detection {
            score: 0.9,
            xmin: 0.25,
            ymin: 0.25,
            width: 0.25,
            height: 0.5,
            keypoints: [
                [0.3, 0.4],
                [0.45, 0.4],
                [0.0; 2],
                [0.0; 2],
                [0.0; 2],
                [0.0; 2],
            ],
        };
        // 400x200 image: 100x100 px box, squared stays 100 px, grown to 150 px.
        let r = from_detection(&d, 400, 200, true);
        assert!((r.x_center - 0.375).abs() < 1e-6 && (r.y_center - 0.5).abs() < 1e-6);
        assert!((r.width * 400.0 - 150.0).abs() < 1e-3 && (r.height * 200.0 - 150.0).abs() < 1e-3);
        assert_eq!(r.rotation, 0.0);
        // Unsquared, a 100x60 px box grows to 150x90 px.
        let d = Detection { height: 0.3, ..d };
        let r = from_detection(&d, 400, 200, false);
        assert!((r.width * 400.0 - 150.0).abs() < 1e-3 && (r.height * 200.0 - 90.0).abs() < 1e-3);
        let r = from_detection(&d, 400, 200, true);
        assert!((r.height * 200.0 - 150.0).abs() < 1e-3);
    }

    #[test]
    fn landmark_rect_encloses_landmarks() {
        let mut lm = vec![[0.5f32, 0.5, 0.0]; 478];
        lm[0] = [0.4, 0.3, 0.0];
        lm[1] = [0.6, 0.7, 0.0];
        lm[33] = [0.45, 0.5, 0.0];
        lm[263] = [0.55, 0.5, 0.0];
        let r = from_landmarks(&lm, 100, 100);
        assert!((r.x_center - 0.5).abs() < 1e-6 && (r.y_center - 0.5).abs() < 1e-6);
        assert!((r.width - 0.6).abs() < 1e-6 && (r.height - 0.6).abs() < 1e-6);
        assert_eq!(r.rotation, 0.0);
    }

    #[test]
    fn association_prefers_later_overlapping_rects() {
        let at = |x: f32| NormRect {
            x_center: x,
            y_center: 0.5,
            width: 0.2,
            height: 0.2,
            rotation: 0.0,
        };
        let merged = associate(
            [
                (at(0.3), "det a"),
                (at(0.7), "det b"),
                (at(0.31), "tracked a"),
            ],
            0.5,
        );
        let tags: Vec<_> = merged.iter().map(|(_, t)| *t).collect();
        assert_eq!(tags, ["det b", "tracked a"]);
        // Half overlapping (IoU 1/3): the same face at 0.3, two faces at 0.5.
        assert_eq!(associate([(at(0.3), 1), (at(0.4), 2)], 0.3).len(), 1);
        assert_eq!(associate([(at(0.3), 1), (at(0.4), 2)], 0.5).len(), 2);
    }

    #[test]
    fn the_sub_rect_matrix_maps_its_corners_into_the_image() {
        let m = sub_rect_to_image_matrix(
            &RotatedRect {
                center_x: 180.0,
                center_y: 144.0,
                width: 360.0,
                height: 360.0,
                rotation: 0.0,
            },
            360,
            288,
        );
        let p = |x: f32, y: f32| [x * m[0] + y * m[1] + m[3], x * m[4] + y * m[5] + m[7]];
        assert_eq!(p(0.0, 0.0), [0.0, -0.125]);
        assert_eq!(p(1.0, 1.0), [1.0, 1.125]);
    }
}
