//! A glTF document's one buffer, built in code for the test files: each `push` appends a buffer
//! view, aligned to 4 bytes as accessors need.

use base64::Engine as _;
use serde_json::{Value, json};

pub fn f32_bytes(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

#[derive(Default)]
pub struct GltfBuffer {
    bytes: Vec<u8>,
    views: Vec<Value>,
}

impl GltfBuffer {
    /// Appends `data` as a new buffer view and returns the view's index.
    pub fn push(&mut self, data: Vec<u8>) -> usize {
        while !self.bytes.len().is_multiple_of(4) {
            self.bytes.push(0);
        }
        self.views
            .push(json!({"buffer": 0, "byteOffset": self.bytes.len(), "byteLength": data.len()}));
        self.bytes.extend(data);
        self.views.len() - 1
    }

    /// The document's `buffers` (the bytes as one data URI) and `bufferViews`.
    pub fn into_json(self) -> (Value, Value) {
        let uri = format!(
            "data:application/octet-stream;base64,{}",
            base64::engine::general_purpose::STANDARD.encode(&self.bytes)
        );
        (
            json!([{"byteLength": self.bytes.len(), "uri": uri}]),
            Value::Array(self.views),
        )
    }
}
