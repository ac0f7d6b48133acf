//! Yaw/pitch/roll math on real 3-D landmarks: a real face, turned in 3-D by known angles and
//! projected back into the mesh's format, gives those angles back.

mod common;

use kamen_rig::FaceInput;
use kamen_rig::geometry::{self, Camera, back_project, from_euler, project};
use kamen_rig::landmarks::STABLE;
use kamen_rig::{Calibrator, Profile, Rig, RigConfig};
use kamen_testdata::{decode_video, grid_clip, load_rgb, photo_path};

fn check_face(name: &str, landmarks: &[[f32; 3]], width: u32, height: u32) -> f64 {
    let mut calibrator = Calibrator::new(1);
    calibrator.push(FaceInput::landmarks(landmarks), width, height);
    let profile = calibrator.finish().expect("profile");
    // The profile survives its JSON file.
    let profile = Profile::from_json(&profile.to_json()).expect("profile parses");
    let [oy, op, or] = profile.head_offset.map(f64::from);
    let neutral = from_euler(oy, op, or);
    let camera = Camera::for_image(width, height);
    let points = back_project(landmarks, &camera, &STABLE);
    let centre = STABLE.iter().map(|&i| points[i]).sum::<geometry::Point>() / STABLE.len() as f64;
    let angles = [-40.0, -25.0, -10.0, 0.0, 10.0, 25.0, 40.0];
    let mut worst: f64 = 0.0;
    for &yaw in &angles {
        for &pitch in &angles {
            for &roll in &angles {
                let wanted = from_euler(
                    f64::to_radians(yaw),
                    f64::to_radians(pitch),
                    f64::to_radians(roll),
                );
                // Turn the face about its centre so that, relative to its neutral pose, it is
                // rotated by `wanted`.
                let turn = neutral * wanted * neutral.inverse();
                let turned: Vec<_> = points
                    .iter()
                    .map(|p| turn * (p - centre) + centre)
                    .collect();
                let synthetic = project(&turned, &camera, &STABLE);
                let mut rig = Rig::new(RigConfig::default());
                rig.set_profile(profile.clone());
                let head = rig
                    .update(Some(FaceInput::landmarks(&synthetic)), width, height, 0)
                    .head;
                for (got, want) in [(head.yaw, yaw), (head.pitch, pitch), (head.roll, roll)] {
                    worst = worst.max((f64::from(got).to_degrees() - want).abs());
                }
            }
        }
    }
    println!("{name}: worst angle error over ±40° yaw × pitch × roll: {worst:.4}°");
    worst
}

#[test]
fn known_rotations_of_real_faces_come_back() {
    let photo = load_rgb(&photo_path("astronaut.png"));
    let landmarks = common::image_landmarks(&photo).expect("face");
    assert!(check_face("astronaut.png", &landmarks, photo.width, photo.height) < 1.0);
    let clip = grid_clip("lbbc2a");
    let frames = decode_video(&clip.path);
    let landmarks = common::video_landmarks(&frames[..1])[0]
        .clone()
        .expect("face");
    assert!(
        check_face(
            "lbbc2a frame 0",
            &landmarks,
            frames[0].width,
            frames[0].height
        ) < 1.0
    );
}

#[test]
fn neutral_pose_reads_zero_after_calibration() {
    // bbaf2n's first 11 frames: looking ahead, mouth closed, before the first word.
    let clip = grid_clip("bbaf2n");
    let frames = decode_video(&clip.path);
    let landmarks = common::video_landmarks(&frames[..11]);
    let mut calibrator = Calibrator::new(11);
    let mut progress = 0.0;
    for l in landmarks.iter().flatten() {
        progress = calibrator.push(FaceInput::landmarks(l), frames[0].width, frames[0].height);
    }
    assert_eq!(progress, 1.0);
    let profile = calibrator.finish().expect("profile");
    let json = profile.to_json();
    assert!(
        json.len() < 8 * 1024,
        "profile JSON is {} bytes",
        json.len()
    );
    assert_eq!(Profile::from_json(&json).expect("parses"), profile);
    let mut rig = Rig::new(RigConfig::default());
    rig.set_profile(profile);
    let mut worst = [0.0f32; 3];
    for (i, l) in landmarks.iter().enumerate() {
        let p = rig.update(
            l.as_deref().map(FaceInput::landmarks),
            frames[0].width,
            frames[0].height,
            common::frame_time(i),
        );
        for (w, v) in worst
            .iter_mut()
            .zip([p.head.yaw, p.head.pitch, p.head.roll])
        {
            *w = w.max(v.to_degrees().abs());
        }
        assert!(p.head.x.abs() < 0.02 && p.head.y.abs() < 0.02 && p.head.z.abs() < 0.03);
        assert!(p.eyes.blink_l < 0.2 && p.eyes.blink_r < 0.2 && p.mouth.open < 0.1);
        assert!(p.mouth.smile_l < 0.3 && p.mouth.smile_r < 0.3);
        assert!(p.brows.up_l.abs() < 0.3 && p.brows.up_r.abs() < 0.3);
    }
    println!("calibrated neutral frames: |yaw|, |pitch|, |roll| at most {worst:?}°");
    assert!(worst.iter().all(|w| *w < 1.5), "{worst:?}");
    assert!(Calibrator::new(5).finish().is_none());
}
