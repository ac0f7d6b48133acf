//! The model files (made by models/convert.sh), checked by sha256, and ONNX Runtime sessions.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::Instant;

use ort::environment::Environment;
use ort::ep::OpenVINO;
use ort::session::Session;
use ort::session::builder::GraphOptimizationLevel;
use sha2::{Digest, Sha256};

use crate::{ExecutionProvider, MeshError, ModelLoad};

/// A committed model file and the sha256 it must have (also listed in models/README.md).
pub(crate) struct ModelFile {
    pub name: &'static str,
    pub sha256: &'static str,
    /// Whether OpenVINO runs it when OpenVINO is the provider. Only the landmark models do:
    /// they run on every frame, 2.5x faster there. Compiling a model for OpenVINO takes 0.1-0.2
    /// s and ~10 MiB; the detector (a frame now and then) and the blendshape model are as fast
    /// on ONNX Runtime's own CPU provider (in the same library), so they start without it
    /// (bench/mesh_speed.rs start-up figures, README).
    pub openvino: bool,
}

/// BlazeFace short-range, the face detector of both pipelines.
pub(crate) const DETECTOR: ModelFile = ModelFile {
    name: "face_detection_short_range.onnx",
    sha256: "e122743b5e3abc2759fffc2c9b26340256d2e4f54f087cbbb7f40cd630111289",
    openvino: false,
};
/// FaceMesh's attention landmark model.
pub(crate) const ATTENTION: ModelFile = ModelFile {
    name: "face_landmark_with_attention.onnx",
    sha256: "169afeeb1a090576f1e81ab4b68f8427635e74cf6c065bc889f7984e37e697a9",
    openvino: true,
};
/// The Face Landmarker's landmark model.
pub(crate) const LANDMARKS: ModelFile = ModelFile {
    name: "face_landmarks_detector.onnx",
    sha256: "da4a1ccf5f1425873ca094f5c7e35aa22fcab828ae778279f693350302027ae4",
    openvino: true,
};
/// The Face Landmarker's blendshape model.
pub(crate) const BLENDSHAPES: ModelFile = ModelFile {
    name: "face_blendshapes.onnx",
    sha256: "076bc8411dd80cacf504ea5edb163c1f732e5f8c9e1abb60cdc36405697db5b2",
    openvino: false,
};
/// The face geometry pipeline's canonical face and Procrustes weights.
pub(crate) const GEOMETRY: ModelFile = ModelFile {
    name: "face_geometry.json",
    sha256: "cb369011df1bc9d7fca524f1f34b739216a63d048936a11c14c7eff2d257aada",
    openvino: false,
};

/// The repository's models/ folder (the default when `KAMEN_MODELS_DIR` is unset).
pub(crate) fn default_models_dir() -> PathBuf {
    std::env::var_os("KAMEN_MODELS_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models"))
}

/// The file's bytes, after checking their sha256.
pub(crate) fn read_model(dir: &Path, model: &ModelFile) -> Result<Vec<u8>, MeshError> {
    let path = dir.join(model.name);
    let bytes = std::fs::read(&path).map_err(|e| MeshError::Model {
        path: path.clone(),
        reason: format!("{e} (set KAMEN_MODELS_DIR to the folder holding the models, or restore models/ from git)"),
    })?;
    let digest: String = Sha256::digest(&bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    if digest != model.sha256 {
        return Err(MeshError::Model {
            path,
            reason: format!(
                "sha256 is {digest}, expected {} (restore the file from git or rerun models/convert.sh)",
                model.sha256
            ),
        });
    }
    Ok(bytes)
}

/// Where ONNX Runtime comes from for `provider`: the OpenVINO build
/// (`KAMEN_ORT_OPENVINO_DYLIB`) or the CPU build (`ORT_DYLIB_PATH`), both set by
/// scripts/env.sh and fetched by scripts/setup.sh into the repository's .deps/.
fn runtime_library(provider: ExecutionProvider) -> PathBuf {
    let (var, default) = match provider {
        ExecutionProvider::OpenVino => (
            "KAMEN_ORT_OPENVINO_DYLIB",
            "onnxruntime-openvino/libonnxruntime.so.1.24.1",
        ),
        ExecutionProvider::Cpu => ("ORT_DYLIB_PATH", "onnxruntime/libonnxruntime.so.1.31.1"),
    };
    match std::env::var_os(var) {
        Some(path) if !path.is_empty() => PathBuf::from(path),
        _ => Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../.deps")
            .join(default),
    }
}

/// The process's ONNX Runtime environment (ort allows one per process, so the first
/// `FaceMesh` decides which library is loaded; the OpenVINO build also runs the CPU provider).
pub(crate) fn environment(provider: ExecutionProvider) -> Result<&'static Environment, MeshError> {
    static ENV: OnceLock<Result<(Environment, ExecutionProvider), String>> = OnceLock::new();
    let (env, loaded) = ENV
        .get_or_init(|| {
            let path = runtime_library(provider);
            if !path.is_file() {
                return Err(format!(
                    "onnxruntime library not found at {}: run scripts/setup.sh",
                    path.display()
                ));
            }
            let env = ort::init_from(&path)
                .map_err(|e| format!("cannot load onnxruntime from {}: {e}", path.display()))?
                .with_name("kamen-mesh")
                .with_telemetry(false)
                .build()
                .map_err(|e| format!("cannot start onnxruntime: {e}"))?;
            Ok((env, provider))
        })
        .as_ref()
        .map_err(|e| MeshError::Runtime(e.clone()))?;
    if provider == ExecutionProvider::OpenVino && *loaded == ExecutionProvider::Cpu {
        return Err(MeshError::Runtime(
            "this process already loaded the CPU-only onnxruntime; OpenVINO needs its own build \
             (create the first FaceMesh with OpenVINO, or use ExecutionProvider::Cpu)"
                .into(),
        ));
    }
    Ok(env)
}

