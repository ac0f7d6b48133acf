//! Running a reference script of tests/vrm (three-vrm in Node) on a model: its input and output
//! files under the system's temporary directory, each removed (with its directory, once empty)
//! when dropped.

use std::ops::Deref;
use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

/// Runs `node tests/vrm/{script} MODEL INPUT OUTPUT` with `input` written to INPUT, and returns
/// the JSON it writes to OUTPUT. `prefix` names this test's temporary directory.
pub fn run_reference(script: &str, model: &Path, input: &Value, prefix: &str) -> Value {
    let root = kamen_testdata::workspace_root();
    assert!(
        root.join("tests/node_modules/@pixiv/three-vrm").exists(),
        "tests/node_modules lacks @pixiv/three-vrm: run `scripts/setup.sh --test` (or `cd tests && npm ci`)"
    );
    let name = model.file_name().unwrap().to_string_lossy().to_string();
    let input_file = ScratchFile::new(prefix, &format!("{name}.{script}.in.json"));
    let out = ScratchFile::new(prefix, &format!("{name}.{script}.out.json"));
    std::fs::write(&input_file, input.to_string()).unwrap();
    let status = Command::new("node")
        .arg(root.join("tests/vrm").join(script))
        .args([model.as_os_str(), input_file.as_os_str(), out.as_os_str()])
        .current_dir(root.join("tests"))
        .status()
        .expect("running node (Node.js runs three-vrm, the reference)");
    assert!(
        status.success(),
        "tests/vrm/{script} failed on {}",
        model.display()
    );
    serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap()
}

pub struct ScratchFile(PathBuf);

impl ScratchFile {
    /// `name` in this process's `kamen-{prefix}-{pid}` directory.
    pub fn new(prefix: &str, name: &str) -> ScratchFile {
        let dir = std::env::temp_dir().join(format!("kamen-{prefix}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temporary directory");
        ScratchFile(dir.join(name))
    }
}

impl Deref for ScratchFile {
    type Target = Path;

    fn deref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<Path> for ScratchFile {
    fn as_ref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<std::ffi::OsStr> for ScratchFile {
    fn as_ref(&self) -> &std::ffi::OsStr {
        self.0.as_os_str()
    }
}

impl Drop for ScratchFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
        if let Some(dir) = self.0.parent() {
            // Fails, harmlessly, while another test's file is still there.
            let _ = std::fs::remove_dir(dir);
        }
    }
}
