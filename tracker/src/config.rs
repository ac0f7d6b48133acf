//! The configuration file (`--config`): face-mesh options, the rig's smoothing and tuning, the
//! calibration length and the VMC mapping; and the calibration profile (`--profile`).

use std::path::{Path, PathBuf};

use kamen_mesh::{MeshConfig, MeshModel};
use kamen_rig::{Profile, RigConfig};
use serde::{Deserialize, Serialize};

use crate::error::TrackerError;
use crate::vmc::VmcOptions;

/// Everything tunable; every field has a default, a file sets only what it changes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackerConfig {
    pub mesh: MeshOptions,
    pub rig: RigConfig,
    /// Frames of neutral face a calibration averages.
    pub calibration_frames: usize,
    pub vmc: VmcOptions,
}

/// The face-mesh options a user may change.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MeshOptions {
    /// The face model: `landmarker` (MediaPipe Face Landmarker: landmarks and 52 learned
    /// blendshapes) or `facemesh` (the legacy FaceMesh: landmarks only). `--model` overrides it.
    pub model: MeshModel,
    /// Directory of the ONNX models; null: the repository's models/.
    pub models_dir: Option<PathBuf>,
    pub max_faces: usize,
    pub min_detection_confidence: f32,
    /// Landmarker: the face presence score a face needs (MediaPipe's `min_face_presence_confidence`).
    pub min_presence_confidence: f32,
    /// Landmarker: how much a fresh detection must overlap a tracked face to be that face;
    /// FaceMesh: the presence score a tracked face needs.
    pub min_tracking_confidence: f32,
    /// onnxruntime intra-op threads (`--threads` overrides it).
    pub threads: usize,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        TrackerConfig {
            mesh: MeshOptions::default(),
            rig: RigConfig::default(),
            calibration_frames: 60,
            vmc: VmcOptions::default(),
        }
    }
}

impl Default for MeshOptions {
    fn default() -> Self {
        let mesh = MeshConfig::default();
        MeshOptions {
            model: mesh.model,
            models_dir: None,
            max_faces: mesh.max_faces,
            min_detection_confidence: mesh.min_detection_confidence,
            min_presence_confidence: mesh.min_presence_confidence,
            min_tracking_confidence: mesh.min_tracking_confidence,
            threads: mesh.intra_threads,
        }
    }
}

impl MeshOptions {
    pub fn mesh_config(
        &self,
        static_image_mode: bool,
        threads: Option<u16>,
        model: Option<MeshModel>,
    ) -> MeshConfig {
        let defaults = MeshConfig::default();
        MeshConfig {
            model: model.unwrap_or(self.model),
            models_dir: self
                .models_dir
                .clone()
                .unwrap_or(defaults.models_dir.clone()),
            static_image_mode,
            max_faces: self.max_faces,
            min_detection_confidence: self.min_detection_confidence,
            min_presence_confidence: self.min_presence_confidence,
            min_tracking_confidence: self.min_tracking_confidence,
            intra_threads: threads.map_or(self.threads, usize::from),
            ..defaults
        }
    }
}

impl TrackerConfig {
    /// Reads `path`, or the defaults without one.
    pub fn load(path: Option<&Path>) -> Result<Self, TrackerError> {
        let Some(path) = path else {
            return Ok(TrackerConfig::default());
        };
        let bad = |reason: String| TrackerError::Config {
            path: path.to_path_buf(),
            reason,
        };
        let text = read(path).map_err(bad)?;
        let config: TrackerConfig = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
        config.check().map_err(bad)?;
        Ok(config)
    }

    /// The configuration as a complete JSON document (what `--print-config` shows).
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("the configuration serializes")
    }

    fn check(&self) -> Result<(), String> {
        let m = &self.mesh;
        if m.max_faces == 0 {
            return Err("mesh.max_faces must be at least 1".into());
        }
        if m.threads == 0 {
            return Err("mesh.threads must be at least 1".into());
        }
        for (name, value) in [
            ("mesh.min_detection_confidence", m.min_detection_confidence),
            ("mesh.min_presence_confidence", m.min_presence_confidence),
            ("mesh.min_tracking_confidence", m.min_tracking_confidence),
        ] {
            if !(0.0..=1.0).contains(&value) {
                return Err(format!("{name} must be within 0..1, not {value}"));
            }
        }
        self.rig.validate()?;
        if self.calibration_frames == 0 {
            return Err("calibration_frames must be at least 1".into());
        }
        if !(0.0..=1.0).contains(&self.vmc.neck_share) {
            return Err(format!(
                "vmc.neck_share must be within 0..1, not {}",
                self.vmc.neck_share
            ));
        }
        Ok(())
    }
}

