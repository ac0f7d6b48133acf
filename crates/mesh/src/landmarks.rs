//! From the landmark models' output tensors to 478 landmarks in the image:
//! `TensorsToLandmarksCalculator`, for FaceMesh's attention model with
//! `LandmarksRefinementCalculator` (the index maps of
//! `tensors_to_face_landmarks_with_attention.pbtxt`), then `LandmarkProjectionCalculator`.

use crate::rect::{NormRect, sub_rect_to_image_matrix};

/// Landmarks of the refined mesh: 468 mesh points and 5 per iris.
pub const NUM_LANDMARKS: usize = 478;
/// Side of FaceMesh's attention landmark model's square input.
pub(crate) const ATTENTION_INPUT_SIZE: usize = 192;
/// Side of the Face Landmarker's landmark model's square input.
pub(crate) const LANDMARKER_INPUT_SIZE: usize = 256;
const MESH_POINTS: usize = 468;

/// Lips refinement (80 points) in the mesh's numbering.
const LIPS: [usize; 80] = [
    // Lower outer, upper outer (excluding corners), lower inner, upper inner.
    61, 146, 91, 181, 84, 17, 314, 405, 321, 375, 291, 185, 40, 39, 37, 0, 267, 269, 270, 409, 78,
    95, 88, 178, 87, 14, 317, 402, 318, 324, 308, 191, 80, 81, 82, 13, 312, 311, 310, 415,
    // Lower and upper semi-outer, lower and upper semi-inner.
    76, 77, 90, 180, 85, 16, 315, 404, 320, 307, 306, 184, 74, 73, 72, 11, 302, 303, 304, 408, 62,
    96, 89, 179, 86, 15, 316, 403, 319, 325, 292, 183, 42, 41, 38, 12, 268, 271, 272, 407,
];
/// Left eye refinement (71 points): contour, then halos and eyebrow.
const LEFT_EYE: [usize; 71] = [
    33, 7, 163, 144, 145, 153, 154, 155, 133, 246, 161, 160, 159, 158, 157, 173, 130, 25, 110, 24,
    23, 22, 26, 112, 243, 247, 30, 29, 27, 28, 56, 190, 226, 31, 228, 229, 230, 231, 232, 233, 244,
    113, 225, 224, 223, 222, 221, 189, 35, 124, 46, 53, 52, 65, 143, 111, 117, 118, 119, 120, 121,
    128, 245, 156, 70, 63, 105, 66, 107, 55, 193,
];
/// Right eye refinement (71 points), mirroring `LEFT_EYE`.
const RIGHT_EYE: [usize; 71] = [
    263, 249, 390, 373, 374, 380, 381, 382, 362, 466, 388, 387, 386, 385, 384, 398, 359, 255, 339,
    254, 253, 252, 256, 341, 463, 467, 260, 259, 257, 258, 286, 414, 446, 261, 448, 449, 450, 451,
    452, 453, 464, 342, 445, 444, 443, 442, 441, 413, 265, 353, 276, 283, 282, 295, 372, 340, 346,
    347, 348, 349, 350, 357, 465, 383, 300, 293, 334, 296, 336, 285, 417,
];
/// The iris points get the mean depth of their eye's contour (the first 16 eye points).
const EYE_CONTOUR: usize = 16;
const LEFT_IRIS: usize = 468;
const RIGHT_IRIS: usize = 473;
const IRIS_POINTS: usize = 5;

/// Raw outputs of the landmark model, in 192-pixel crop units.
pub(crate) struct RawLandmarks<'a> {
    /// 468 x (x, y, z).
    pub mesh: &'a [f32],
    /// 80 x (x, y).
    pub lips: &'a [f32],
    /// 71 x (x, y) each.
    pub left_eye: &'a [f32],
    pub right_eye: &'a [f32],
    /// 5 x (x, y) each.
    pub left_iris: &'a [f32],
    pub right_iris: &'a [f32],
}

/// The Face Landmarker's 478 landmarks (x, y, z in crop pixels) normalized to the crop (z
/// scaled like x).
pub(crate) fn decode(raw: &[f32]) -> Vec<[f32; 3]> {
    let size = LANDMARKER_INPUT_SIZE as f32;
    raw.chunks_exact(3)
        .take(NUM_LANDMARKS)
        .map(|p| [p[0] / size, p[1] / size, p[2] / size / 1.0])
        .collect()
}

