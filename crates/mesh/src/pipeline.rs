//! The face mesh graph (`face_landmark_front_cpu.pbtxt`): detection when too few faces are
//! tracked, a landmark crop per face, the next crops from the landmarks.

use ort::session::Session;
use ort::value::TensorRef;

use crate::detection::{self, Detection};
use crate::landmarks::{self, RawLandmarks};
use crate::models::{self, SessionOptions};
use crate::rect::{self, NormRect};
use crate::warp::{self, Border, Rgb, RotatedRect};
use crate::{ExecutionProvider, Face, FaceRect, ImageView, MeshConfig, MeshError};

/// MediaPipe's face mesh on RGB images; see the crate documentation.
pub struct FaceMesh {
    config: MeshConfig,
    detector: Detector,
    landmarker: Landmarker,
    /// Crops for the next frame from this frame's landmarks (video mode).
    tracked: Vec<NormRect>,
}

impl FaceMesh {
    /// Loads and checks the models and starts ONNX Runtime.
    pub fn new(config: &MeshConfig) -> Result<Self, MeshError> {
        if config.max_faces == 0 {
            return Err(MeshError::Runtime("max_faces must be at least 1".into()));
        }
        ExecutionProvider::from_env()?;
        let options = SessionOptions {
            provider: config.execution_provider,
            intra_threads: config.intra_threads,
            spinning: config.intra_spinning,
        };
        let detector_bytes = models::read_model(&config.models_dir, &models::DETECTOR)?;
        let landmarker_bytes = models::read_model(&config.models_dir, &models::LANDMARKER)?;
        Ok(FaceMesh {
            config: config.clone(),
            detector: Detector::new(models::session(
                &detector_bytes,
                options,
                models::DETECTOR.name,
            )?),
            landmarker: Landmarker::new(models::session(
                &landmarker_bytes,
                options,
                models::LANDMARKER.name,
            )?),
            tracked: Vec::new(),
        })
    }

    /// The faces in `image` (at most `max_faces`), tracking them across calls in video mode.
    pub fn process(&mut self, image: ImageView<'_>) -> Result<Vec<Face>, MeshError> {
        let src = validate(&image)?;
        let (w, h) = (image.width, image.height);
        let tracked = if self.config.static_image_mode {
            Vec::new()
        } else {
            std::mem::take(&mut self.tracked)
        };
        let mut rois: Vec<(NormRect, Option<f32>)> = if tracked.len() < self.config.max_faces {
            let detections = self
                .detector
                .detect(&src, self.config.min_detection_confidence)?;
            let fresh = detections
                .iter()
                .take(self.config.max_faces)
                .map(|d| (rect::from_detection(d, w, h), Some(d.score)));
            rect::associate(fresh.chain(tracked.into_iter().map(|r| (r, None))))
        } else {
            tracked.into_iter().map(|r| (r, None)).collect()
        };
        // Fresh detections that overlap no tracked face add to them: never more than asked for.
        rois.truncate(self.config.max_faces);
        let mut faces = Vec::with_capacity(rois.len());
        for (roi, detection_score) in rois {
            if let Some((face, next)) = self.face_at(&src, roi, detection_score)? {
                if !self.config.static_image_mode {
                    self.tracked.push(next);
                }
                faces.push(face);
            }
        }
        Ok(faces)
    }

    /// The face in a known crop `rect` (pixels), as if it had been tracked there: no
    /// detection, and the tracking state is left alone. `None` when the landmark model's
    /// presence score is below `min_tracking_confidence`.
    pub fn process_rect(
        &mut self,
        image: ImageView<'_>,
        rect: &FaceRect,
    ) -> Result<Option<Face>, MeshError> {
        let src = validate(&image)?;
        let (fw, fh) = (image.width as f32, image.height as f32);
        let roi = NormRect {
            x_center: rect.x_center / fw,
            y_center: rect.y_center / fh,
            width: rect.width / fw,
            height: rect.height / fh,
            rotation: rect.rotation,
        };
        Ok(self.face_at(&src, roi, None)?.map(|(face, _)| face))
    }

    /// Landmarks in `roi` and the crop they give for the next frame, if a face is there.
    fn face_at(
        &mut self,
        src: &Rgb<'_>,
        roi: NormRect,
        detection_score: Option<f32>,
    ) -> Result<Option<(Face, NormRect)>, MeshError> {
        let (presence, mut points) = self.landmarker.run(src, &roi)?;
        if presence < self.config.min_tracking_confidence {
            return Ok(None);
        }
        let next = rect::from_landmarks(&points, src.width as u32, src.height as u32);
        let (fw, fh) = (src.width as f32, src.height as f32);
        for p in &mut points {
            *p = [p[0] * fw, p[1] * fh, p[2] * fw];
        }
        let face = Face {
            landmarks: points,
            rect: FaceRect {
                x_center: roi.x_center * fw,
                y_center: roi.y_center * fh,
                width: roi.width * fw,
                height: roi.height * fh,
                rotation: roi.rotation,
            },
            presence,
            detection_score,
        };
        Ok(Some((face, next)))
    }

    /// Forgets tracked faces: the next frame starts with detection.
    pub fn reset(&mut self) {
        self.tracked.clear();
    }
}

