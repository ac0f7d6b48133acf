//! The Face Landmarker's blendshape model (`face_blendshapes_graph.cc`): 146 of the 478
//! landmarks, in image pixels (`LandmarksToTensorCalculator` with x, y scaled by the image
//! size), give 52 scores in MediaPipe's order (`TensorsToClassificationCalculator` with no
//! activation: the model's own sigmoid outputs).

use ort::session::Session;
use ort::value::TensorRef;

use crate::MeshError;
use crate::models::{self, output, run_error};

/// How many scores the blendshape model gives.
pub const NUM_BLENDSHAPES: usize = 52;

/// The blendshape names in the model's order (MediaPipe's `kBlendshapeNames`): `_neutral`
/// first (MediaPipe says to ignore it), then the 51 ARKit blendshapes (Left = the subject's
/// left).
pub const BLENDSHAPE_NAMES: [&str; NUM_BLENDSHAPES] = [
    "_neutral",
    "browDownLeft",
    "browDownRight",
    "browInnerUp",
    "browOuterUpLeft",
    "browOuterUpRight",
    "cheekPuff",
    "cheekSquintLeft",
    "cheekSquintRight",
    "eyeBlinkLeft",
    "eyeBlinkRight",
    "eyeLookDownLeft",
    "eyeLookDownRight",
    "eyeLookInLeft",
    "eyeLookInRight",
    "eyeLookOutLeft",
    "eyeLookOutRight",
    "eyeLookUpLeft",
    "eyeLookUpRight",
    "eyeSquintLeft",
    "eyeSquintRight",
    "eyeWideLeft",
    "eyeWideRight",
    "jawForward",
    "jawLeft",
    "jawOpen",
    "jawRight",
    "mouthClose",
    "mouthDimpleLeft",
    "mouthDimpleRight",
    "mouthFrownLeft",
    "mouthFrownRight",
    "mouthFunnel",
    "mouthLeft",
    "mouthLowerDownLeft",
    "mouthLowerDownRight",
    "mouthPressLeft",
    "mouthPressRight",
    "mouthPucker",
    "mouthRight",
    "mouthRollLower",
    "mouthRollUpper",
    "mouthShrugLower",
    "mouthShrugUpper",
    "mouthSmileLeft",
    "mouthSmileRight",
    "mouthStretchLeft",
    "mouthStretchRight",
    "mouthUpperUpLeft",
    "mouthUpperUpRight",
    "noseSneerLeft",
    "noseSneerRight",
];

/// The landmarks the model reads (`kLandmarksSubsetIdxs`), in its input order.
const SUBSET: [usize; 146] = [
    0, 1, 4, 5, 6, 7, 8, 10, 13, 14, 17, 21, 33, 37, 39, 40, 46, 52, 53, 54, 55, 58, 61, 63, 65,
    66, 67, 70, 78, 80, 81, 82, 84, 87, 88, 91, 93, 95, 103, 105, 107, 109, 127, 132, 133, 136,
    144, 145, 146, 148, 149, 150, 152, 153, 154, 155, 157, 158, 159, 160, 161, 162, 163, 168, 172,
    173, 176, 178, 181, 185, 191, 195, 197, 234, 246, 249, 251, 263, 267, 269, 270, 276, 282, 283,
    284, 285, 288, 291, 293, 295, 296, 297, 300, 308, 310, 311, 312, 314, 317, 318, 321, 323, 324,
    332, 334, 336, 338, 356, 361, 362, 365, 373, 374, 375, 377, 378, 379, 380, 381, 382, 384, 385,
    386, 387, 388, 389, 390, 397, 398, 400, 402, 405, 409, 415, 454, 466, 468, 469, 470, 471, 472,
    473, 474, 475, 476, 477,
];

pub(crate) struct BlendshapeModel {
    session: Session,
    points: Vec<f32>,
}

impl BlendshapeModel {
    pub(crate) fn new(session: Session) -> Self {
        BlendshapeModel {
            session,
            points: vec![0.0; SUBSET.len() * 2],
        }
    }

    /// The 52 scores of a face, from its 478 landmarks normalized to a `width` x `height` image.
    pub(crate) fn run(
        &mut self,
        landmarks: &[[f32; 3]],
        width: u32,
        height: u32,
    ) -> Result<[f32; NUM_BLENDSHAPES], MeshError> {
        fill_points(landmarks, width, height, &mut self.points);
        let name = models::BLENDSHAPES.name;
        let input = TensorRef::from_array_view(([1usize, SUBSET.len(), 2], &self.points[..]))
            .map_err(run_error(name))?;
        let outputs = self
            .session
            .run(ort::inputs!["points" => input])
            .map_err(run_error(name))?;
        let scores = output(&outputs, "blendshapes")?;
        scores.try_into().map_err(|_| {
            MeshError::Runtime(format!(
                "{name}: {} scores, expected {NUM_BLENDSHAPES}",
                scores.len()
            ))
        })
    }
}

/// The model's input: the subset's x and y in pixels.
fn fill_points(landmarks: &[[f32; 3]], width: u32, height: u32, points: &mut [f32]) {
    let (w, h) = (width as f32, height as f32);
    for (xy, &i) in points.chunks_exact_mut(2).zip(&SUBSET) {
        xy[0] = landmarks[i][0] * w;
        xy[1] = landmarks[i][1] * h;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::NUM_LANDMARKS;
    use std::collections::HashSet;

    #[test]
    fn names_are_mediapipes_neutral_then_the_51_arkit_shapes() {
        assert_eq!(BLENDSHAPE_NAMES[0], "_neutral");
        assert_eq!(BLENDSHAPE_NAMES[9], "eyeBlinkLeft");
        assert_eq!(BLENDSHAPE_NAMES[25], "jawOpen");
        assert_eq!(BLENDSHAPE_NAMES[51], "noseSneerRight");
        let set: HashSet<_> = BLENDSHAPE_NAMES.iter().collect();
        assert_eq!(set.len(), NUM_BLENDSHAPES);
    }

    #[test]
    fn the_subset_is_ordered_distinct_landmarks_with_both_irises() {
        assert!(SUBSET.windows(2).all(|w| w[0] < w[1]));
        assert_eq!(
            SUBSET[SUBSET.len() - 10..],
            [468, 469, 470, 471, 472, 473, 474, 475, 476, 477]
        );
        assert!(SUBSET.iter().all(|&i| i < NUM_LANDMARKS));
    }

    #[test]
    fn points_are_image_pixels() {
        let landmarks: Vec<[f32; 3]> = (0..NUM_LANDMARKS)
            .map(|i| [i as f32 / 1000.0, 0.5, 0.1])
            .collect();
        let mut points = vec![0.0; SUBSET.len() * 2];
        fill_points(&landmarks, 640, 480, &mut points);
        assert_eq!(points[..2], [0.0, 240.0]);
        assert_eq!(points[4], 4.0 / 1000.0 * 640.0);
        assert_eq!(points[290..], [477.0 / 1000.0 * 640.0, 240.0]);
    }
}
