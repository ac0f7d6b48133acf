//! The face graphs: FaceMesh's `face_landmark_front_cpu.pbtxt` and the Face Landmarker's
//! `face_landmarker_graph.cc`. Both detect when too few faces are tracked, run a landmark model
//! in a crop per face and take the next frame's crops from the landmarks; the Face Landmarker
//! then smooths one tracked face's landmarks over time and adds the blendshapes and the facial
//! transformation matrix.

use std::time::Instant;

use crate::blendshapes::BlendshapeModel;
use crate::detector::Detector;
use crate::geometry::FaceGeometry;
use crate::landmark_models::{CropLandmarks, FaceLandmarks, LandmarkModel};
use crate::models::{self, SessionOptions};
use crate::rect::{self, NormRect};
use crate::smoothing::LandmarkSmoother;
use crate::warp::Rgb;
use crate::{ExecutionProvider, Face, FaceRect, ImageView, MeshConfig, MeshError, MeshModel};

/// Where the time of the last [`FaceMesh`] call went, in milliseconds (zero for a stage that
/// did not run).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageTimes {
    /// Face detection (only on frames without enough tracked faces).
    pub detector_ms: f64,
    /// Crops, the landmark model and the landmarks' post-processing (smoothing included).
    pub landmarks_ms: f64,
    /// The blendshape model (Face Landmarker).
    pub blendshapes_ms: f64,
    /// The facial transformation matrix (Face Landmarker).
    pub geometry_ms: f64,
}

/// What loading one part of a [`FaceMesh`] took (reading and checking the file, creating its
/// ONNX Runtime session: for OpenVINO, compiling the model).
#[derive(Debug, Clone, PartialEq)]
pub struct ModelLoad {
    /// The model file, or `onnxruntime` for loading the library and starting its environment.
    pub name: &'static str,
    pub ms: f64,
}

/// How the two graphs differ around the shared steps.
#[derive(Debug, Clone, Copy)]
struct GraphOptions {
    /// Weighted NMS overlap of the detector.
    suppression_iou: f32,
    /// Whether the detector's rect is squared before growing it.
    square_detection_rects: bool,
    /// Association: tracked faces first (the Landmarker) or detections first (FaceMesh), and
    /// the overlap that makes them the same face.
    tracked_first: bool,
    same_face_iou: f32,
    /// Face presence needed to keep a face.
    min_presence: f32,
}

/// The Face Landmarker's models after the landmarks.
struct LandmarkerExtras {
    blendshapes: BlendshapeModel,
    geometry: FaceGeometry,
    smoother: LandmarkSmoother,
}

