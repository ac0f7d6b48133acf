//! kamen-mesh's FaceMesh pipeline ([`MeshModel::FaceMesh`]) against MediaPipe itself, on real
//! faces.
//!
//! The reference (`.deps/reference/face_mesh.json`) comes from bench/mediapipe_reference.py,
//! which runs mediapipe 0.10.21's `FaceMesh(refine_landmarks=True)` on the same decoded
//! pixels. Landmark error is the image-plane distance in pixels (x, y; depth is reported
//! separately). Floors per frame: mean <= 0.1 px, largest <= 1 px, and the same face /
//! no-face decision on every frame.
//!
//! Video mode is checked twice. In lockstep, each frame is cropped where MediaPipe cropped it
//! (the reference records its crops), so every frame must meet the floors. Free-running, each
//! side follows its own landmarks: the crop of frame t comes from the landmarks of frame t-1,
//! so differences of 1e-4 px between XNNPACK's and ONNX Runtime's arithmetic feed back, as
//! any invisible change of the input would; the floors still hold on every frame. The
//! reference measures MediaPipe's own sensitivity to such changes (one pixel of each frame one
//! level brighter) and the test prints it beside kamen's figures.

mod common;

use std::sync::OnceLock;

use common::{check_pixels, landmark_errors, view};
use kamen_mesh::{Face, FaceMesh, FaceRect, MeshConfig, MeshModel, NUM_LANDMARKS};
use kamen_testdata::{Rgb, decode_video, grid_clips};
use serde::Deserialize;

const MEAN_FLOOR_PX: f64 = 0.1;
const MAX_FLOOR_PX: f64 = 1.0;

#[derive(Deserialize)]
struct Reference {
    grid_static_step: usize,
    photos: Vec<Entry>,
    grid_static: Vec<Entry>,
    grid_video: std::collections::BTreeMap<String, Vec<Entry>>,
    grid_video_self: std::collections::BTreeMap<String, Vec<Option<f64>>>,
    no_face: Vec<Entry>,
}

#[derive(Deserialize)]
struct Entry {
    name: String,
    width: u32,
    height: u32,
    rgb_sha256: String,
    faces: Vec<Vec<[f64; 3]>>,
    #[serde(default)]
    source: Option<String>,
    #[serde(default)]
    r#box: Option<[usize; 4]>,
    /// Video mode: the crop MediaPipe used (normalized centre, size, rotation).
    #[serde(default)]
    roi: Option<[f64; 5]>,
    /// Video mode: whether that crop came from the detector.
    #[serde(default)]
    detected: Option<bool>,
}

fn reference() -> &'static Reference {
    static REF: OnceLock<Reference> = OnceLock::new();
    REF.get_or_init(|| common::reference("face_mesh.json"))
}

fn mesh(static_image_mode: bool) -> FaceMesh {
    FaceMesh::new(&MeshConfig {
        model: MeshModel::FaceMesh,
        static_image_mode,
        ..MeshConfig::default()
    })
    .expect("FaceMesh loads")
}

/// Error statistics of one set of frames.
#[derive(Default)]
struct Stats {
    frames: usize,
    with_face: usize,
    frame_means: Vec<f64>,
    worst_max: f64,
    worst_depth: f64,
    failures: Vec<String>,
}

impl Stats {
    fn check_pixels(entry: &Entry, image: &Rgb) {
        check_pixels(
            &entry.name,
            &entry.rgb_sha256,
            entry.width,
            entry.height,
            image,
        );
    }

    fn compare(&mut self, entry: &Entry, image: &Rgb, mesh: &mut FaceMesh) -> Vec<Face> {
        Self::check_pixels(entry, image);
        let faces = mesh
            .process(view(image))
            .unwrap_or_else(|e| panic!("{}: {e}", entry.name));
        self.compare_faces(entry, &faces);
        faces
    }

    /// Records the errors of `faces` against the reference; frames over either floor fail.
    fn compare_faces(&mut self, entry: &Entry, faces: &[Face]) {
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
        for (face, want) in faces.iter().zip(&entry.faces) {
            assert_eq!(face.landmarks.len(), NUM_LANDMARKS);
            // FaceMesh has landmarks only.
            assert!(face.blendshapes.is_none() && face.transformation_matrix.is_none());
            assert!(face.tongue_out.is_none());
            assert_eq!(want.len(), NUM_LANDMARKS);
            let errors = landmark_errors(&face.landmarks, want);
            let depth = face
                .landmarks
                .iter()
                .zip(want)
                .map(|(g, w)| (g[2] as f64 - w[2]).abs())
                .fold(0.0, f64::max);
            let mean = errors.iter().sum::<f64>() / errors.len() as f64;
            let max = errors.iter().cloned().fold(0.0, f64::max);
            self.with_face += 1;
            self.frame_means.push(mean);
            self.worst_max = self.worst_max.max(max);
            self.worst_depth = self.worst_depth.max(depth);
            if mean > MEAN_FLOOR_PX || max > MAX_FLOOR_PX {
                let (i, _) = errors
                    .iter()
                    .enumerate()
                    .fold((0, 0.0), |b, (i, &e)| if e > b.1 { (i, e) } else { b });
                self.failures.push(format!(
                    "{}: mean {mean:.4} px, max {max:.4} px (landmark {i}: {:?} vs {:?})",
                    entry.name, face.landmarks[i], want[i]
                ));
            }
        }
    }