fn read(path: &Path) -> Result<String, String> {
    std::fs::read_to_string(path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => "no such file".to_string(),
        _ => e.to_string(),
    })
}

/// Where the calibration profile lives by default: `<config dir>/kamen/profile.json`.
pub fn default_profile_path() -> Option<PathBuf> {
    dirs::config_dir().map(|dir| dir.join("kamen").join("profile.json"))
}

/// Loads a profile; `Ok(None)` when the file does not exist.
pub fn load_profile(path: &Path) -> Result<Option<Profile>, TrackerError> {
    let bad = |reason: String| TrackerError::Profile {
        path: path.to_path_buf(),
        reason,
    };
    match std::fs::read_to_string(path) {
        Ok(text) => Profile::from_json(&text)
            .map(Some)
            .map_err(|e| bad(format!("not a kamen calibration profile: {e}"))),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(bad(e.to_string())),
    }
}

/// Saves a profile (directories created; written to a temporary file, then renamed, so a
/// crash never leaves half a profile).
pub fn save_profile(path: &Path, profile: &Profile) -> Result<(), TrackerError> {
    let bad = |reason: String| TrackerError::Profile {
        path: path.to_path_buf(),
        reason,
    };
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| bad(e.to_string()))?;
    }
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, profile.to_json() + "\n")
        .and_then(|()| std::fs::rename(&tmp, path))
        .map_err(|e| bad(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn example_path() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/tracker.example.json")
    }

    /// Every key path of a JSON document.
    fn key_paths(value: &serde_json::Value, prefix: &str, out: &mut Vec<String>) {
        if let serde_json::Value::Object(map) = value {
            for (key, child) in map {
                let path = format!("{prefix}.{key}");
                key_paths(child, &path, out);
                out.push(path);
            }
        }
    }

    #[test]
    fn the_shipped_example_names_every_option() {
        // It parses, and it shows every option there is (the values may trail the defaults'
        // tuning; regenerate with `kamen-tracker --print-config > configs/tracker.example.json`).
        let example = TrackerConfig::load(Some(&example_path())).unwrap();
        let paths = |config: &TrackerConfig| {
            let mut out = Vec::new();
            key_paths(&serde_json::to_value(config).unwrap(), "", &mut out);
            out.sort();
            out
        };
        let text = std::fs::read_to_string(example_path()).unwrap();
        let mut in_file = Vec::new();
        key_paths(&serde_json::from_str(&text).unwrap(), "", &mut in_file);
        in_file.sort();
        assert_eq!(in_file, paths(&TrackerConfig::default()));
        assert_eq!(paths(&example), in_file);
    }

    #[test]
    fn a_partial_file_changes_only_what_it_names() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.json");
        std::fs::write(
            &path,
            r#"{"calibration_frames": 30, "mesh": {"max_faces": 2}}"#,
        )
        .unwrap();
        let config = TrackerConfig::load(Some(&path)).unwrap();
        assert_eq!(config.calibration_frames, 30);
        assert_eq!(config.mesh.max_faces, 2);
        assert_eq!(config.rig, RigConfig::default());
    }

    #[test]
    fn bad_files_say_what_is_wrong() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.json");
        for (text, expected) in [
            (r#"{"smothing": {}}"#, "unknown field `smothing`"),
            (r#"{"mesh": {"max_faces": 0}}"#, "max_faces"),
            (
                r#"{"mesh": {"min_detection_confidence": 2}}"#,
                "within 0..1",
            ),
            ("{", "EOF"),
        ] {
            std::fs::write(&path, text).unwrap();
            let err = TrackerConfig::load(Some(&path)).unwrap_err().to_string();
            assert!(
                err.starts_with("config ") && err.contains(expected),
                "{text}: {err}"
            );
        }
        let err = TrackerConfig::load(Some(&dir.path().join("none.json")))
            .unwrap_err()
            .to_string();
        assert!(err.contains("no such file"), "{err}");
    }

    #[test]
    fn profiles_are_saved_and_loaded() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("deep/er/profile.json");
        assert!(load_profile(&path).unwrap().is_none());
        let profile = Profile::default();
        save_profile(&path, &profile).unwrap();
        assert_eq!(load_profile(&path).unwrap(), Some(profile));
        std::fs::write(&path, "[1, 2]").unwrap();
        let err = load_profile(&path).unwrap_err().to_string();
        assert!(err.contains("not a kamen calibration profile"), "{err}");
    }
}
