//! Requests that cross threads: stop (Ctrl-C, `q` in the preview, a fatal relay error) and
//! calibrate (`c` in the preview).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

#[derive(Debug, Default)]
pub struct Control {
    stop: Arc<AtomicBool>,
    calibrate: AtomicBool,
}

impl Control {
    pub fn stop(&self) {
        self.stop.store(true, Ordering::Relaxed);
    }

    pub fn stopped(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    /// The flag itself, for loops that only need to watch it.
    pub fn stop_flag(&self) -> Arc<AtomicBool> {
        Arc::clone(&self.stop)
    }

    pub fn request_calibration(&self) {
        self.calibrate.store(true, Ordering::Relaxed);
    }

    /// Whether a calibration was asked for since the last call.
    pub fn take_calibration_request(&self) -> bool {
        self.calibrate.swap(false, Ordering::Relaxed)
    }
}
