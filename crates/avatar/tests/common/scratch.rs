//! Files a test writes for Node's reference scripts, under the system's temporary directory,
//! each removed (with its directory, once empty) when dropped.

use std::ops::Deref;
use std::path::{Path, PathBuf};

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
