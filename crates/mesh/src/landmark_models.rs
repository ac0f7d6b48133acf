//! The two landmark models on a face crop: FaceMesh's attention model (192x192, refined into
//! 478 points) and the Face Landmarker's model (256x256, 478 points). Each crops the rotated
//! rectangle as MediaPipe's `ImageToTensorCalculator` does (replicated border, values 0..1),
//! runs the model and gives the face presence (sigmoid of the face flag) and the landmarks
//! normalized to the image (and the Landmarker's model its tongue-out score).

use ort::session::Session;
use ort::value::TensorRef;

use crate::MeshError;
use crate::landmarks::{self, RawLandmarks};
use crate::models::{self, output, run_error};
use crate::rect::NormRect;
use crate::warp::{self, Border, Rgb};

/// Which landmark model runs, with its session.
pub(crate) enum LandmarkModel {
    /// FaceMesh's `face_landmark_with_attention`.
    Attention(Session),
    /// The Face Landmarker's `face_landmarks_detector`.
    Landmarker(Session),
}

/// What a landmark model found in a crop.
pub(crate) struct CropLandmarks {
    /// Face presence, 0..1.
    pub presence: f32,
    /// 478 landmarks normalized to the image.
    pub points: Vec<[f32; 3]>,
    /// The Landmarker's model's tongue-out score, 0..1.
    pub tongue_out: Option<f32>,
}

/// A landmark model with its crop buffers.
pub(crate) struct FaceLandmarks {
    model: LandmarkModel,
    size: usize,
    pixels: Vec<u8>,
    tensor: Vec<f32>,
    values: [f32; 256],
}

impl FaceLandmarks {
    pub(crate) fn new(model: LandmarkModel) -> Self {
        let size = match model {
            LandmarkModel::Attention(_) => landmarks::ATTENTION_INPUT_SIZE,
            LandmarkModel::Landmarker(_) => landmarks::LANDMARKER_INPUT_SIZE,
        };
        FaceLandmarks {
            model,
            size,
            pixels: vec![0; size * size * 3],
            tensor: vec![0.0; size * size * 3],
            values: warp::value_table(0.0, 1.0),
        }
    }

    /// The landmarks in the crop `rect`.
    pub(crate) fn run(
        &mut self,
        src: &Rgb<'_>,
        rect: &NormRect,
    ) -> Result<CropLandmarks, MeshError> {
        let size = self.size;
        let roi = rect.in_pixels(src.width, src.height);
        warp::crop(src, &roi, size, size, Border::Replicate, &mut self.pixels);
        for (t, &p) in self.tensor.iter_mut().zip(&self.pixels) {
            *t = self.values[p as usize];
        }
        let shape = [1usize, size, size, 3];
        let (flag, mut points, tongue_out) = match &mut self.model {
            LandmarkModel::Attention(session) => {
                let name = models::ATTENTION.name;
                let input = TensorRef::from_array_view((shape, &self.tensor[..]))
                    .map_err(run_error(name))?;
                let outputs = session
                    .run(ort::inputs!["input_1" => input])
                    .map_err(run_error(name))?;
                let raw = RawLandmarks {
                    mesh: output(&outputs, "output_mesh_identity")?,
                    lips: output(&outputs, "output_lips")?,
                    left_eye: output(&outputs, "output_left_eye")?,
                    right_eye: output(&outputs, "output_right_eye")?,
                    left_iris: output(&outputs, "output_left_iris")?,
                    right_iris: output(&outputs, "output_right_iris")?,
                };
                (
                    output(&outputs, "conv_faceflag")?[0],
                    landmarks::refine(&raw),
                    None,
                )
            }
            LandmarkModel::Landmarker(session) => {
                let name = models::LANDMARKS.name;
                let input = TensorRef::from_array_view((shape, &self.tensor[..]))
                    .map_err(run_error(name))?;
                let outputs = session
                    .run(ort::inputs!["image" => input])
                    .map_err(run_error(name))?;
                let raw = output(&outputs, "landmarks")?;
                if raw.len() < landmarks::NUM_LANDMARKS * 3 {
                    return Err(MeshError::Runtime(format!(
                        "{name}: {} landmark values, expected {}",
                        raw.len(),
                        landmarks::NUM_LANDMARKS * 3
                    )));
                }
                (
                    output(&outputs, "presence")?[0],
                    landmarks::decode(raw),
                    Some(output(&outputs, "tongue_out")?[0]),
                )
            }
        };
        let presence = 1.0 / (1.0 + (-flag).exp());
        match self.model {
            LandmarkModel::Attention(_) => landmarks::project(&mut points, rect),
            LandmarkModel::Landmarker(_) => {
                landmarks::project_with_matrix(&mut points, rect, src.width, src.height)
            }
        }
        Ok(CropLandmarks {
            presence,
            points,
            tongue_out,
        })
    }
}
