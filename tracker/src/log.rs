//! Messages for the user, on standard error (standard output may carry the JSONL stream).

/// A state change or a figure worth knowing.
pub fn info(message: &str) {
    eprintln!("kamen-tracker: {message}");
}

/// Something went wrong but the tracker carries on.
pub fn warn(message: &str) {
    eprintln!("kamen-tracker: warning: {message}");
}

/// The fatal error the tracker exits with.
pub fn error(message: &str) {
    eprintln!("kamen-tracker: error: {message}");
}
