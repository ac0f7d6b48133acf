//! kamen-rig fed by the Face Landmarker (the tracker's default): landmarks and the model's 52
//! learned blendshapes. Which measure gives each output, shown on the six GRID clips: blinks
//! (the rig's, the geometry alone, the model's score alone), mouth opening (geometry vs the
//! model's `jawOpen`); every frame carries all 52 ARKit shapes; the head pose against MediaPipe's
//! facial transformation matrix on rotated photos (roll truth) and on the clips.

mod common;

use common::{auc, counts, f1};

use kamen_mesh::MeshModel;
use kamen_protocol::ARKIT_BLENDSHAPES;
use kamen_rig::learned::index;
use kamen_rig::{FaceInput, Rig, RigConfig, geometry};
use kamen_testdata::{decode_video, grid_clips, load_rgb, photo_path};
use nalgebra::{Matrix3, Rotation3};

/// A GRID clip, its frame size and what the Face Landmarker saw on each frame.
type SeenClip = (
    kamen_testdata::GridClip,
    (u32, u32),
    Vec<Option<common::Seen>>,
);

/// Every GRID clip's frames as the Face Landmarker saw them (run once for both tests).
fn clips() -> &'static [SeenClip] {
    static CLIPS: std::sync::OnceLock<Vec<SeenClip>> = std::sync::OnceLock::new();
    CLIPS.get_or_init(|| {
        grid_clips()
            .into_iter()
            .map(|clip| {
                let frames = decode_video(&clip.path);
                let size = (frames[0].width, frames[0].height);
                let seen = common::video_faces(&frames, MeshModel::Landmarker);
                (clip, size, seen)
            })
            .collect()
    })
}

#[test]
fn blinks_mouth_and_all_52_shapes_on_grid_clips() {
    let mut totals = [(0, 0, 0); 3];
    let blink_l = index("eyeBlinkLeft");
    let blink_r = index("eyeBlinkRight");
    for (clip, (w, h), seen) in clips() {
        let (w, h) = (*w, *h);
        let mut rig = Rig::new(RigConfig::default());
        let mut geometry_only = Rig::new(RigConfig::default());
        let (mut shut, mut shut_geometry, mut shut_model) = (vec![], vec![], vec![]);
        let (mut open, mut jaw) = (vec![], vec![]);
        for (i, s) in seen.iter().enumerate() {
            let s = s
                .as_ref()
                .unwrap_or_else(|| panic!("{}: no face at frame {i}", clip.name));
            let t = common::frame_time(i);
            let p = rig.update(Some(s.input()), w, h, t);
            let g = geometry_only.update(Some(FaceInput::landmarks(&s.landmarks)), w, h, t);
            let scores = s.shapes.expect("the Landmarker's scores");
            p.to_frame(i as u64, t, "test")
                .validate()
                .unwrap_or_else(|e| panic!("{} frame {i}: {e}", clip.name));
            assert_eq!(p.shapes.len(), ARKIT_BLENDSHAPES.len());
            assert!(ARKIT_BLENDSHAPES.iter().all(|n| p.shapes.contains_key(*n)));
            shut.push(p.eyes.blink_l > 0.5 && p.eyes.blink_r > 0.5);
            shut_geometry.push(g.eyes.blink_l > 0.5 && g.eyes.blink_r > 0.5);
            shut_model.push(scores[blink_l] > 0.5 && scores[blink_r] > 0.5);
            open.push(p.mouth.open);
            jaw.push(scores[index("jawOpen")]);
        }
        let labels = &clip.labels;
        let closed = &labels.eyes_closed_frames;
        let c = [&shut, &shut_geometry, &shut_model].map(|s| counts(s, closed));
        for (t, c) in totals.iter_mut().zip(c) {
            *t = (t.0 + c.0, t.1 + c.1, t.2 + c.2);
        }
        let mouth = auc(
            &open,
            &labels.mouth_open_frames,
            &labels.mouth_closed_frames,
        );
        let jaw_auc = auc(&jaw, &labels.mouth_open_frames, &labels.mouth_closed_frames);
        println!(
            "{}: blink F1 rig {:.3} (geometry {:.3}, model score {:.3}); mouth-open AUC rig (geometry) {mouth:.3}, model jawOpen {jaw_auc:.3}",
            clip.name,
            f1(c[0]),
            f1(c[1]),
            f1(c[2])
        );
        assert!(f1(c[0]) >= 0.8, "{}: blink F1 {:.3}", clip.name, f1(c[0]));
        assert!(mouth >= 0.98, "{}: mouth AUC {mouth:.3}", clip.name);
    }
    let [rig, geometry_only, model] = totals.map(f1);
    println!(
        "all clips: blink F1 rig {rig:.3} {:?}, geometry {geometry_only:.3} {:?}, model score {model:.3} {:?}",
        totals[0], totals[1], totals[2]
    );
    assert!(rig >= 0.95, "blink F1 over all clips {rig:.3}");
    assert!(rig >= geometry_only && rig >= model);
}

