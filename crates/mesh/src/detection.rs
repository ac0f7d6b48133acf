//! BlazeFace short-range post-processing, as in MediaPipe's `face_detection.pbtxt` and
//! `face_detector_graph.cc`: SSD anchors (`SsdAnchorsCalculator`), box and keypoint decoding
//! (`TensorsToDetectionsCalculator`), weighted non-maximum suppression
//! (`NonMaxSuppressionCalculator`) and projection out of the letterboxed tensor
//! (`DetectionProjectionCalculator`).

/// Side of the detector's square input tensor.
pub(crate) const INPUT_SIZE: usize = 128;
/// Anchors of the short-range model: 16x16x2 + 8x8x6.
pub(crate) const NUM_ANCHORS: usize = 896;
/// Values per anchor in the regressor tensor: box (4) and 6 keypoints (x, y).
pub(crate) const NUM_COORDS: usize = 16;
pub(crate) const NUM_KEYPOINTS: usize = 6;
/// Raw scores are clipped to +-100 before the sigmoid.
const SCORE_CLIPPING: f32 = 100.0;

/// A detected face, coordinates normalized to the tensor (before projection) or the image.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Detection {
    pub score: f32,
    pub xmin: f32,
    pub ymin: f32,
    pub width: f32,
    pub height: f32,
    /// Right eye, left eye, nose tip, mouth, right ear, left ear (subject's sides), as (x, y).
    pub keypoints: [[f32; 2]; NUM_KEYPOINTS],
}

/// Anchor centres (x, y) of the short-range model (fixed anchor size 1).
pub(crate) fn anchors() -> Vec<[f32; 2]> {
    // num_layers 4, strides [8, 16, 16, 16], aspect ratio 1 plus one interpolated scale:
    // two anchors per cell on the 16x16 map, six (three layers of stride 16) on the 8x8 one.
    let strides = [8usize, 16, 16, 16];
    let mut anchors = Vec::with_capacity(NUM_ANCHORS);
    let mut layer = 0;
    while layer < strides.len() {
        let mut per_cell = 0;
        let mut last = layer;
        while last < strides.len() && strides[last] == strides[layer] {
            per_cell += 2;
            last += 1;
        }
        let side = (INPUT_SIZE as f32 / strides[layer] as f32).ceil() as usize;
        for y in 0..side {
            for x in 0..side {
                let cx = (x as f32 + 0.5) * 1.0 / side as f32;
                let cy = (y as f32 + 0.5) * 1.0 / side as f32;
                anchors.extend(std::iter::repeat_n([cx, cy], per_cell));
            }
        }
        layer = last;
    }
    anchors
}

/// Decodes raw model outputs into detections with a score of at least `min_score`,
/// normalized to the 128x128 tensor.
pub(crate) fn decode(
    regressors: &[f32],
    scores: &[f32],
    anchors: &[[f32; 2]],
    min_score: f32,
) -> Vec<Detection> {
    let scale = INPUT_SIZE as f32;
    let mut out = Vec::new();
    for (i, anchor) in anchors.iter().enumerate() {
        let raw = scores[i].clamp(-SCORE_CLIPPING, SCORE_CLIPPING);
        let score = 1.0f32 / (1.0f32 + (-raw).exp());
        if score < min_score {
            continue;
        }
        // reverse_output_order: x, y, w, h; anchors have w = h = 1.
        let r = &regressors[i * NUM_COORDS..(i + 1) * NUM_COORDS];
        let x_center = r[0] / scale * 1.0 + anchor[0];
        let y_center = r[1] / scale * 1.0 + anchor[1];
        let w = r[2] / scale * 1.0;
        let h = r[3] / scale * 1.0;
        let (xmin, ymin) = (x_center - w / 2.0, y_center - h / 2.0);
        let (xmax, ymax) = (x_center + w / 2.0, y_center + h / 2.0);
        let (width, height) = (xmax - xmin, ymax - ymin);
        // Negative or NaN sizes come from bad predictions; MediaPipe drops them.
        if !(width >= 0.0 && height >= 0.0) {
            continue;
        }
        let keypoints = std::array::from_fn(|k| {
            let kx = r[4 + k * 2] / scale * 1.0 + anchor[0];
            let ky = r[4 + k * 2 + 1] / scale * 1.0 + anchor[1];
            [kx, ky]
        });
        out.push(Detection {
            score,
            xmin,
            ymin,
            width,
            height,
            keypoints,
        });
    }
    out
}

