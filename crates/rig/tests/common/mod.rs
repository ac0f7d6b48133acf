//! Landmarks of real faces for kamen-rig's tests: the face mesh on the shared media.
#![allow(dead_code)]

use kamen_mesh::{BLENDSHAPE_NAMES, FaceMesh, ImageView, MeshConfig, MeshModel};
use kamen_rig::FaceInput;
use kamen_rig::learned::{Scores, from_named};
use kamen_testdata::Rgb;

pub type Landmarks = Vec<[f32; 3]>;

/// What the face model saw: landmarks, and the Face Landmarker's 52 scores.
#[derive(Debug, Clone)]
pub struct Seen {
    pub landmarks: Landmarks,
    pub shapes: Option<Scores>,
    /// The Face Landmarker's facial transformation matrix (row-major).
    pub transform: Option<[[f32; 4]; 4]>,
}

impl Seen {
    pub fn input(&self) -> FaceInput<'_> {
        FaceInput {
            landmarks: &self.landmarks,
            shapes: self.shapes.as_ref(),
        }
    }
}

/// The MediaPipe venv's Python (scripts/setup.sh --test creates it; it has OpenCV too).
pub fn mediapipe_python() -> String {
    std::env::var("KAMEN_MEDIAPIPE_PYTHON").unwrap_or_else(|_| {
        format!(
            "{}/.deps/venv-mediapipe/bin/python",
            kamen_testdata::workspace_root().display()
        )
    })
}

/// Every frame of a video in video (tracking) mode, with `model`: what the tracker sees.
pub fn video_faces(frames: &[Rgb], model: MeshModel) -> Vec<Option<Seen>> {
    faces(frames, model, false)
}

/// One image in static mode, with the Face Landmarker.
pub fn image_face(image: &Rgb) -> Option<Seen> {
    faces(std::slice::from_ref(image), MeshModel::Landmarker, true)
        .pop()
        .flatten()
}

fn faces(frames: &[Rgb], model: MeshModel, static_image_mode: bool) -> Vec<Option<Seen>> {
    let config = MeshConfig {
        model,
        static_image_mode,
        ..MeshConfig::default()
    };
    let mut mesh = FaceMesh::new(&config).unwrap_or_else(|e| panic!("kamen-mesh: {e}"));
    frames
        .iter()
        .map(|f| {
            let image = ImageView {
                width: f.width,
                height: f.height,
                data: &f.data,
            };
            let face = mesh
                .process(image)
                .unwrap_or_else(|e| panic!("kamen-mesh: {e}"))
                .into_iter()
                .next()?;
            let shapes = face
                .blendshapes
                .map(|b| from_named(&BLENDSHAPE_NAMES, &b, face.tongue_out));
            Some(Seen {
                landmarks: face.landmarks,
                shapes,
                transform: face.transformation_matrix,
            })
        })
        .collect()
}

/// The legacy FaceMesh's landmarks of each frame.
fn run_mesh(frames: &[Rgb], static_mode: bool) -> Vec<Option<Landmarks>> {
    faces(frames, MeshModel::FaceMesh, static_mode)
        .into_iter()
        .map(|seen| seen.map(|s| s.landmarks))
        .collect()
}

/// Every frame of a video in video (tracking) mode, FaceMesh's landmarks.
pub fn video_landmarks(frames: &[Rgb]) -> Vec<Option<Landmarks>> {
    run_mesh(frames, false)
}

/// One image in static mode, FaceMesh's landmarks.
pub fn image_landmarks(image: &Rgb) -> Option<Landmarks> {
    run_mesh(std::slice::from_ref(image), true).pop().flatten()
}

/// `image` rotated by `degrees` counter-clockwise (as displayed) about its centre, same size,
/// bilinear, borders replicated — what `cv2.warpAffine(getRotationMatrix2D(...))` does.
pub fn rotate(image: &Rgb, degrees: f64) -> Rgb {
    let (w, h) = (image.width as usize, image.height as usize);
    let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
    let (s, c) = degrees.to_radians().sin_cos();
    let pixel = |x: usize, y: usize, k: usize| image.data[(y * w + x) * 3 + k] as f64;
    let mut data = vec![0u8; w * h * 3];
    for y in 0..h {
        for x in 0..w {
            let (dx, dy) = (x as f64 - cx, y as f64 - cy);
            let sx = (cx + c * dx - s * dy).clamp(0.0, (w - 1) as f64);
            let sy = (cy + s * dx + c * dy).clamp(0.0, (h - 1) as f64);
            let (x0, y0) = (sx.floor() as usize, sy.floor() as usize);
            let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
            let (fx, fy) = (sx - x0 as f64, sy - y0 as f64);
            for k in 0..3 {
                let top = pixel(x0, y0, k) * (1.0 - fx) + pixel(x1, y0, k) * fx;
                let bottom = pixel(x0, y1, k) * (1.0 - fx) + pixel(x1, y1, k) * fx;
                data[(y * w + x) * 3 + k] = (top * (1.0 - fy) + bottom * fy).round() as u8;
            }
        }
    }
    Rgb {
        width: image.width,
        height: image.height,
        data,
    }
}

/// `image` mirrored left–right.
pub fn mirror(image: &Rgb) -> Rgb {
    let w = image.width as usize;
    let mut data = image.data.clone();
    for (row, src) in data
        .chunks_exact_mut(w * 3)
        .zip(image.data.chunks_exact(w * 3))
    {
        for x in 0..w {
            row[x * 3..x * 3 + 3].copy_from_slice(&src[(w - 1 - x) * 3..(w - x) * 3]);
        }
    }
    Rgb {
        width: image.width,
        height: image.height,
        data,
    }
}

/// Capture time of frame `i` of a 25 fps clip, µs.
pub fn frame_time(i: usize) -> u64 {
    i as u64 * 40_000
}

/// `(true positives, false positives, false negatives)` of frames predicted as in `truth`.
pub fn counts(predicted: &[bool], truth: &[usize]) -> (usize, usize, usize) {
    let tp = predicted
        .iter()
        .enumerate()
        .filter(|(i, p)| **p && truth.contains(i))
        .count();
    let fp = predicted.iter().filter(|p| **p).count() - tp;
    (tp, fp, truth.len() - tp)
}

pub fn f1((tp, fp, fn_): (usize, usize, usize)) -> f64 {
    if tp + fp + fn_ == 0 {
        1.0
    } else {
        2.0 * tp as f64 / (2 * tp + fp + fn_) as f64
    }
}

/// Probability that a random positive frame scores above a random negative one (ties count ½).
pub fn auc(score: &[f32], positive: &[usize], negative: &[usize]) -> f64 {
    let mut total = 0.0;
    for &p in positive {
        for &n in negative {
            total += match score[p].partial_cmp(&score[n]) {
                Some(std::cmp::Ordering::Greater) => 1.0,
                Some(std::cmp::Ordering::Equal) => 0.5,
                _ => 0.0,
            };
        }
    }
    total / (positive.len() * negative.len()) as f64
}
