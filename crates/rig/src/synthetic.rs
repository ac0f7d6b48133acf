//! Faces built from parameters instead of seen by a camera: the shipped reference face, posed
//! and shaped as the parameters say, projected into a camera as the face mesh's 478 landmarks.
//! Whatever is measured on landmarks ([`crate::legacy::compute`], [`crate::Rig::update`]) can then
//! be computed for a generated face, e.g. the tracker's idle animation.
//!
//! The shaping inverts the rig's mappings with its default profile, so that the rig reads the
//! parameters back (see the tests). Approximations, all of them small at rest:
//! - lids close along the straight line from each upper lid point to its lower partner;
//! - the irises slide rigidly in the face's plane (the eyeball does not turn);
//! - the mouth opens by lowering the inner lower lip alone (the jaw and chin do not move);
//! - smiles, mouth width and brows are not shaped (nothing measured here uses them).

use kamen_protocol::{Eyes, Head, Mouth};

use crate::config::RigConfig;
use crate::eyes::ratio_for_blink;
use crate::geometry::{Camera, Point, from_euler, project};
use crate::landmarks::{Eye, INNER_LIPS, LEFT_EYE, RIGHT_EYE, STABLE};
use crate::profile::{DEFAULT_DISTANCE, DEFAULT_EYE_CLOSED, corner_distance};
use crate::reference::reference;

/// Landmarks of one iris: its centre, then four points on its rim.
const IRIS_POINTS: usize = 5;

/// The landmarks (pixels, relative depth, as the mesh gives them) of the reference face in an
/// image of `width` × `height` (focal length = width, as the rig assumes): `head` relative to a
/// neutral pose that looks into the camera from [`DEFAULT_DISTANCE`] in front of it; lids, gaze
/// and mouth opening as `eyes` and `mouth` say, read with `config`'s ranges.
pub fn face(
    head: &Head,
    eyes: &Eyes,
    mouth: &Mouth,
    config: &RigConfig,
    width: u32,
    height: u32,
) -> Vec<[f32; 3]> {
    let mut points = reference().points();
    let sides = [
        (&LEFT_EYE, eyes.blink_l, eyes.gaze_l),
        (&RIGHT_EYE, eyes.blink_r, eyes.gaze_r),
    ];
    for (eye, blink, gaze) in sides {
        let opening = ratio_for_blink(blink, config.eyes.half_closed, DEFAULT_EYE_CLOSED);
        shape_eye(&mut points, eye, f64::from(opening), gaze, config);
    }
    let gap = f64::from(mouth.open * config.mouth.open_range) * corner_distance(&points);
    for &(_, lower) in &INNER_LIPS {
        points[lower].y -= gap;
    }

    let rotation = from_euler(
        f64::from(head.yaw),
        f64::from(head.pitch),
        f64::from(head.roll),
    );
    let centre = Point::new(
        f64::from(head.x),
        f64::from(head.y),
        f64::from(head.z) - f64::from(DEFAULT_DISTANCE),
    );
    let camera = Camera::for_image(width, height);
    // Metres → the landmarks' units (pixels at the neutral face's distance).
    let scale = camera.focal / f64::from(DEFAULT_DISTANCE);
    let posed: Vec<Point> = points
        .iter()
        .map(|p| (rotation * p + centre) * scale)
        .collect();
    project(&posed, &camera, &STABLE)
}

