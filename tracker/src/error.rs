//! Every way the tracker can fail, each as one line a user can act on.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum TrackerError {
    #[error("{0} (see --help)")]
    Usage(String),
    #[error("camera {index} could not be opened: no such device ({device} does not exist)")]
    NoSuchCamera { index: u32, device: String },
    #[error(
        "camera {index} could not be opened: {device} exists but cannot be read (in use by \
         another program, or no permission)"
    )]
    CameraUnavailable { index: u32, device: String },
    #[error("{0}")]
    LiveUnavailable(String),
    #[error("{}: no such file", .0.display())]
    MissingFile(PathBuf),
    #[error("{}: not a video or image OpenCV can read (unknown format or corrupt file)", .0.display())]
    Unreadable(PathBuf),
    #[error("{}: corrupt video: no frame could be decoded", .0.display())]
    NoFrames(PathBuf),
    #[error(
        "{}: corrupt or truncated video: decoding stopped after {decoded} of {expected} frames",
        path.display()
    )]
    CorruptVideo {
        path: PathBuf,
        decoded: u64,
        expected: u64,
    },
    #[error("config {}: {reason}", path.display())]
    Config { path: PathBuf, reason: String },
    #[error("profile {}: {reason}", path.display())]
    Profile { path: PathBuf, reason: String },
    #[error("recording {}:{line}: {reason}", path.display())]
    Recording {
        path: PathBuf,
        line: usize,
        reason: String,
    },
    #[error("relay {url} is not reachable: {reason}")]
    RelayUnreachable { url: String, reason: String },
    #[error("relay {url} refused the tracker: {reason}")]
    RelayRefused { url: String, reason: String },
    #[error("relay {url}: connection lost ({reason}) and --no-retry is set")]
    RelayLost { url: String, reason: String },
    #[error("face mesh: {0}")]
    Mesh(String),
    #[error("{what}: {reason}")]
    Output { what: String, reason: String },
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
}

impl TrackerError {
    /// The process exit code: 2 for a bad command line (as clap does), 1 otherwise.
    pub fn exit_code(&self) -> u8 {
        match self {
            TrackerError::Usage(_) => 2,
            _ => 1,
        }
    }
}