/// Intersection over union of two boxes given as (xmin, ymin, width, height).
pub(crate) fn iou(a: [f32; 4], b: [f32; 4]) -> f32 {
    let (ax1, ay1) = (a[0] + a[2], a[1] + a[3]);
    let (bx1, by1) = (b[0] + b[2], b[1] + b[3]);
    // MediaPipe's Rectangle::Intersects: touching boxes intersect (with zero area).
    if ax1 < b[0] || bx1 < a[0] || ay1 < b[1] || by1 < a[1] {
        return 0.0;
    }
    let iw = ax1.min(bx1) - a[0].max(b[0]);
    let ih = ay1.min(by1) - a[1].max(b[1]);
    let intersection = iw.max(0.0) * ih.max(0.0);
    let union = a[2] * a[3] + b[2] * b[3] - intersection;
    if union > 0.0 {
        intersection / union
    } else {
        0.0
    }
}

fn bbox(d: &Detection) -> [f32; 4] {
    [d.xmin, d.ymin, d.width, d.height]
}

/// MediaPipe's weighted non-maximum suppression: the best remaining detection absorbs all
/// that overlap it by more than `min_suppression_iou` (FaceMesh 0.3, the Face Landmarker
/// 0.5), its box and keypoints becoming their score-weighted mean (its score stays its own).
pub(crate) fn weighted_nms(
    mut detections: Vec<Detection>,
    min_suppression_iou: f32,
) -> Vec<Detection> {
    detections.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut remaining: Vec<usize> = (0..detections.len()).collect();
    let mut out = Vec::new();
    while let Some(&first) = remaining.first() {
        let top = &detections[first];
        let (candidates, rest): (Vec<usize>, Vec<usize>) = remaining
            .iter()
            .partition(|&&i| iou(bbox(&detections[i]), bbox(top)) > min_suppression_iou);
        let mut merged = top.clone();
        if !candidates.is_empty() {
            let (mut xmin, mut ymin, mut xmax, mut ymax, mut total) =
                (0f32, 0f32, 0f32, 0f32, 0f32);
            let mut keypoints = [[0f32; 2]; NUM_KEYPOINTS];
            for &i in &candidates {
                let d = &detections[i];
                total += d.score;
                xmin += d.xmin * d.score;
                ymin += d.ymin * d.score;
                xmax += (d.xmin + d.width) * d.score;
                ymax += (d.ymin + d.height) * d.score;
                for (acc, k) in keypoints.iter_mut().zip(&d.keypoints) {
                    acc[0] += k[0] * d.score;
                    acc[1] += k[1] * d.score;
                }
            }
            merged.xmin = xmin / total;
            merged.ymin = ymin / total;
            merged.width = xmax / total - merged.xmin;
            merged.height = ymax / total - merged.ymin;
            for (k, acc) in merged.keypoints.iter_mut().zip(&keypoints) {
                *k = [acc[0] / total, acc[1] / total];
            }
        }
        out.push(merged);
        if rest.len() == remaining.len() {
            break;
        }
        remaining = rest;
    }
    out
}

