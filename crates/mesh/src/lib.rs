//! kamen-mesh: MediaPipe Face Mesh (`FaceMesh(refine_landmarks=True)`, the
//! `face_landmark_front_cpu` graph of mediapipe 0.10.21) reproduced in Rust on RGB pixels.
//!
//! BlazeFace short-range finds faces; the attention landmark model gives 478 points (468 mesh,
//! 10 iris) in a rotated crop around each; in video mode the next frame's crop comes from the
//! current landmarks, so the detector runs only when a face is lost. Models are the MediaPipe
//! ones converted to ONNX (models/), run by ONNX Runtime through `ort` with its OpenVINO
//! provider by default; every step around them (crop sampling bit for bit, anchors, NMS,
//! rectangles, refinement) follows MediaPipe's calculators, so the landmarks match MediaPipe's
//! to a fraction of a pixel (see tests/parity.rs).
//!
//! ```no_run
//! use kamen_mesh::{FaceMesh, ImageView, MeshConfig};
//! # fn main() -> Result<(), kamen_mesh::MeshError> {
//! let mut mesh = FaceMesh::new(&MeshConfig::default())?;
//! let (width, height, rgb) = (640, 480, vec![0u8; 640 * 480 * 3]);
//! for face in mesh.process(ImageView { width, height, data: &rgb })? {
//!     let nose_tip = face.landmarks[1]; // [x px, y px, z px]
//!     println!("nose at {nose_tip:?}, presence {:.2}", face.presence);
//! }
//! # Ok(())
//! # }
//! ```

mod detection;
mod landmarks;
mod models;
mod pipeline;
mod rect;
mod warp;

use std::path::PathBuf;

pub use landmarks::NUM_LANDMARKS;
pub use pipeline::FaceMesh;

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
    /// Folder with the ONNX models: `KAMEN_MODELS_DIR`, else the repository's models/.
    pub models_dir: PathBuf,
    /// Treat every image on its own (detect each time) instead of tracking a video.
    pub static_image_mode: bool,
    /// Most faces to return (at least 1).
    pub max_faces: usize,
    /// Detector score a face needs (MediaPipe: 0.5).
    pub min_detection_confidence: f32,
    /// Face presence score the landmark model must give to keep a face (MediaPipe: 0.5);
    /// below it the face is dropped and the detector runs on the next frame.
    pub min_tracking_confidence: f32,
    /// ONNX Runtime threads per model run (1 suits a shared 2-core machine).
    pub intra_threads: usize,
    /// Let ONNX Runtime's worker threads spin while waiting (only with `intra_threads > 1`).
    pub intra_spinning: bool,
    /// What runs the models: `KAMEN_MESH_PROVIDER` (`openvino` or `cpu`), else OpenVINO.
    pub execution_provider: ExecutionProvider,
}

/// What runs the models.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExecutionProvider {
    /// ONNX Runtime's OpenVINO provider on the CPU, in FP32: about 3x faster than the CPU
    /// provider on these models (bench/mesh_speed.rs). Needs the onnxruntime-openvino build
    /// (`KAMEN_ORT_OPENVINO_DYLIB`, fetched by scripts/setup.sh).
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
            models_dir: models::default_models_dir(),
            static_image_mode: false,
            max_faces: 1,
            min_detection_confidence: 0.5,
            min_tracking_confidence: 0.5,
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