fn validate<'a>(image: &ImageView<'a>) -> Result<Rgb<'a>, MeshError> {
    let (w, h) = (image.width as usize, image.height as usize);
    if w == 0 || h == 0 {
        return Err(MeshError::Image(format!("{w}x{h} has no pixels")));
    }
    if image.data.len() != w * h * 3 {
        return Err(MeshError::Image(format!(
            "{w}x{h} RGB needs {} bytes, got {}",
            w * h * 3,
            image.data.len()
        )));
    }
    Ok(Rgb {
        width: w,
        height: h,
        data: image.data,
    })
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

/// `GetRotatedSubRectToRectTransformMatrix`: tensor-normalized to image-normalized points.
fn roi_matrix(roi: &RotatedRect, width: usize, height: usize) -> [f32; 16] {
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

fn output<'s>(
    outputs: &'s ort::session::SessionOutputs<'_>,
    name: &str,
) -> Result<&'s [f32], MeshError> {
    let value = outputs
        .get(name)
        .ok_or_else(|| MeshError::Runtime(format!("model output {name} is missing")))?;
    let (_, data) = value
        .try_extract_tensor::<f32>()
        .map_err(|e| MeshError::Runtime(format!("model output {name}: {e}")))?;
    Ok(data)
}

fn run_error(model: &str) -> impl Fn(ort::Error) -> MeshError + '_ {
    move |e| MeshError::Runtime(format!("{model}: {e}"))
}

struct Detector {
    session: Session,
    anchors: Vec<[f32; 2]>,
    pixels: Vec<u8>,
    tensor: Vec<f32>,
    values: [f32; 256],
}

impl Detector {
    fn new(session: Session) -> Self {
        let n = detection::INPUT_SIZE * detection::INPUT_SIZE * 3;
        Detector {
            session,
            anchors: detection::anchors(),
            pixels: vec![0; n],
            tensor: vec![0.0; n],
            values: warp::value_table(-1.0, 1.0),
        }
    }

    /// Faces in the image, best first, boxes and keypoints normalized to the image.
    fn detect(&mut self, src: &Rgb<'_>, min_score: f32) -> Result<Vec<Detection>, MeshError> {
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
        let matrix = roi_matrix(&roi, src.width, src.height);
        Ok(detection::weighted_nms(raw)
            .iter()
            .map(|d| detection::project(d, &matrix))
            .collect())
    }
}

struct Landmarker {
    session: Session,
    pixels: Vec<u8>,
    tensor: Vec<f32>,
    values: [f32; 256],
}

impl Landmarker {
    fn new(session: Session) -> Self {
        let n = landmarks::INPUT_SIZE * landmarks::INPUT_SIZE * 3;
        Landmarker {
            session,
            pixels: vec![0; n],
            tensor: vec![0.0; n],
            values: warp::value_table(0.0, 1.0),
        }
    }

    /// Face presence and the 478 landmarks normalized to the image, for the crop `rect`.
    fn run(&mut self, src: &Rgb<'_>, rect: &NormRect) -> Result<(f32, Vec<[f32; 3]>), MeshError> {
        let size = landmarks::INPUT_SIZE;
        let (w, h) = (src.width as f32, src.height as f32);
        let roi = RotatedRect {
            center_x: rect.x_center * w,
            center_y: rect.y_center * h,
            width: rect.width * w,
            height: rect.height * h,
            rotation: rect.rotation,
        };
        warp::crop(src, &roi, size, size, Border::Replicate, &mut self.pixels);
        for (t, &p) in self.tensor.iter_mut().zip(&self.pixels) {
            *t = self.values[p as usize];
        }
        let name = models::LANDMARKER.name;
        let input = TensorRef::from_array_view(([1usize, size, size, 3], &self.tensor[..]))
            .map_err(run_error(name))?;
        let outputs = self
            .session
            .run(ort::inputs!["input_1" => input])
            .map_err(run_error(name))?;
        let flag = output(&outputs, "conv_faceflag")?[0];
        let presence = 1.0 / (1.0 + (-flag).exp());
        let raw = RawLandmarks {
            mesh: output(&outputs, "output_mesh_identity")?,
            lips: output(&outputs, "output_lips")?,
            left_eye: output(&outputs, "output_left_eye")?,
            right_eye: output(&outputs, "output_right_eye")?,
            left_iris: output(&outputs, "output_left_iris")?,
            right_iris: output(&outputs, "output_right_iris")?,
        };
        let mut points = landmarks::refine(&raw);
        landmarks::project(&mut points, rect);
        Ok((presence, points))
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

    #[test]
    fn roi_matrix_maps_tensor_corners_to_the_padded_image() {
        let m = roi_matrix(&letterbox(360, 288), 360, 288);
        let p = |x: f32, y: f32| [x * m[0] + y * m[1] + m[3], x * m[4] + y * m[5] + m[7]];
        assert_eq!(p(0.0, 0.0), [0.0, -0.125]);
        assert_eq!(p(1.0, 1.0), [1.0, 1.125]);
    }

    #[test]
    fn images_must_be_packed_rgb() {
        let data = [0u8; 12];
        assert!(
            validate(&ImageView {
                width: 2,
                height: 2,
                data: &data
            })
            .is_ok()
        );
        let err = validate(&ImageView {
            width: 3,
            height: 2,
            data: &data,
        })
        .unwrap_err()
        .to_string();
        assert!(err.contains("18 bytes"), "{err}");
        assert!(
            validate(&ImageView {
                width: 0,
                height: 2,
                data: &[]
            })
            .is_err()
        );
    }
}