/// Maps a detection through a row-major 4x4 matrix (only the 2-D affine part is used): the
/// keypoints directly, the box as the axis-aligned hull of its four projected corners.
pub(crate) fn project(d: &Detection, m: &[f32; 16]) -> Detection {
    let p = |x: f32, y: f32| [x * m[0] + y * m[1] + m[3], x * m[4] + y * m[5] + m[7]];
    let (x0, y0, x1, y1) = (d.xmin, d.ymin, d.xmin + d.width, d.ymin + d.height);
    let corners = [p(x0, y0), p(x1, y0), p(x1, y1), p(x0, y1)];
    let min_x = corners.iter().map(|c| c[0]).fold(f32::INFINITY, f32::min);
    let min_y = corners.iter().map(|c| c[1]).fold(f32::INFINITY, f32::min);
    let max_x = corners
        .iter()
        .map(|c| c[0])
        .fold(f32::NEG_INFINITY, f32::max);
    let max_y = corners
        .iter()
        .map(|c| c[1])
        .fold(f32::NEG_INFINITY, f32::max);
    Detection {
        score: d.score,
        xmin: min_x,
        ymin: min_y,
        width: max_x - min_x,
        height: max_y - min_y,
        keypoints: d.keypoints.map(|k| p(k[0], k[1])),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(score: f32, xmin: f32, ymin: f32, size: f32) -> Detection {
        Detection {
            score,
            xmin,
            ymin,
            width: size,
            height: size,
            keypoints: [[xmin, ymin]; NUM_KEYPOINTS],
        }
    }

    #[test]
    fn anchors_cover_both_grids_in_mediapipe_order() {
        let a = anchors();
        assert_eq!(a.len(), NUM_ANCHORS);
        assert_eq!(a[0], [0.5 / 16.0, 0.5 / 16.0]);
        assert_eq!(a[1], a[0]);
        assert_eq!(a[2], [1.5 / 16.0, 0.5 / 16.0]);
        assert_eq!(a[512], [0.5 / 8.0, 0.5 / 8.0]);
        assert_eq!(a[517], a[512]);
        assert_eq!(a[895], [7.5 / 8.0, 7.5 / 8.0]);
    }

    #[test]
    fn decoding_applies_anchor_offsets_scale_and_sigmoid() {
        let a = anchors();
        let mut reg = vec![0f32; NUM_ANCHORS * NUM_COORDS];
        let mut scores = vec![-10f32; NUM_ANCHORS];
        // Anchor 512 at (1/16, 1/16): box centre moved by (+12.8, -6.4) px, 32 x 64 px.
        reg[512 * 16..512 * 16 + 6].copy_from_slice(&[12.8, -6.4, 32.0, 64.0, 6.4, 0.0]);
        scores[512] = 2.0;
        let d = decode(&reg, &scores, &a, 0.5);
        assert_eq!(d.len(), 1);
        let d = &d[0];
        assert!((d.score - 1.0 / (1.0 + (-2.0f32).exp())).abs() < 1e-7);
        assert!((d.xmin - (0.0625 + 0.1 - 0.125)).abs() < 1e-6);
        assert!((d.ymin - (0.0625 - 0.05 - 0.25)).abs() < 1e-6);
        assert!((d.width - 0.25).abs() < 1e-6 && (d.height - 0.5).abs() < 1e-6);
        assert!((d.keypoints[0][0] - 0.1125).abs() < 1e-6);
        assert!((d.keypoints[1][1] - 0.0625).abs() < 1e-6);
    }

    #[test]
    fn iou_of_known_boxes() {
        assert_eq!(iou([0.0, 0.0, 1.0, 1.0], [0.0, 0.0, 1.0, 1.0]), 1.0);
        assert!((iou([0.0, 0.0, 2.0, 1.0], [1.0, 0.0, 2.0, 1.0]) - 1.0 / 3.0).abs() < 1e-6);
        assert_eq!(iou([0.0, 0.0, 1.0, 1.0], [2.0, 2.0, 1.0, 1.0]), 0.0);
    }

    #[test]
    fn weighted_nms_merges_overlaps_and_keeps_separate_faces() {
        let merged = weighted_nms(
            vec![
                det(0.6, 0.12, 0.1, 0.2),
                det(0.9, 0.1, 0.1, 0.2),
                det(0.8, 0.6, 0.6, 0.2),
            ],
            0.3,
        );
        assert_eq!(merged.len(), 2);
        assert_eq!(merged[0].score, 0.9);
        let want = (0.9 * 0.1 + 0.6 * 0.12) / 1.5;
        assert!((merged[0].xmin - want).abs() < 1e-6, "{}", merged[0].xmin);
        assert!((merged[0].keypoints[0][0] - want).abs() < 1e-6);
        assert!((merged[0].width - 0.2).abs() < 1e-6);
        // A lone detection goes through the same weighting (float rounding aside).
        assert_eq!(merged[1].score, 0.8);
        assert!((merged[1].xmin - 0.6).abs() < 1e-6 && (merged[1].width - 0.2).abs() < 1e-6);
    }

    #[test]
    fn the_overlap_threshold_decides_what_merges() {
        // IoU 0.6 / 1.4 = 0.43: merged at FaceMesh's 0.3, kept apart at the Landmarker's 0.5.
        let pair = || vec![det(0.9, 0.0, 0.0, 1.0), det(0.8, 0.4, 0.0, 1.0)];
        assert_eq!(weighted_nms(pair(), 0.3).len(), 1);
        assert_eq!(weighted_nms(pair(), 0.5).len(), 2);
    }

    #[test]
    fn projection_maps_the_box_hull_and_keypoints() {
        // Letterbox of a 360x288 image: x is unchanged, y scaled by 360/288 and shifted.
        let m = [
            1.0, 0.0, 0.0, 0.0, 0.0, 1.25, 0.0, -0.125, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
        ];
        let p = project(&det(0.7, 0.2, 0.3, 0.4), &m);
        assert!((p.ymin - 0.25).abs() < 1e-6 && (p.height - 0.5).abs() < 1e-6);
        assert!((p.xmin - 0.2).abs() < 1e-6 && (p.width - 0.4).abs() < 1e-6);
        assert!((p.keypoints[2][1] - 0.25).abs() < 1e-6);
    }
}
