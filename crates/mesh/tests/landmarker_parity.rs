//! kamen-mesh's Face Landmarker pipeline ([`MeshModel::Landmarker`], the default) against
//! MediaPipe itself, on real faces.
//!
//! The reference (`.deps/reference/face_landmarker.json`) comes from
//! bench/mediapipe_reference.py, which runs mediapipe 0.10.21's Tasks `FaceLandmarker`
//! (face_landmarker.task, one face, blendshapes and transformation matrices on) on the same
//! decoded pixels: the photos and every 15th GRID frame in IMAGE mode, every frame of the six
//! GRID clips in VIDEO mode with timestamps from the clip's frame rate, and images without a
//! face. Floors on every frame: landmarks (image plane) mean <= 0.1 px and max <= 1 px; each
//! of the 52 blendshape scores within 0.05 and their mean difference <= 0.01; the matrix's
//! rotation within 0.5°; the same face / no-face decision. Each set prints its figures (means
//! and the worst frame of each) as a JSON line.

mod common;

use std::sync::OnceLock;

use common::{check_pixels, landmark_errors, view};
use kamen_mesh::{
    BLENDSHAPE_NAMES, FaceMesh, Matrix4, MeshConfig, MeshModel, NUM_BLENDSHAPES, NUM_LANDMARKS,
};
use kamen_testdata::{Rgb, decode_video, grid_clips};
use serde::Deserialize;

const LANDMARK_MEAN_FLOOR_PX: f64 = 0.1;
const LANDMARK_MAX_FLOOR_PX: f64 = 1.0;
const BLENDSHAPE_FLOOR: f64 = 0.05;
const BLENDSHAPE_MEAN_FLOOR: f64 = 0.01;
const ROTATION_FLOOR_DEGREES: f64 = 0.5;

#[derive(Deserialize)]
struct Reference {
    grid_static_step: usize,
    photos: Vec<Entry>,
    grid_static: Vec<Entry>,
    grid_video: std::collections::BTreeMap<String, Vec<Entry>>,
    no_face: Vec<Entry>,
}

#[derive(Deserialize)]
struct Entry {
    name: String,
    width: u32,
    height: u32,
    rgb_sha256: String,
    faces: Vec<RefFace>,
    #[serde(default)]
    timestamp_ms: Option<i64>,
    #[serde(default)]
    source: Option<String>,
    #[serde(default)]
    r#box: Option<[usize; 4]>,
}

#[derive(Deserialize)]
struct RefFace {
    landmarks: Vec<[f64; 3]>,
    blendshapes: Vec<f64>,
    blendshape_names: Vec<String>,
    matrix: Option<[[f64; 4]; 4]>,
}

fn reference() -> &'static Reference {
    static REF: OnceLock<Reference> = OnceLock::new();
    REF.get_or_init(|| common::reference("face_landmarker.json"))
}

fn landmarker(static_image_mode: bool) -> FaceMesh {
    let mesh = FaceMesh::new(&MeshConfig {
        static_image_mode,
        ..MeshConfig::default()
    })
    .expect("the Face Landmarker loads");
    assert_eq!(mesh.model(), MeshModel::Landmarker, "the default pipeline");
    mesh
}

/// The angle in degrees between the rotations of two similarity transforms.
fn rotation_difference_degrees(a: &Matrix4, b: &[[f64; 4]; 4]) -> f64 {
    // Each rotation is the 3x3 part over its scale (a column's norm).
    let scale =
        |m: &dyn Fn(usize, usize) -> f64| (0..3).map(|r| m(r, 0).powi(2)).sum::<f64>().sqrt();
    let ga = |r: usize, c: usize| a[r][c] as f64;
    let gb = |r: usize, c: usize| b[r][c];
    let (sa, sb) = (scale(&ga), scale(&gb));
    // The relative rotation Ra^T Rb; its angle from both its trace and its skew part (atan2
    // stays accurate near zero, where acos of the trace alone does not).
    let rel = |r: usize, c: usize| (0..3).map(|k| ga(k, r) / sa * gb(k, c) / sb).sum::<f64>();
    let cos = (rel(0, 0) + rel(1, 1) + rel(2, 2) - 1.0) / 2.0;
    let sin = ((rel(2, 1) - rel(1, 2)).powi(2)
        + (rel(0, 2) - rel(2, 0)).powi(2)
        + (rel(1, 0) - rel(0, 1)).powi(2))
    .sqrt()
        / 2.0;
    sin.atan2(cos).to_degrees()
}

