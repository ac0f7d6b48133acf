//! `kamenPose()` in the page: the whole drawn state of every avatar — each node's local
//! rotation (springs and constraints included), each mesh's morph weights, the placement — with
//! the camera and the lights, so a test can draw the same frame with another renderer
//! (three-vrm, for the rendering parity tests). Off until first asked for; then written every
//! frame.

use std::cell::RefCell;

use wasm_bindgen::prelude::*;

thread_local! {
    static SNAPSHOT: RefCell<Option<String>> = const { RefCell::new(None) };
}

/// Whether a test asked for snapshots.
pub fn enabled() -> bool {
    SNAPSHOT.with(|s| s.borrow().is_some())
}

/// Keeps the newest frame's state (JSON).
pub fn record(state: String) {
    SNAPSHOT.with(|s| *s.borrow_mut() = Some(state));
}

/// Starts snapshots (the first call returns `"null"`) and returns the newest one.
#[wasm_bindgen(js_name = kamenPose)]
pub fn take() -> String {
    SNAPSHOT.with(|s| {
        s.borrow_mut()
            .get_or_insert_with(|| "null".to_string())
            .clone()
    })
}