/// The attention model's 478 refined landmarks normalized to the crop (z scaled like x).
pub(crate) fn refine(raw: &RawLandmarks<'_>) -> Vec<[f32; 3]> {
    let size = ATTENTION_INPUT_SIZE as f32;
    let mut out = vec![[0f32; 3]; NUM_LANDMARKS];
    for (i, p) in raw.mesh.chunks_exact(3).take(MESH_POINTS).enumerate() {
        out[i] = [p[0] / size, p[1] / size, p[2] / size / 1.0];
    }
    // Lips and eyes replace x and y and keep the mesh's depth.
    for (tensor, indices) in [
        (raw.lips, &LIPS[..]),
        (raw.left_eye, &LEFT_EYE[..]),
        (raw.right_eye, &RIGHT_EYE[..]),
    ] {
        for (p, &i) in tensor.chunks_exact(2).zip(indices) {
            out[i][0] = p[0] / size;
            out[i][1] = p[1] / size;
        }
    }
    for (tensor, first, eye) in [
        (raw.left_iris, LEFT_IRIS, &LEFT_EYE),
        (raw.right_iris, RIGHT_IRIS, &RIGHT_EYE),
    ] {
        let depth = eye[..EYE_CONTOUR].iter().map(|&i| out[i][2]).sum::<f32>() / EYE_CONTOUR as f32;
        for (k, p) in tensor.chunks_exact(2).take(IRIS_POINTS).enumerate() {
            out[first + k] = [p[0] / size, p[1] / size, depth];
        }
    }
    out
}

/// Maps landmarks normalized to the (rotated) crop `rect` into the image (normalized), as
/// FaceMesh's graph does (`NORM_RECT` alone: z scaled by the rect's normalized width).
pub(crate) fn project(landmarks: &mut [[f32; 3]], rect: &NormRect) {
    let (sin, cos) = rect.rotation.sin_cos();
    for l in landmarks {
        let (x, y) = (l[0] - 0.5, l[1] - 0.5);
        let nx = cos * x - sin * y;
        let ny = sin * x + cos * y;
        *l = [
            nx * rect.width + rect.x_center,
            ny * rect.height + rect.y_center,
            l[2] * rect.width,
        ];
    }
}