/// The worst value of a figure over frames, and where.
#[derive(Default)]
struct Worst {
    value: f64,
    frame: String,
}

impl Worst {
    fn see(&mut self, value: f64, frame: &str) {
        if value > self.value || self.frame.is_empty() {
            *self = Worst {
                value,
                frame: frame.to_string(),
            };
        }
    }

    fn json(&self, name: &str) -> String {
        format!(
            "\"{name}\":{:.5},\"{name}_frame\":\"{}\"",
            self.value, self.frame
        )
    }
}

/// Error statistics of one set of frames.
#[derive(Default)]
struct Stats {
    frames: usize,
    with_face: usize,
    landmark_mean_sum: f64,
    landmark_frame_mean: Worst,
    landmark_max: Worst,
    blendshape_mean_sum: f64,
    blendshape_frame_mean: Worst,
    blendshape_max: Worst,
    depth_max: Worst,
    rotation_sum: f64,
    rotation: Worst,
    translation_cm: Worst,
    failures: Vec<String>,
}

impl Stats {
    fn compare(&mut self, entry: &Entry, image: &Rgb, mesh: &mut FaceMesh) {
        check_pixels(
            &entry.name,
            &entry.rgb_sha256,
            entry.width,
            entry.height,
            image,
        );
        let faces = match entry.timestamp_ms {
            Some(ms) => mesh.process_at(view(image), ms * 1000),
            None => mesh.process(view(image)),
        }
        .unwrap_or_else(|e| panic!("{}: {e}", entry.name));
        self.frames += 1;
        if faces.len() != entry.faces.len() {
            self.failures.push(format!(
                "{}: {} face(s), MediaPipe finds {}",
                entry.name,
                faces.len(),
                entry.faces.len()
            ));
            return;
        }
        let name = entry.name.as_str();
        for (face, want) in faces.iter().zip(&entry.faces) {
            self.with_face += 1;
            assert_eq!(face.landmarks.len(), NUM_LANDMARKS);
            assert_eq!(want.landmarks.len(), NUM_LANDMARKS, "{name}");
            let errors = landmark_errors(&face.landmarks, &want.landmarks);
            let mean = errors.iter().sum::<f64>() / errors.len() as f64;
            let max = errors.iter().cloned().fold(0.0, f64::max);
            self.landmark_mean_sum += mean;
            self.landmark_frame_mean.see(mean, name);
            self.landmark_max.see(max, name);
            let depth = face
                .landmarks
                .iter()
                .zip(&want.landmarks)
                .map(|(g, w)| (g[2] as f64 - w[2]).abs())
                .fold(0.0, f64::max);
            self.depth_max.see(depth, name);
            if mean > LANDMARK_MEAN_FLOOR_PX || max > LANDMARK_MAX_FLOOR_PX {
                self.failures.push(format!(
                    "{name}: landmarks mean {mean:.4} px, max {max:.4} px"
                ));
            }

            // MediaPipe's graph does not give the model's tongue-out score: only its range here.
            let tongue = face
                .tongue_out
                .unwrap_or_else(|| panic!("{name}: no tongue score"));
            assert!((0.0..=1.0).contains(&tongue), "{name}: tongue {tongue}");
            assert_eq!(
                want.blendshape_names, BLENDSHAPE_NAMES,
                "{name}: MediaPipe's names"
            );
            let scores = face
                .blendshapes
                .unwrap_or_else(|| panic!("{name}: no blendshapes"));
            let diffs: Vec<f64> = scores
                .iter()
                .zip(&want.blendshapes)
                .map(|(&g, &w)| (g as f64 - w).abs())
                .collect();
            assert_eq!(diffs.len(), NUM_BLENDSHAPES, "{name}");
            let mean = diffs.iter().sum::<f64>() / diffs.len() as f64;
            let (worst, max) = diffs
                .iter()
                .enumerate()
                .fold((0, 0.0), |b, (i, &d)| if d > b.1 { (i, d) } else { b });
            self.blendshape_mean_sum += mean;
            self.blendshape_frame_mean.see(mean, name);
            self.blendshape_max.see(max, name);
            if mean > BLENDSHAPE_MEAN_FLOOR || max > BLENDSHAPE_FLOOR {
                self.failures.push(format!(
                    "{name}: blendshapes mean difference {mean:.4}, {} off by {max:.4} ({} vs {})",
                    BLENDSHAPE_NAMES[worst], scores[worst], want.blendshapes[worst]
                ));
            }

            match (&face.transformation_matrix, &want.matrix) {
                (Some(got), Some(want)) => {
                    let angle = rotation_difference_degrees(got, want);
                    self.rotation_sum += angle;
                    self.rotation.see(angle, name);
                    let shift = (0..3)
                        .map(|r| (got[r][3] as f64 - want[r][3]).powi(2))
                        .sum::<f64>()
                        .sqrt();
                    self.translation_cm.see(shift, name);
                    if angle > ROTATION_FLOOR_DEGREES {
                        self.failures
                            .push(format!("{name}: rotation off by {angle:.3}°"));
                    }
                }
                (None, None) => {}
                (got, want) => self.failures.push(format!(
                    "{name}: matrix {}, MediaPipe's {}",
                    if got.is_some() { "given" } else { "missing" },
                    if want.is_some() { "given" } else { "missing" }
                )),
            }
        }
    }

