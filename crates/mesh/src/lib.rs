//! kamen-mesh: MediaPipe's face landmarks reproduced in Rust on RGB pixels, with either of
//! MediaPipe's two face pipelines (mediapipe 0.10.21), chosen by [`MeshConfig::model`]:
//!
//! - [`MeshModel::Landmarker`] (the default): MediaPipe Tasks' Face Landmarker
//!   (`face_landmarker_graph`): 478 landmarks from its newer landmark model, the 52 blendshape
//!   scores of its blendshape model and the facial transformation matrix of its face geometry
//!   pipeline.
//! - [`MeshModel::FaceMesh`]: the legacy `FaceMesh(refine_landmarks=True)` solution
//!   (`face_landmark_front_cpu`): 478 landmarks from the attention model.
//!
//! Both find faces with BlazeFace short-range and compute landmarks in a rotated crop around
//! each; in video mode the next frame's crop comes from the current landmarks, so the detector
//! runs only when a face is lost. Models are MediaPipe's own converted to ONNX (models/), run by
//! ONNX Runtime through `ort` with its OpenVINO provider by default; every step around them
//! (crop sampling bit for bit, anchors, NMS, rectangles, refinement, smoothing, geometry)
//! follows MediaPipe's calculators, so the results match MediaPipe's (see tests/).
//!
//! ```no_run
//! use kamen_mesh::{BLENDSHAPE_NAMES, FaceMesh, ImageView, MeshConfig};
//! # fn main() -> Result<(), kamen_mesh::MeshError> {
//! let mut mesh = FaceMesh::new(&MeshConfig::default())?;
//! let (width, height, rgb) = (640, 480, vec![0u8; 640 * 480 * 3]);
//! for face in mesh.process_at(ImageView { width, height, data: &rgb }, 0)? {
//!     let nose_tip = face.landmarks[1]; // [x px, y px, z px]
//!     println!("nose at {nose_tip:?}, presence {:.2}", face.presence);
//!     if let Some(scores) = face.blendshapes {
//!         println!("{} {:.2}", BLENDSHAPE_NAMES[25], scores[25]); // jawOpen
//!     }
//! }
//! # Ok(())
//! # }
//! ```

mod blendshapes;
mod detection;
mod detector;
mod geometry;
mod landmark_models;
mod landmarks;
mod models;
mod pipeline;
mod rect;
mod smoothing;
mod warp;

use std::path::PathBuf;

pub use blendshapes::{BLENDSHAPE_NAMES, NUM_BLENDSHAPES};
pub use geometry::Matrix4;
pub use landmarks::NUM_LANDMARKS;
pub use pipeline::{FaceMesh, ModelLoad, StageTimes};

/// An RGB image: `width * height` pixels of 3 bytes (R, G, B), rows packed without padding.
#[derive(Debug, Clone, Copy)]
pub struct ImageView<'a> {
    pub width: u32,
    pub height: u32,
    pub data: &'a [u8],
}

/// How [`FaceMesh`] runs; the defaults are MediaPipe's.
#[derive(Debug, Clone)]
pub struct MeshConfig {
    /// Which MediaPipe pipeline runs (default: the Face Landmarker).
    pub model: MeshModel,
    /// Folder with the models: `KAMEN_MODELS_DIR`, else the repository's models/.
    pub models_dir: PathBuf,
    /// Treat every image on its own (detect each time) instead of tracking a video
    /// (MediaPipe's `static_image_mode`, or the Face Landmarker's IMAGE running mode).
    pub static_image_mode: bool,
    /// Most faces to return (at least 1): `max_num_faces` / `num_faces`.
    pub max_faces: usize,
    /// Detector score a face needs (MediaPipe: 0.5): `min_detection_confidence` /
    /// `min_face_detection_confidence`.
    pub min_detection_confidence: f32,
    /// FaceMesh: the face presence score the landmark model must give to keep a face (0.5);
    /// below it the face is dropped and the detector runs on the next frame.
    /// Face Landmarker: the overlap (IoU, 0.5) above which a detection and a tracked face are
    /// the same face (MediaPipe Tasks uses its `min_tracking_confidence` so).
    pub min_tracking_confidence: f32,
    /// Face Landmarker: the face presence score to keep a face (`min_face_presence_confidence`,
    /// 0.5); FaceMesh uses `min_tracking_confidence` for that.
    pub min_presence_confidence: f32,
    /// ONNX Runtime threads per model run (1 suits a shared 2-core machine).
    pub intra_threads: usize,
    /// Let ONNX Runtime's worker threads spin while waiting (only with `intra_threads > 1`).
    pub intra_spinning: bool,
    /// What runs the models: `KAMEN_MESH_PROVIDER` (`openvino` or `cpu`), else OpenVINO.
    pub execution_provider: ExecutionProvider,
}

/// MediaPipe's two face pipelines (`landmarker`, `facemesh` in configuration files).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MeshModel {
    /// MediaPipe Tasks' Face Landmarker: landmarks, 52 blendshapes, transformation matrix.
    #[default]
    Landmarker,
    /// The legacy FaceMesh solution (`refine_landmarks=True`): landmarks only.
    #[serde(rename = "facemesh")]
    FaceMesh,
}