/// The Face Landmarker's projection (`NORM_RECT` with `IMAGE_DIMENSIONS`): x and y through the
/// rect's transformation matrix, z scaled by the length of the rect's unit x axis in the
/// normalized image, which is right for a rect that is not square in normalized units.
pub(crate) fn project_with_matrix(
    landmarks: &mut [[f32; 3]],
    rect: &NormRect,
    width: usize,
    height: usize,
) {
    let m = sub_rect_to_image_matrix(&rect.in_pixels(width, height), width, height);
    let xy = |x: f32, y: f32, z: f32| {
        [
            x * m[0] + y * m[1] + z * m[2] + m[3],
            x * m[4] + y * m[5] + z * m[6] + m[7],
        ]
    };
    // CalculateZScale: |(1, 0) - (0, 0)| after projection (std::pow makes it double).
    let (a, b) = (xy(0.0, 0.0, 0.0), xy(1.0, 0.0, 0.0));
    let z_scale = (((b[0] - a[0]) as f64).powi(2) + ((b[1] - a[1]) as f64).powi(2)).sqrt() as f32;
    for l in landmarks {
        let [x, y] = xy(l[0], l[1], l[2]);
        *l = [x, y, z_scale * l[2]];
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashSet;

    #[test]
    fn refinement_maps_are_distinct_mesh_points() {
        for map in [&LIPS[..], &LEFT_EYE[..], &RIGHT_EYE[..]] {
            let set: HashSet<_> = map.iter().collect();
            assert_eq!(set.len(), map.len());
            assert!(map.iter().all(|&i| i < MESH_POINTS));
        }
    }

    #[test]
    fn refinement_overrides_xy_keeps_depth_and_averages_iris_depth() {
        let mesh: Vec<f32> = (0..MESH_POINTS)
            .flat_map(|i| [96.0, 96.0, i as f32])
            .collect();
        let lips = vec![19.2; 160];
        let eye = vec![38.4; 142];
        let iris = vec![192.0; 10];
        let raw = RawLandmarks {
            mesh: &mesh,
            lips: &lips,
            left_eye: &eye,
            right_eye: &eye,
            left_iris: &iris,
            right_iris: &iris,
        };
        let out = refine(&raw);
        assert_eq!(out.len(), NUM_LANDMARKS);
        assert_eq!(out[1], [0.5, 0.5, 1.0 / 192.0]);
        assert!((out[61][0] - 0.1).abs() < 1e-6 && out[61][2] == 61.0 / 192.0);
        assert!((out[33][1] - 0.2).abs() < 1e-6);
        let want = LEFT_EYE[..16]
            .iter()
            .map(|&i| i as f32 / 192.0)
            .sum::<f32>()
            / 16.0;
        assert!((out[468][2] - want).abs() < 1e-6);
        assert_eq!(out[477][..2], [1.0, 1.0]);
    }

    #[test]
    fn landmarker_points_are_divided_by_the_crop_side() {
        let raw: Vec<f32> = (0..NUM_LANDMARKS * 3).map(|i| i as f32).collect();
        let out = decode(&raw);
        assert_eq!(out.len(), NUM_LANDMARKS);
        assert_eq!(out[0], [0.0, 1.0 / 256.0, 2.0 / 256.0]);
        assert_eq!(out[477][2], (477.0 * 3.0 + 2.0) / 256.0);
    }

    #[test]
    fn projection_rotates_scales_and_shifts() {
        let rect = NormRect {
            x_center: 0.5,
            y_center: 0.4,
            width: 0.2,
            height: 0.4,
            rotation: std::f32::consts::FRAC_PI_2,
        };
        let mut lm = vec![[1.0, 0.5, 0.1]];
        project(&mut lm, &rect);
        // Crop's right edge midpoint, turned a quarter clockwise: below the centre.
        assert!(
            (lm[0][0] - 0.5).abs() < 1e-6 && (lm[0][1] - 0.6).abs() < 1e-6,
            "{:?}",
            lm[0]
        );
        assert!((lm[0][2] - 0.02).abs() < 1e-7);
    }

    #[test]
    fn matrix_projection_agrees_on_square_rects_and_scales_depth_by_the_true_width() {
        // 0.2 x 0.25 of a 500x400 image: 100 x 100 px, turned a quarter.
        let rect = NormRect {
            x_center: 0.5,
            y_center: 0.4,
            width: 0.2,
            height: 0.25,
            rotation: std::f32::consts::FRAC_PI_2,
        };
        let mut by_matrix = vec![[1.0, 0.5, 0.1], [0.25, 0.75, -0.2]];
        project_with_matrix(&mut by_matrix, &rect, 500, 400);
        // The crop's right edge midpoint lands 50 px below the centre: (250, 210) px.
        assert!(
            (by_matrix[0][0] * 500.0 - 250.0).abs() < 1e-3,
            "{:?}",
            by_matrix[0]
        );
        assert!(
            (by_matrix[0][1] * 400.0 - 210.0).abs() < 1e-3,
            "{:?}",
            by_matrix[0]
        );
        // Turned a quarter, the crop's x axis runs down the image: 100 px of the 400 px
        // height is 0.25 of it, so z (normalized like x) is scaled by 100 / 500 = 0.2... of
        // the image's width at rotation 0 but by the axis' length 0.25 here.
        assert!((by_matrix[0][2] - 0.025).abs() < 1e-6, "{:?}", by_matrix[0]);
        let mut by_rect = vec![[1.0, 0.5, 0.1], [0.25, 0.75, -0.2]];
        project(
            &mut by_rect,
            &NormRect {
                rotation: 0.0,
                ..rect
            },
        );
        let mut unturned = vec![[1.0, 0.5, 0.1], [0.25, 0.75, -0.2]];
        project_with_matrix(
            &mut unturned,
            &NormRect {
                rotation: 0.0,
                ..rect
            },
            500,
            400,
        );
        for (a, b) in by_rect.iter().zip(&unturned) {
            for k in 0..3 {
                assert!((a[k] - b[k]).abs() < 1e-6, "{a:?} vs {b:?}");
            }
        }
    }
}