    fn finish(self, set: &str) {
        let n = self.with_face.max(1) as f64;
        println!(
            "{{\"set\":\"{set}\",\"frames\":{},\"with_face\":{},\"landmarks_mean_px\":{:.5},{},{},{},\"blendshapes_mean_abs\":{:.5},{},{},\"rotation_mean_deg\":{:.4},{},{}}}",
            self.frames,
            self.with_face,
            self.landmark_mean_sum / n,
            self.landmark_frame_mean
                .json("landmarks_worst_frame_mean_px"),
            self.landmark_max.json("landmarks_max_px"),
            self.depth_max.json("depth_max_px"),
            self.blendshape_mean_sum / n,
            self.blendshape_frame_mean
                .json("blendshapes_worst_frame_mean_abs"),
            self.blendshape_max.json("blendshapes_max_abs"),
            self.rotation_sum / n,
            self.rotation.json("rotation_max_deg"),
            self.translation_cm.json("translation_max_cm"),
        );
        assert!(self.frames > 0, "{set}: no frames compared");
        assert!(
            self.failures.is_empty(),
            "{set}: {} frame(s) off:\n{}",
            self.failures.len(),
            self.failures.join("\n")
        );
    }
}

#[test]
fn photos_in_image_mode_match_mediapipe() {
    let mut mesh = landmarker(true);
    let mut stats = Stats::default();
    for entry in &reference().photos {
        stats.compare(entry, &common::photo(&entry.name), &mut mesh);
    }
    assert_eq!(stats.with_face, 2, "both photos show a face");
    stats.finish("landmarker_photos_image_mode");
}

#[test]
fn grid_frames_in_image_mode_match_mediapipe() {
    let reference = reference();
    let mut mesh = landmarker(true);
    let mut stats = Stats::default();
    let frames = common::grid_static_frames(reference.grid_static_step);
    assert_eq!(
        frames.len(),
        reference.grid_static.len(),
        "one entry per frame"
    );
    for ((name, frame), entry) in frames.iter().zip(&reference.grid_static) {
        assert_eq!(&entry.name, name);
        stats.compare(entry, frame, &mut mesh);
    }
    stats.finish("landmarker_grid_image_mode");
}

#[test]
fn grid_videos_in_video_mode_match_mediapipe_on_every_frame() {
    let reference = reference();
    let clips = grid_clips();
    assert_eq!(clips.len(), reference.grid_video.len());
    // One landmarker for all clips, reset between them as the tracker does for a new video.
    let mut mesh = landmarker(false);
    let mut stats = Stats::default();
    for clip in clips {
        let want = &reference.grid_video[&clip.name];
        let frames = decode_video(&clip.path);
        assert_eq!(frames.len(), want.len(), "{}", clip.name);
        mesh.reset();
        for (frame, entry) in frames.iter().zip(want) {
            assert!(entry.timestamp_ms.is_some(), "{}: no timestamp", entry.name);
            stats.compare(entry, frame, &mut mesh);
        }
    }
    stats.finish("landmarker_grid_video_mode");
}

#[test]
fn images_without_a_face_yield_no_face() {
    let mut mesh = landmarker(true);
    let mut stats = Stats::default();
    for entry in &reference().no_face {
        let image = common::no_face_image(
            &entry.name,
            entry.source.as_deref(),
            entry.r#box,
            entry.width,
            entry.height,
        );
        assert!(
            entry.faces.is_empty(),
            "MediaPipe finds a face in {}: pick another region",
            entry.name
        );
        stats.compare(entry, &image, &mut mesh);
    }
    assert_eq!(stats.with_face, 0);
    stats.finish("landmarker_no_face");
}