impl MeshModel {
    /// The name in configs and on command lines: `landmarker` or `facemesh`.
    pub fn name(self) -> &'static str {
        match self {
            MeshModel::Landmarker => "landmarker",
            MeshModel::FaceMesh => "facemesh",
        }
    }
}

impl std::fmt::Display for MeshModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for MeshModel {
    type Err = MeshError;

    fn from_str(s: &str) -> Result<Self, MeshError> {
        match s {
            "landmarker" => Ok(MeshModel::Landmarker),
            "facemesh" => Ok(MeshModel::FaceMesh),
            other => Err(MeshError::Runtime(format!(
                "unknown face model {other:?}: use landmarker or facemesh"
            ))),
        }
    }
}

/// What runs the models.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExecutionProvider {
    /// ONNX Runtime's OpenVINO provider on the CPU, in FP32, for the landmark models (about 3x
    /// faster than the CPU provider on them, bench/mesh_speed.rs); the detector and the
    /// blendshape model run on the same build's CPU provider, as fast for them and quicker to
    /// start. Needs the onnxruntime-openvino build (`KAMEN_ORT_OPENVINO_DYLIB`, fetched by
    /// scripts/setup.sh).
    OpenVino,
    /// ONNX Runtime's own CPU provider (`ORT_DYLIB_PATH`).
    Cpu,
}

impl ExecutionProvider {
    /// `KAMEN_MESH_PROVIDER` if set (`openvino` or `cpu`), else OpenVINO.
    pub fn from_env() -> Result<Self, MeshError> {
        match std::env::var("KAMEN_MESH_PROVIDER").as_deref() {
            Err(_) | Ok("") | Ok("openvino") => Ok(ExecutionProvider::OpenVino),
            Ok("cpu") => Ok(ExecutionProvider::Cpu),
            Ok(other) => Err(MeshError::Runtime(format!(
                "KAMEN_MESH_PROVIDER={other}: use openvino or cpu"
            ))),
        }
    }
}

impl Default for MeshConfig {
    fn default() -> Self {
        MeshConfig {
            model: MeshModel::default(),
            models_dir: models::default_models_dir(),
            static_image_mode: false,
            max_faces: 1,
            min_detection_confidence: 0.5,
            min_tracking_confidence: 0.5,
            min_presence_confidence: 0.5,
            intra_threads: 1,
            intra_spinning: false,
            // An invalid value is reported by FaceMesh::new, which reads it again.
            execution_provider: ExecutionProvider::from_env()
                .unwrap_or(ExecutionProvider::OpenVino),
        }
    }
}

/// The rotated square the landmarks were computed in, in pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaceRect {
    pub x_center: f32,
    pub y_center: f32,
    pub width: f32,
    pub height: f32,
    /// Radians; positive turns the crop clockwise on screen (the face's roll).
    pub rotation: f32,
}

/// One face found in an image.
#[derive(Debug, Clone, PartialEq)]
pub struct Face {
    /// [`NUM_LANDMARKS`] points `[x, y, z]` in pixels: x right, y down, z toward the camera
    /// negative, relative to the head's centre and scaled like x (MediaPipe's normalized z
    /// times the image width). Indices are MediaPipe's (468 mesh, then iris 468..478).
    pub landmarks: Vec<[f32; 3]>,
    /// The crop these landmarks come from.
    pub rect: FaceRect,
    /// Face presence score of the landmark model, 0..1.
    pub presence: f32,
    /// Detector score when this frame's crop came from a fresh detection; `None` when the
    /// face was tracked from the previous frame's landmarks.
    pub detection_score: Option<f32>,
    /// Face Landmarker: the 52 blendshape scores (0..1) in MediaPipe's order, named by
    /// [`BLENDSHAPE_NAMES`] (`_neutral` first). `None` with FaceMesh.
    pub blendshapes: Option<[f32; NUM_BLENDSHAPES]>,
    /// Face Landmarker: the facial transformation matrix (MediaPipe's
    /// `facial_transformation_matrixes`), mapping MediaPipe's canonical face model
    /// (centimetres) into camera space (centimetres; x right, y up, the face at negative z;
    /// `m[row][col]`, translation in the last column). `None` with FaceMesh and for a
    /// degenerate face.
    pub transformation_matrix: Option<Matrix4>,
    /// Face Landmarker: the landmark model's tongue-out score, 0..1 (ARKit's `tongueOut`,
    /// which MediaPipe's 52 blendshapes lack: the model computes it, MediaPipe's graph does not
    /// pass it on). `None` with FaceMesh.
    pub tongue_out: Option<f32>,
}

/// What can go wrong; each message is one line saying what to do.
#[derive(Debug, thiserror::Error)]
pub enum MeshError {
    #[error("{}: {reason}", path.display())]
    Model { path: PathBuf, reason: String },
    #[error("{0}")]
    Runtime(String),
    #[error("invalid image: {0}")]
    Image(String),
}