/// MediaPipe's face landmarks on RGB images, with the pipeline [`MeshConfig::model`] names;
/// see the crate documentation.
pub struct FaceMesh {
    config: MeshConfig,
    options: GraphOptions,
    detector: Detector,
    landmarks: FaceLandmarks,
    extras: Option<LandmarkerExtras>,
    /// Crops for the next frame from this frame's landmarks (video mode).
    tracked: Vec<NormRect>,
    times: StageTimes,
    loads: Vec<ModelLoad>,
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
        let dir = &config.models_dir;
        let mut loads = Vec::new();
        let t0 = Instant::now();
        models::environment(config.execution_provider)?;
        loads.push(ModelLoad {
            name: "onnxruntime",
            ms: ms_since(t0),
        });
        // A session per model (OpenVINO compiles the landmark model), then the geometry.
        let (options, detector, landmarks, extras) = match config.model {
            MeshModel::FaceMesh => {
                let [detector, attention] =
                    models::sessions(dir, [&models::DETECTOR, &models::ATTENTION], options)?;
                loads.extend([&detector, &attention].map(|s| s.load()));
                (
                    GraphOptions {
                        suppression_iou: 0.3,
                        square_detection_rects: true,
                        tracked_first: false,
                        same_face_iou: 0.5,
                        min_presence: config.min_tracking_confidence,
                    },
                    detector.session,
                    LandmarkModel::Attention(attention.session),
                    None,
                )
            }
            MeshModel::Landmarker => {
                let files = [&models::DETECTOR, &models::LANDMARKS, &models::BLENDSHAPES];
                let [detector, landmarks, blendshapes] = models::sessions(dir, files, options)?;
                loads.extend([&detector, &landmarks, &blendshapes].map(|s| s.load()));
                let t0 = Instant::now();
                let geometry = FaceGeometry::load(dir, &models::GEOMETRY)?;
                loads.push(ModelLoad {
                    name: models::GEOMETRY.name,
                    ms: ms_since(t0),
                });
                (
                    GraphOptions {
                        suppression_iou: 0.5,
                        square_detection_rects: false,
                        tracked_first: true,
                        same_face_iou: config.min_tracking_confidence,
                        min_presence: config.min_presence_confidence,
                    },
                    detector.session,
                    LandmarkModel::Landmarker(landmarks.session),
                    Some(LandmarkerExtras {
                        blendshapes: BlendshapeModel::new(blendshapes.session),
                        geometry,
                        smoother: LandmarkSmoother::default(),
                    }),
                )
            }
        };
        Ok(FaceMesh {
            config: config.clone(),
            options,
            detector: Detector::new(detector),
            landmarks: FaceLandmarks::new(landmarks),
            extras,
            tracked: Vec::new(),
            times: StageTimes::default(),
            loads,
        })
    }

    /// The pipeline this instance runs.
    pub fn model(&self) -> MeshModel {
        self.config.model
    }

    /// The faces in `image` (at most `max_faces`), tracking them across calls in video mode.
    /// Without the frame's time the Face Landmarker cannot smooth landmarks over time: use
    /// [`FaceMesh::process_at`] for MediaPipe's video-mode output.
    pub fn process(&mut self, image: ImageView<'_>) -> Result<Vec<Face>, MeshError> {
        self.run(image, None)
    }

    /// [`FaceMesh::process`] for a video frame taken at `timestamp_us` (microseconds, rising
    /// from frame to frame; MediaPipe's `detect_for_video` timestamp in µs). In video mode with
    /// one face, the Face Landmarker smooths the landmarks over time with these timestamps, as
    /// MediaPipe does; FaceMesh and image mode ignore them.
    pub fn process_at(
        &mut self,
        image: ImageView<'_>,
        timestamp_us: i64,
    ) -> Result<Vec<Face>, MeshError> {
        self.run(image, Some(timestamp_us))
    }

    fn run(
        &mut self,
        image: ImageView<'_>,
        timestamp_us: Option<i64>,
    ) -> Result<Vec<Face>, MeshError> {
        let src = validate(&image)?;
        let (w, h) = (image.width, image.height);
        self.times = StageTimes::default();
        let video = !self.config.static_image_mode;
        let tracked = if video {
            std::mem::take(&mut self.tracked)
        } else {
            Vec::new()
        };
        let options = self.options;
        let mut rois: Vec<(NormRect, Option<f32>)> = if tracked.len() < self.config.max_faces {
            let t0 = Instant::now();
            let detections = self.detector.detect(
                &src,
                self.config.min_detection_confidence,
                options.suppression_iou,
            )?;
            self.times.detector_ms = ms_since(t0);
            let fresh = detections.iter().take(self.config.max_faces).map(|d| {
                let r = rect::from_detection(d, w, h, options.square_detection_rects);
                (r, Some(d.score))
            });
            let tracked = tracked.into_iter().map(|r| (r, None));
            if options.tracked_first {
                rect::associate(tracked.chain(fresh), options.same_face_iou)
            } else {
                rect::associate(fresh.chain(tracked), options.same_face_iou)
            }
        } else {
            tracked.into_iter().map(|r| (r, None)).collect()
        };
        // Fresh detections that overlap no tracked face add to them: never more than asked for.
        rois.truncate(self.config.max_faces);
        let t0 = Instant::now();
        let mut found = Vec::with_capacity(rois.len());
        for (roi, detection_score) in rois {
            let crop = self.landmarks.run(&src, &roi)?;
            if crop.presence < options.min_presence {
                continue;
            }
            if video {
                self.tracked.push(rect::from_landmarks(&crop.points, w, h));
            }
            found.push((roi, detection_score, crop));
        }
        // The Face Landmarker smooths the landmarks of a single tracked face over time and
        // starts over on a frame without it.
        if let Some(extras) = &mut self.extras
            && video
            && self.config.max_faces == 1
            && let Some(t) = timestamp_us
        {
            match found.first_mut() {
                Some((_, _, crop)) => extras.smoother.apply(&mut crop.points, w, h, t),
                None => extras.smoother.reset(),
            }
        }
        self.times.landmarks_ms = ms_since(t0);
        found
            .into_iter()
            .map(|(roi, score, crop)| self.face(roi, score, crop, w, h))
            .collect()
    }

    /// The face in a known crop `rect` (pixels), as if it had been tracked there: no
    /// detection, no smoothing, and the tracking state is left alone. `None` when the landmark
    /// model's presence score is below the pipeline's presence threshold.
    pub fn process_rect(
        &mut self,
        image: ImageView<'_>,
        rect: &FaceRect,
    ) -> Result<Option<Face>, MeshError> {
        let src = validate(&image)?;
        self.times = StageTimes::default();
        let (fw, fh) = (image.width as f32, image.height as f32);
        let roi = NormRect {
            x_center: rect.x_center / fw,
            y_center: rect.y_center / fh,
            width: rect.width / fw,
            height: rect.height / fh,
            rotation: rect.rotation,
        };
        let t0 = Instant::now();
        let crop = self.landmarks.run(&src, &roi)?;
        self.times.landmarks_ms = ms_since(t0);
        if crop.presence < self.options.min_presence {
            return Ok(None);
        }
        let face = self.face(roi, None, crop, image.width, image.height)?;
        Ok(Some(face))
    }

    /// A face from its landmarks (normalized): the Landmarker's blendshapes and matrix, pixels.
    fn face(
        &mut self,
        roi: NormRect,
        detection_score: Option<f32>,
        crop: CropLandmarks,
        width: u32,
        height: u32,
    ) -> Result<Face, MeshError> {
        let CropLandmarks {
            presence,
            mut points,
            tongue_out,
        } = crop;
        let (mut blendshapes, mut transformation_matrix) = (None, None);
        if let Some(extras) = &mut self.extras {
            let t0 = Instant::now();
            blendshapes = Some(extras.blendshapes.run(&points, width, height)?);
            let t1 = Instant::now();
            transformation_matrix = extras
                .geometry
                .transformation_matrix(&points, width, height);
            self.times.blendshapes_ms += (t1 - t0).as_secs_f64() * 1000.0;
            self.times.geometry_ms += ms_since(t1);
        }
        let (fw, fh) = (width as f32, height as f32);
        for p in &mut points {
            *p = [p[0] * fw, p[1] * fh, p[2] * fw];
        }
        Ok(Face {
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
            blendshapes,
            transformation_matrix,
            tongue_out,
        })
    }

    /// Forgets tracked faces: the next frame starts with detection (and new smoothing).
    pub fn reset(&mut self) {
        self.tracked.clear();
        if let Some(extras) = &mut self.extras {
            extras.smoother.reset();
        }
    }

    /// Where the time of the last call went.
    pub fn stage_times(&self) -> StageTimes {
        self.times
    }

    /// What loading each part took, in load order.
    pub fn model_loads(&self) -> &[ModelLoad] {
        &self.loads
    }
}

fn ms_since(t0: Instant) -> f64 {
    t0.elapsed().as_secs_f64() * 1000.0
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

#[cfg(test)]
mod tests {
    use super::*;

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

    #[test]
    fn model_names_round_trip_and_unknown_ones_say_what_to_use() {
        for model in [MeshModel::Landmarker, MeshModel::FaceMesh] {
            assert_eq!(model.name().parse::<MeshModel>().unwrap(), model);
        }
        assert_eq!(MeshModel::default(), MeshModel::Landmarker);
        let err = "mesh".parse::<MeshModel>().unwrap_err().to_string();
        assert!(err.contains("landmarker or facemesh"), "{err}");
    }
}
