//! Regenerates `src/reference_face.json`: the face mesh on the public-domain portrait
//! `grace_hopper.jpg` and its mirror image, averaged into a symmetric metric reference face
//! (see `kamen_rig::reference`).
//!
//! `cargo run --release -p kamen-rig --example derive_reference`

#[path = "../tests/common/mod.rs"]
mod common;

use kamen_rig::reference;
use kamen_testdata::{load_rgb, photo_path};

const ABOUT: &str = "Mean of the face mesh's landmarks on the public-domain portrait grace_hopper.jpg \
(matplotlib's sample data; US Navy photograph) and on its mirror image; head axes (+X the face's \
left, +Y up, +Z towards the camera), metres (interpupillary distance 63 mm). Regenerate: cargo run \
--release -p kamen-rig --example derive_reference";

fn main() {
    let photo = load_rgb(&photo_path("grace_hopper.jpg"));
    let faces: Vec<_> = [photo.clone(), common::mirror(&photo)]
        .iter()
        .map(|image| {
            let landmarks = common::image_landmarks(image).expect("a face in grace_hopper.jpg");
            (landmarks, image.width, image.height)
        })
        .collect();
    let face = reference::derive(&faces, ABOUT);
    let points: Vec<String> = face
        .landmarks
        .iter()
        .map(|p| format!("  [{:.5}, {:.5}, {:.5}]", p[0], p[1], p[2]))
        .collect();
    let json = format!(
        "{{\n \"about\": {},\n \"landmarks\": [\n{}\n ]\n}}\n",
        serde_json::to_string(&face.about).expect("string"),
        points.join(",\n")
    );
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/src/reference_face.json");
    std::fs::write(path, json).unwrap_or_else(|e| panic!("{path}: {e}"));
    println!("wrote {path}");
}
