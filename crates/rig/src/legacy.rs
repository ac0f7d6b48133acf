//! The 2022 thesis's ten values, computed the way its tracker did.
//!
//! Ratios and distances are 2-D, on MediaPipe's normalized coordinates (`x / width`,
//! `y / height`). `nod` and `turn` follow the widely copied MediaPipe head-pose recipe the thesis
//! used: `cv2.solvePnP` of landmarks 33, 263, 1, 61, 291, 152 with the *landmarks themselves* as
//! the 3-D model (`[x·w, y·h, z]`, `z` normalized) onto their pixel positions, focal length = image
//! width, principal point the image centre; `cv2.Rodrigues`, `cv2.RQDecomp3x3`, and the first two
//! angles multiplied by 360 as the recipe does (RQDecomp3x3 already returns degrees, so the
//! recipe's "degrees" are not the head's: `nod` ≈ −0.6 × the wire's pitch in degrees and `turn` ≈
//! 0.5 × its yaw, plus a constant offset of a frontal face — see the tests of [`from_params`];
//! the thesis animator's multipliers were tuned on exactly these numbers). Unlike the recipe,
//! pixel positions are not truncated to whole pixels.

use kamen_protocol::{Eyes, Head, Legacy, MAX_LEGACY_RATIO, Mouth};

use crate::config::RigConfig;
use crate::geometry::Point;
use crate::landmarks::{self, CHIN, FOREHEAD, LEFT_EYE, RIGHT_EYE, THESIS_PNP};
use crate::pnp::{Intrinsics, rq_decomp3x3_angles, solve_pnp};
use crate::synthetic;

/// The recipe's factor on RQDecomp3x3's angles.
pub const RECIPE_ANGLE_FACTOR: f64 = 360.0;

/// The thesis's values for one frame of landmarks (pixels, `z` × width as the mesh gives them).
/// Values are clamped into the wire format's ranges.
pub fn compute(landmarks: &[[f32; 3]], width: u32, height: u32) -> Legacy {
    let (w, h) = (width as f64, height as f64);
    let n = |i: usize| [landmarks[i][0] as f64 / w, landmarks[i][1] as f64 / h];
    let d = |a: usize, b: usize| {
        let (p, q) = (n(a), n(b));
        (p[0] - q[0]).hypot(p[1] - q[1])
    };
    let ratio = |num: f64, den: f64| {
        if den > 0.0 {
            (num / den).clamp(0.0, MAX_LEGACY_RATIO as f64)
        } else {
            0.0
        }
    };
    let (nod, turn) = pnp_angles(landmarks, width, height);
    let (r_outer, r_inner) = (RIGHT_EYE.corner_image_left, RIGHT_EYE.corner_image_right);
    let (l_inner, l_outer) = (LEFT_EYE.corner_image_left, LEFT_EYE.corner_image_right);
    let (r_top, r_bottom) = RIGHT_EYE.lids[1];
    let (l_top, l_bottom) = LEFT_EYE.lids[1];
    let clamp = |v: f64, limit: f64| v.clamp(-limit, limit) as f32;
    Legacy {
        gap: d(landmarks::UPPER_INNER_LIP, landmarks::LOWER_INNER_LIP).clamp(0.0, 2.0) as f32,
        rot: clamp(n(FOREHEAD)[0] - n(CHIN)[0], 2.0),
        nod: clamp(nod, 360.0),
        turn: clamp(turn, 360.0),
        blink_r: ratio(d(r_top, r_bottom), d(r_outer, r_inner)) as f32,
        blink_l: ratio(d(l_top, l_bottom), d(l_inner, l_outer)) as f32,
        eye_r_h: ratio(d(RIGHT_EYE.iris, r_inner), d(r_outer, r_inner)) as f32,
        eye_l_h: ratio(d(LEFT_EYE.iris, l_outer), d(l_inner, l_outer)) as f32,
        eye_r_v: ratio(d(RIGHT_EYE.iris, r_bottom), d(r_top, r_bottom)) as f32,
        eye_l_v: ratio(d(LEFT_EYE.iris, l_bottom), d(l_top, l_bottom)) as f32,
    }
}

/// Image size of the camera a generated face is measured in: a 4:3 webcam, as the thesis's (the
/// aspect matters: the ratios mix `x / width` with `y / height`).
pub const GENERATED_FACE_IMAGE: (u32, u32) = (640, 480);