/// Yaw, pitch and roll (kamen's axes and order) of a Face Landmarker transformation matrix: its
/// camera space is kamen's head frame seen from the camera (x right = the subject's left, y up,
/// z towards the camera).
fn matrix_pose(m: &[[f32; 4]; 4]) -> [f64; 3] {
    let r = Matrix3::from_fn(|i, j| m[i][j] as f64);
    // Orthonormalize (the matrix carries the face's scale).
    let svd = r.svd(true, true);
    let rotation = Rotation3::from_matrix_unchecked(svd.u.unwrap() * svd.v_t.unwrap());
    geometry::euler(&rotation)
}

#[test]
fn head_pose_of_the_rig_and_of_mediapipes_matrix() {
    // Rotated photos: the roll must follow the rotation.
    for name in ["astronaut.png", "grace_hopper.jpg"] {
        let photo = load_rgb(&photo_path(name));
        let pose = |image: &kamen_testdata::Rgb| {
            let seen = common::image_face(image).expect("a face");
            let rig = Rig::new(RigConfig::default())
                .update(Some(seen.input()), image.width, image.height, 0)
                .head;
            let matrix = matrix_pose(&seen.transform.expect("a matrix"));
            (rig.roll as f64, matrix[2])
        };
        let (rig0, matrix0) = pose(&photo);
        let (mut worst_rig, mut worst_matrix): (f64, f64) = (0.0, 0.0);
        for degrees in [-30.0, -20.0, -10.0, 10.0, 20.0, 30.0] {
            let (rig, matrix) = pose(&common::rotate(&photo, degrees));
            worst_rig = worst_rig.max(((rig - rig0).to_degrees() - degrees).abs());
            worst_matrix = worst_matrix.max(((matrix - matrix0).to_degrees() - degrees).abs());
        }
        println!(
            "{name}: roll error over ±30° rotations: rig {worst_rig:.2}°, MediaPipe's matrix {worst_matrix:.2}°"
        );
        assert!(worst_rig <= 2.0, "{name}: rig roll error {worst_rig:.2}°");
    }
    // The clips: how far the two poses' motions differ, frame by frame.
    for (clip, (w, h), seen) in clips() {
        let mut rig = Rig::new(RigConfig::default());
        let mut first: Option<([f64; 3], [f64; 3])> = None;
        let mut worst = [0.0f64; 3];
        for (i, s) in seen.iter().flatten().enumerate() {
            let head = rig
                .update(Some(s.input()), *w, *h, common::frame_time(i))
                .head;
            let ours = [head.yaw, head.pitch, head.roll].map(f64::from);
            let theirs = matrix_pose(&s.transform.expect("a matrix"));
            let (o0, t0) = *first.get_or_insert((ours, theirs));
            for k in 0..3 {
                let d = ((ours[k] - o0[k]) - (theirs[k] - t0[k])).abs().to_degrees();
                worst[k] = worst[k].max(d);
            }
        }
        println!(
            "{}: rig vs matrix, largest difference in motion yaw {:.2}°, pitch {:.2}°, roll {:.2}°",
            clip.name, worst[0], worst[1], worst[2]
        );
    }
}