/// How sessions run.
#[derive(Debug, Clone, Copy)]
pub(crate) struct SessionOptions {
    pub provider: ExecutionProvider,
    pub intra_threads: usize,
    pub spinning: bool,
}

/// A session for `model`'s `bytes`, with all graph optimizations.
fn session(bytes: &[u8], options: SessionOptions, model: &ModelFile) -> Result<Session, MeshError> {
    let fail = |e: String| MeshError::Runtime(format!("{}: {e}", model.name));
    let threads = options.intra_threads.max(1);
    let mut builder = Session::builder(environment(options.provider)?)
        .map_err(|e| fail(e.to_string()))?
        .with_optimization_level(GraphOptimizationLevel::All)
        .map_err(|e| fail(e.to_string()))?
        .with_intra_threads(threads)
        .map_err(|e| fail(e.to_string()))?
        .with_intra_op_spinning(options.spinning)
        .map_err(|e| fail(e.to_string()))?;
    if options.provider == ExecutionProvider::OpenVino && model.openvino {
        // FP32 keeps MediaPipe's arithmetic (the CPU plugin would pick bf16 on CPUs with AMX).
        let openvino = OpenVINO::default()
            .with_device_type("CPU")
            .with_precision("FP32")
            .with_num_threads(threads)
            .with_num_streams(1)
            .build()
            .error_on_failure();
        builder = builder.with_execution_providers([openvino]).map_err(|e| {
            fail(format!(
                "OpenVINO execution provider: {e} (run scripts/setup.sh)"
            ))
        })?;
    }
    builder
        .commit_from_memory(bytes)
        .map_err(|e| fail(e.to_string()))
}

/// A model's session and what reading, checking and loading it took.
pub(crate) struct LoadedSession {
    pub session: Session,
    name: &'static str,
    ms: f64,
}

impl LoadedSession {
    pub(crate) fn load(&self) -> ModelLoad {
        ModelLoad {
            name: self.name,
            ms: self.ms,
        }
    }
}

/// Sessions for `files`, one after the other (side by side they took longer on a loaded
/// 2-core machine and peaked 12 MiB higher).
pub(crate) fn sessions<const N: usize>(
    dir: &Path,
    files: [&ModelFile; N],
    options: SessionOptions,
) -> Result<[LoadedSession; N], MeshError> {
    let loaded = files
        .iter()
        .map(|file| {
            let t0 = Instant::now();
            let bytes = read_model(dir, file)?;
            let session = session(&bytes, options, file)?;
            Ok(LoadedSession {
                session,
                name: file.name,
                ms: t0.elapsed().as_secs_f64() * 1000.0,
            })
        })
        .collect::<Result<Vec<_>, MeshError>>()?;
    Ok(loaded
        .try_into()
        .unwrap_or_else(|_| unreachable!("one session per file")))
}

/// A float output of a model run.
pub(crate) fn output<'s>(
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

/// An ONNX Runtime error of running `model`, as a one-line [`MeshError`].
pub(crate) fn run_error(model: &str) -> impl Fn(ort::Error) -> MeshError + '_ {
    move |e| MeshError::Runtime(format!("{model}: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    const ALL: [&ModelFile; 5] = [&DETECTOR, &ATTENTION, &LANDMARKS, &BLENDSHAPES, &GEOMETRY];

    #[test]
    fn readme_lists_the_checked_sha256() {
        let readme = std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/README.md"),
        )
        .expect("models/README.md");
        for model in ALL {
            assert!(
                readme
                    .lines()
                    .any(|l| l.contains(model.name) && l.contains(model.sha256)),
                "models/README.md does not list {} with {}",
                model.name,
                model.sha256
            );
        }
    }

    #[test]
    fn wrong_or_missing_model_files_name_the_file_and_the_fix() {
        let dir = std::env::temp_dir().join(format!("kamen-mesh-models-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let err = read_model(&dir, &DETECTOR).unwrap_err().to_string();
        assert!(
            err.contains(DETECTOR.name) && err.contains("KAMEN_MODELS_DIR"),
            "{err}"
        );
        std::fs::write(dir.join(DETECTOR.name), b"not a model").unwrap();
        let err = read_model(&dir, &DETECTOR).unwrap_err().to_string();
        assert!(
            err.contains("sha256") && err.contains("convert.sh") && !err.contains('\n'),
            "{err}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn committed_models_pass_their_check() {
        for model in ALL {
            read_model(&default_models_dir(), model).unwrap();
        }
    }
}
