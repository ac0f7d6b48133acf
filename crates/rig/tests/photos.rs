//! Head pose on real photos: in-plane rotations change the roll by the rotation, a mirror image
//! flips yaw and roll. The photos run through the face mesh in static mode.

mod common;

use kamen_rig::FaceInput;
use kamen_rig::{FaceParams, Rig, RigConfig};
use kamen_testdata::{Rgb, load_rgb, photo_path};

fn pose(image: &Rgb) -> FaceParams {
    let landmarks = common::image_landmarks(image).expect("a face in the photo");
    Rig::new(RigConfig::default()).update(
        Some(FaceInput::landmarks(&landmarks)),
        image.width,
        image.height,
        0,
    )
}

#[test]
fn roll_follows_in_plane_rotation_and_mirroring_flips_yaw_and_roll() {
    for name in ["astronaut.png", "grace_hopper.jpg"] {
        let photo = load_rgb(&photo_path(name));
        let upright = pose(&photo);
        let mut worst: f64 = 0.0;
        for degrees in [-30, -20, -10, 10, 20, 30] {
            let rotated = pose(&common::rotate(&photo, degrees as f64));
            // Counter-clockwise in the picture = the head tilts towards its right shoulder:
            // roll grows.
            let change = (rotated.head.roll - upright.head.roll).to_degrees() as f64;
            let error = change - degrees as f64;
            println!(
                "{name}: rotated {degrees:+}°, roll changed {change:+.2}° (error {error:+.2}°)"
            );
            worst = worst.max(error.abs());
        }
        println!("{name}: worst roll error {worst:.2}°");
        assert!(worst <= 2.0, "{name}: roll error {worst:.2}° > 2°");

        let mirrored = pose(&common::mirror(&photo));
        let (y, r) = (
            upright.head.yaw.to_degrees(),
            upright.head.roll.to_degrees(),
        );
        let (ym, rm) = (
            mirrored.head.yaw.to_degrees(),
            mirrored.head.roll.to_degrees(),
        );
        println!("{name}: yaw {y:+.2}° → mirrored {ym:+.2}°, roll {r:+.2}° → mirrored {rm:+.2}°");
        assert!(
            (y + ym).abs() < 2.0 && (r + rm).abs() < 2.0,
            "{name}: mirror not flipped"
        );
        assert!(r * rm < 0.0, "{name}: roll sign did not flip");
        if y.abs() > 2.0 {
            assert!(y * ym < 0.0, "{name}: yaw sign did not flip");
        }
    }
}
