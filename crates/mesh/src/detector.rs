//! BlazeFace short-range on a whole image, as both face graphs run it (`face_detection.pbtxt`
//! of FaceMesh, `face_detector_graph.cc` of the Face Landmarker): the image letterboxed into
//! 128x128 (zero border), the model, then the decoding, weighted NMS and projection of
//! [`crate::detection`]. The two graphs differ only in the NMS overlap they merge.

use ort::session::Session;
use ort::value::TensorRef;

use crate::MeshError;
use crate::detection::{self, Detection};
use crate::models::{self, output, run_error};
use crate::rect;
use crate::warp::{self, Border, Rgb, RotatedRect};

pub(crate) struct Detector {
    session: Session,
    anchors: Vec<[f32; 2]>,
    pixels: Vec<u8>,
    tensor: Vec<f32>,
    values: [f32; 256],
}

impl Detector {
    pub(crate) fn new(session: Session) -> Self {
        let n = detection::INPUT_SIZE * detection::INPUT_SIZE * 3;
        Detector {
            session,
            anchors: detection::anchors(),
            pixels: vec![0; n],
            tensor: vec![0.0; n],
            values: warp::value_table(-1.0, 1.0),
        }
    }

    /// Faces in the image with a score of at least `min_score`, best first, boxes and
    /// keypoints normalized to the image; NMS merges boxes overlapping more than
    /// `suppression_iou`.
    pub(crate) fn detect(
        &mut self,
        src: &Rgb<'_>,
        min_score: f32,
        suppression_iou: f32,
    ) -> Result<Vec<Detection>, MeshError> {
        let size = detection::INPUT_SIZE;
        let roi = letterbox(src.width, src.height);
        warp::crop(src, &roi, size, size, Border::Zero, &mut self.pixels);
        for (t, &p) in self.tensor.iter_mut().zip(&self.pixels) {
            *t = self.values[p as usize];
        }
        let name = models::DETECTOR.name;
        let input = TensorRef::from_array_view(([1usize, size, size, 3], &self.tensor[..]))
            .map_err(run_error(name))?;
        let outputs = self
            .session
            .run(ort::inputs!["input" => input])
            .map_err(run_error(name))?;
        let raw = detection::decode(
            output(&outputs, "regressors")?,
            output(&outputs, "classificators")?,
            &self.anchors,
            min_score,
        );
        let matrix = rect::sub_rect_to_image_matrix(&roi, src.width, src.height);
        Ok(detection::weighted_nms(raw, suppression_iou)
            .iter()
            .map(|d| detection::project(d, &matrix))
            .collect())
    }
}

/// `GetRoi` + `PadRoi` for the detector: the whole image, letterboxed to a square.
fn letterbox(width: usize, height: usize) -> RotatedRect {
    let (w, h) = (width as f32, height as f32);
    let roi_aspect = h / w;
    let (pw, ph) = if 1.0 > roi_aspect {
        (w, w * 1.0)
    } else {
        (h / 1.0, h)
    };
    RotatedRect {
        center_x: 0.5 * w,
        center_y: 0.5 * h,
        width: pw,
        height: ph,
        rotation: 0.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn letterbox_pads_the_short_side() {
        let wide = letterbox(360, 288);
        assert_eq!((wide.width, wide.height), (360.0, 360.0));
        let tall = letterbox(100, 200);
        assert_eq!((tall.width, tall.height), (200.0, 200.0));
        assert_eq!((tall.center_x, tall.center_y), (50.0, 100.0));
    }
}