/// Closes the lids to `opening` (fraction of the open gap) and moves the iris by `gaze`.
fn shape_eye(points: &mut [Point], eye: &Eye, opening: f64, gaze: [f32; 2], config: &RigConfig) {
    for &(top, bottom) in &eye.lids {
        points[top] = points[bottom] + (points[top] - points[bottom]) * opening;
    }
    // The rig measures the iris along the corner-to-corner line and across it, in eye widths.
    let (a, b) = (
        points[eye.corner_image_left],
        points[eye.corner_image_right],
    );
    let along = Point::new(b.x - a.x, b.y - a.y, 0.0);
    let up = Point::new(-along.y, along.x, 0.0);
    let shift = along * f64::from(gaze[0] * config.eyes.gaze_range_x)
        + up * f64::from(gaze[1] * config.eyes.gaze_range_y);
    for p in &mut points[eye.iris..eye.iris + IRIS_POINTS] {
        *p += shift;
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::{FaceInput, Rig};

    /// Both eyes blinking by `blink` and looking at `gaze`, the mouth open by `open`.
    pub(crate) fn shaped(blink: f32, gaze: [f32; 2], open: f32) -> (Eyes, Mouth) {
        let eyes = Eyes {
            blink_l: blink,
            blink_r: blink,
            gaze_l: gaze,
            gaze_r: gaze,
        };
        let mouth = Mouth {
            open,
            ..Mouth::default()
        };
        (eyes, mouth)
    }

    #[test]
    fn degenerate_or_non_finite_landmarks_do_not_poison_later_frames() {
        let config = RigConfig::default();
        let (width, height) = (640, 480);
        let (eyes, mouth) = shaped(0.0, [0.2, 0.0], 0.3);
        let good = face(&Head::default(), &eyes, &mouth, &config, width, height);
        let mut rig = Rig::new(config.clone());
        let first = rig.update(Some(FaceInput::landmarks(&good)), width, height, 0);
        assert!(first.face && first.to_frame(0, 0, "t").validate().is_ok());
        let mut nan = good.clone();
        nan[10][0] = f32::NAN;
        assert!(
            !rig.update(Some(FaceInput::landmarks(&nan)), width, height, 33_000)
                .face,
            "NaN: no face"
        );
        assert!(
            !rig.update(Some(FaceInput::landmarks(&good)), 0, height, 66_000)
                .face,
            "no picture: no face"
        );
        // Every point in one place: a degenerate face.
        let collapsed = vec![good[1]; good.len()];
        rig.update(
            Some(FaceInput::landmarks(&collapsed)),
            width,
            height,
            99_000,
        );
        // Every later frame is valid again, and the filters settle back where they were.
        let mut after = first.clone();
        for i in 4..40u64 {
            after = rig.update(Some(FaceInput::landmarks(&good)), width, height, i * 33_000);
            let frame = after.to_frame(i, i * 33_000, "t");
            assert!(after.face && frame.validate().is_ok(), "{i}: {frame:?}");
        }
        assert!(
            (after.mouth.open - first.mouth.open).abs() < 0.02,
            "{after:?}"
        );
        assert!((after.head.yaw - first.head.yaw).abs() < 0.01, "{after:?}");
    }

    #[test]
    fn the_rig_reads_the_parameters_back() {
        let config = RigConfig::default();
        let (width, height) = (640, 480);
        let cases = [
            (Head::default(), 0.0, [0.0, 0.0], 0.0),
            (
                Head {
                    yaw: 0.15,
                    pitch: -0.08,
                    roll: 0.05,
                    x: 0.02,
                    y: -0.01,
                    z: 0.05,
                },
                0.5,
                [0.4, -0.3],
                0.3,
            ),
            (
                Head {
                    yaw: -0.1,
                    pitch: 0.12,
                    roll: -0.07,
                    ..Head::default()
                },
                1.0,
                [-0.6, 0.5],
                0.8,
            ),
        ];
        for (head, blink, gaze, open) in cases {
            let (eyes, mouth) = shaped(blink, gaze, open);
            let landmarks = face(&head, &eyes, &mouth, &config, width, height);
            let read = Rig::new(config.clone()).update(
                Some(FaceInput::landmarks(&landmarks)),
                width,
                height,
                0,
            );
            let angles = |h: &Head| [h.yaw, h.pitch, h.roll].map(f32::to_degrees);
            for (got, want) in angles(&read.head).iter().zip(angles(&head)) {
                assert!((got - want).abs() < 0.5, "{:?} for {head:?}", read.head);
            }
            for (got, want) in [read.head.x, read.head.y, read.head.z]
                .iter()
                .zip([head.x, head.y, head.z])
            {
                assert!((got - want).abs() < 0.005, "{:?} for {head:?}", read.head);
            }
            for got in read.eyes.gaze_l.iter().zip(&read.eyes.gaze_r) {
                assert!((got.0 - got.1).abs() < 0.05, "{:?}", read.eyes);
            }
            if blink < 0.5 {
                // The iris is hidden in a blink: the rig holds the gaze from before.
                for (got, want) in read.eyes.gaze_l.iter().zip(gaze) {
                    assert!((got - want).abs() < 0.05, "{:?} for {gaze:?}", read.eyes);
                }
            }
            // A fresh rig mixes this first opening into its open level: close, not exact.
            for got in [read.eyes.blink_l, read.eyes.blink_r] {
                assert!((got - blink).abs() < 0.1, "{:?} for {blink}", read.eyes);
            }
            assert!((read.mouth.open - open).abs() < 0.05, "{:?}", read.mouth);
        }
    }
}