/// The thesis's values for a face given by parameters (a generated face, not a tracked one):
/// [`compute`] on the reference face posed and shaped by `head`, `eyes` and `mouth` (see
/// [`synthetic::face`] for how, and its approximations), centred in a
/// [`GENERATED_FACE_IMAGE`] camera at the neutral distance. So the values are those the thesis's
/// tracker would have computed on that face: `gap` the reference's closed lips plus the opening,
/// `rot`, `nod` and `turn` the recipe's numbers for the pose (not radians or degrees of it),
/// `blink*` above the thesis's [`Legacy::BLINK_THRESHOLD`] when open and below it when closed,
/// the eye ratios around their neutral values, moving with the gaze. Unsmoothed.
pub fn from_params(head: &Head, eyes: &Eyes, mouth: &Mouth, config: &RigConfig) -> Legacy {
    let (width, height) = GENERATED_FACE_IMAGE;
    compute(
        &synthetic::face(head, eyes, mouth, config, width, height),
        width,
        height,
    )
}

/// `(nod, turn)`: the recipe's first two Euler angles (see the module docs); 0 if PnP fails.
fn pnp_angles(landmarks: &[[f32; 3]], width: u32, height: u32) -> (f64, f64) {
    let (w, h) = (width as f64, height as f64);
    let object: Vec<Point> = THESIS_PNP
        .iter()
        .map(|&i| {
            let [x, y, z] = landmarks[i];
            Point::new(x as f64, y as f64, z as f64 / w)
        })
        .collect();
    let image: Vec<[f64; 2]> = THESIS_PNP
        .iter()
        .map(|&i| [landmarks[i][0] as f64, landmarks[i][1] as f64])
        .collect();
    let k = Intrinsics {
        fx: w,
        fy: w,
        cx: w / 2.0,
        cy: h / 2.0,
    };
    match solve_pnp(&object, &image, &k) {
        Some(pose) => {
            let [x, y, _] = rq_decomp3x3_angles(pose.rotation().matrix());
            (x * RECIPE_ANGLE_FACTOR, y * RECIPE_ANGLE_FACTOR)
        }
        None => (0.0, 0.0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::tests::shaped;

    fn legacy(head: Head, blink: f32, gaze: [f32; 2], open: f32) -> Legacy {
        let (eyes, mouth) = shaped(blink, gaze, open);
        from_params(&head, &eyes, &mouth, &RigConfig::default())
    }

    fn turned(yaw: f32, pitch: f32, roll: f32) -> Legacy {
        let head = Head {
            yaw,
            pitch,
            roll,
            ..Head::default()
        };
        legacy(head, 0.0, [0.0; 2], 0.0)
    }

    #[test]
    fn generated_faces_read_as_the_thesis_expects() {
        let rest = legacy(Head::default(), 0.0, [0.0; 2], 0.0);
        let closed = legacy(Head::default(), 1.0, [0.0; 2], 0.0);
        for (open, shut) in [
            (rest.blink_l, closed.blink_l),
            (rest.blink_r, closed.blink_r),
        ] {
            let threshold = Legacy::BLINK_THRESHOLD;
            assert!(open > threshold && shut < threshold, "{rest:?} {closed:?}");
        }
        // A frontal face: the eye ratios near the middle, and symmetric.
        for ratio in [rest.eye_l_h, rest.eye_r_h, rest.eye_l_v, rest.eye_r_v] {
            assert!((0.3..0.7).contains(&ratio), "{rest:?}");
        }
        assert!((rest.eye_l_h - rest.eye_r_h).abs() < 0.05, "{rest:?}");
        assert!(rest.gap < 0.01 && rest.rot.abs() < 0.01, "{rest:?}");

        let apart = legacy(Head::default(), 0.0, [0.0; 2], 1.0);
        assert!(apart.gap > rest.gap + 0.03, "{apart:?}");

        // Looking to the subject's left (image right): each iris nears the corner its ratio is
        // measured from (the left eye's outer one, the right eye's inner one).
        let left = legacy(Head::default(), 0.0, [0.5, 0.0], 0.0);
        assert!(left.eye_l_h < rest.eye_l_h - 0.03, "{left:?}");
        assert!(left.eye_r_h < rest.eye_r_h - 0.03, "{left:?}");
        let up = legacy(Head::default(), 0.0, [0.0, 0.5], 0.0);
        assert!(up.eye_l_v > rest.eye_l_v + 0.03, "{up:?}");
        assert!(up.eye_r_v > rest.eye_r_v + 0.03, "{up:?}");

        // Roll towards the right shoulder: the forehead goes to the image's left of the chin.
        let roll = turned(0.0, 0.0, 0.1);
        assert!(roll.rot < rest.rot - 0.01, "{roll:?}");
        // The recipe's angles: about 0.6 of the pitch's degrees with the opposite sign, about 0.5
        // of the yaw's with the same sign.
        for angle in [-0.15f32, 0.1] {
            let nod = (turned(0.0, angle, 0.0).nod - rest.nod) / angle.to_degrees();
            let turn = (turned(angle, 0.0, 0.0).turn - rest.turn) / angle.to_degrees();
            assert!((-0.7..-0.5).contains(&nod), "nod {nod} per degree of pitch");
            assert!((0.4..0.65).contains(&turn), "turn {turn} per degree of yaw");
        }
    }
}
