//! What both parity tests share: the MediaPipe reference files of bench/mediapipe_reference.py,
//! the check that both sides saw the same pixels, and the no-face images.
#![allow(dead_code)]

use std::path::PathBuf;

use kamen_mesh::ImageView;
use kamen_testdata::{Rgb, decode_video, grid_clips, media_dir, photo_path, workspace_root};
use serde::de::DeserializeOwned;
use sha2::{Digest, Sha256};

/// `.deps/reference/NAME`, parsed; a missing file says how to make it.
pub fn reference<T: DeserializeOwned>(name: &str) -> T {
    let dir = std::env::var_os("KAMEN_DEPS")
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace_root().join(".deps"))
        .join("reference");
    let path = dir.join(name);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| {
        panic!(
            "{}: {e}. Make the MediaPipe reference first: scripts/setup.sh --test && \
             source scripts/env.sh && $KAMEN_MEDIAPIPE_PYTHON bench/mediapipe_reference.py \
             (scripts/test.sh does both)",
            path.display()
        )
    });
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

pub fn sha256_hex(data: &[u8]) -> String {
    Sha256::digest(data)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Panics unless `image` is the one the reference was made from.
pub fn check_pixels(name: &str, rgb_sha256: &str, width: u32, height: u32, image: &Rgb) {
    assert_eq!(
        sha256_hex(&image.data),
        rgb_sha256,
        "{name}: decoded pixels differ from the reference's (ffmpeg changed? rerun bench/mediapipe_reference.py --force)"
    );
    assert_eq!((image.width, image.height), (width, height), "{name}");
}

pub fn view(image: &Rgb) -> ImageView<'_> {
    ImageView {
        width: image.width,
        height: image.height,
        data: &image.data,
    }
}

/// Image-plane distance of each landmark pair, in pixels.
pub fn landmark_errors(got: &[[f32; 3]], want: &[[f64; 3]]) -> Vec<f64> {
    got.iter()
        .zip(want)
        .map(|(g, w)| ((g[0] as f64 - w[0]).powi(2) + (g[1] as f64 - w[1]).powi(2)).sqrt())
        .collect()
}

/// A test photo (`astronaut.png`, `grace_hopper.jpg`), decoded as the reference decoded it.
pub fn photo(name: &str) -> Rgb {
    decode_video(&photo_path(name)).remove(0)
}

/// Every `step`-th frame of each GRID clip, named `clip#i`, in the reference's order.
pub fn grid_static_frames(step: usize) -> Vec<(String, Rgb)> {
    grid_clips()
        .into_iter()
        .flat_map(|clip| {
            decode_video(&clip.path)
                .into_iter()
                .enumerate()
                .step_by(step)
                .map(move |(i, frame)| (format!("{}#{i}", clip.name), frame))
        })
        .collect()
}

/// The generated scene of bench/mediapipe_reference.py, byte for byte.
fn generated_scene(width: usize, height: usize) -> Rgb {
    let mut data = Vec::with_capacity(width * height * 3);
    for y in 0..height {
        for x in 0..width {
            let (r, g, b) = (
                (x * 255) / (width - 1),
                (y * 255) / (height - 1),
                ((x / 20 + y / 20) % 2) * 160 + (x * 7 + y * 13) % 64,
            );
            let (dx, dy) = (
                x as i64 - (width / 3) as i64,
                y as i64 - (height / 2) as i64,
            );
            let disc = dx * dx + dy * dy < ((height / 5) as i64).pow(2);
            data.extend(if disc {
                [230, 200, 40]
            } else {
                [r as u8, g as u8, b as u8]
            });
        }
    }
    Rgb {
        width: width as u32,
        height: height as u32,
        data,
    }
}

fn region(image: &Rgb, [x, y, w, h]: [usize; 4]) -> Rgb {
    let stride = image.width as usize * 3;
    let data = (y..y + h)
        .flat_map(|row| image.data[row * stride + x * 3..row * stride + (x + w) * 3].to_vec())
        .collect();
    Rgb {
        width: w as u32,
        height: h as u32,
        data,
    }
}

/// A no-face image of the reference: the generated scene, or a box of a photo or a GRID
/// clip's first frame.
pub fn no_face_image(
    name: &str,
    source: Option<&str>,
    r#box: Option<[usize; 4]>,
    width: u32,
    height: u32,
) -> Rgb {
    let source = source.unwrap_or_else(|| panic!("{name}: no-face entries name their source"));
    match (source, r#box) {
        ("generated", _) => generated_scene(width as usize, height as usize),
        (file, Some(b)) if file.ends_with(".mpg") => region(
            &decode_video(&media_dir().join("video/grid").join(file))[0],
            b,
        ),
        (file, Some(b)) => region(&decode_video(&photo_path(file))[0], b),
        (file, None) => panic!("{name}: no box for {file}"),
    }
}