    fn over_floor(&self) -> usize {
        self.frame_means
            .iter()
            .filter(|&&m| m > MEAN_FLOOR_PX)
            .count()
    }

    fn finish(self, set: &str) {
        let n = self.frame_means.len().max(1) as f64;
        let mean = self.frame_means.iter().fold(0.0, |a, b| a + b) / n;
        let worst = self.frame_means.iter().cloned().fold(0.0, f64::max);
        println!(
            "{{\"set\":\"{set}\",\"frames\":{},\"with_face\":{},\"mean_px\":{mean:.5},\"worst_frame_mean_px\":{worst:.5},\"frames_over_0.1px\":{},\"max_px\":{:.5},\"max_depth_px\":{:.5}}}",
            self.frames,
            self.with_face,
            self.over_floor(),
            self.worst_max,
            self.worst_depth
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
fn photos_in_static_mode_match_mediapipe() {
    let mut mesh = mesh(true);
    let mut stats = Stats::default();
    for entry in &reference().photos {
        stats.compare(entry, &common::photo(&entry.name), &mut mesh);
    }
    assert_eq!(stats.with_face, 2, "both photos show a face");
    stats.finish("photos_static");
}

#[test]
fn grid_frames_in_static_mode_match_mediapipe() {
    let reference = reference();
    let mut mesh = mesh(true);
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
    stats.finish("grid_static");
}

/// The decoded frames of each GRID clip with MediaPipe's video-mode reference.
fn video_clips() -> Vec<(String, Vec<Rgb>, &'static [Entry])> {
    let reference = reference();
    let clips = grid_clips();
    assert_eq!(clips.len(), reference.grid_video.len());
    clips
        .into_iter()
        .map(|clip| {
            let want = &reference.grid_video[&clip.name];
            let frames = decode_video(&clip.path);
            assert_eq!(frames.len(), want.len(), "{}", clip.name);
            (clip.name, frames, want.as_slice())
        })
        .collect()
}

#[test]
fn grid_videos_in_lockstep_with_mediapipe_crops_match_on_every_frame() {
    let mut mesh = mesh(false);
    let mut stats = Stats::default();
    for (_, frames, want) in video_clips() {
        for (frame, entry) in frames.iter().zip(want) {
            Stats::check_pixels(entry, frame);
            let roi = entry
                .roi
                .unwrap_or_else(|| panic!("{}: no crop in the reference", entry.name));
            let (w, h) = (frame.width as f64, frame.height as f64);
            let rect = FaceRect {
                x_center: (roi[0] * w) as f32,
                y_center: (roi[1] * h) as f32,
                width: (roi[2] * w) as f32,
                height: (roi[3] * h) as f32,
                rotation: roi[4] as f32,
            };
            let face = mesh
                .process_rect(view(frame), &rect)
                .unwrap_or_else(|e| panic!("{}: {e}", entry.name));
            stats.compare_faces(entry, face.as_slice());
        }
    }
    stats.finish("grid_video_lockstep");
}

#[test]
fn grid_videos_in_video_mode_track_like_mediapipe() {
    let reference = reference();
    let mut stats = Stats::default();
    for (name, frames, want) in video_clips() {
        let mut mesh = mesh(false);
        for (frame, entry) in frames.iter().zip(want) {
            Stats::check_pixels(entry, frame);
            let faces = mesh
                .process(view(frame))
                .unwrap_or_else(|e| panic!("{}: {e}", entry.name));
            // The detector runs on exactly the frames where MediaPipe's does.
            let detected = faces.first().is_some_and(|f| f.detection_score.is_some());
            assert_eq!(
                Some(detected),
                entry.detected,
                "{}: detector use differs from MediaPipe's",
                entry.name
            );
            stats.compare_faces(entry, &faces);
        }
        let own = &reference.grid_video_self[&name];
        let own_worst = own.iter().flatten().cloned().fold(0.0, f64::max);
        println!(
            "{{\"clip\":\"{name}\",\"mediapipe_self_sensitivity_worst_frame_mean_px\":{own_worst:.5}}}"
        );
    }
    stats.finish("grid_video_free_running");
}

#[test]
fn images_without_a_face_yield_no_face() {
    let mut mesh = mesh(true);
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
    stats.finish("no_face");
}
