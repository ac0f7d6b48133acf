//! The 2022 thesis's ten values, computed the way its tracker did.
//!
//! Ratios and distances are 2-D, on MediaPipe's normalized coordinates (`x / width`,
//! `y / height`). `nod` and `turn` follow the widely copied MediaPipe head-pose recipe the thesis
//! used: `cv2.solvePnP` of landmarks 33, 263, 1, 61, 291, 152 with the *landmarks themselves* as
//! the 3-D model (`[x·w, y·h, z]`, `z` normalized) onto their pixel positions, focal length = image
//! width, principal point the image centre; `cv2.Rodrigues`, `cv2.RQDecomp3x3`, and the first two
//! angles multiplied by 360 as the recipe does (RQDecomp3x3 already returns degrees, so the
//! recipe's "degrees" are ≈ 0.6 × the real head pitch and yaw in degrees, with the opposite sign;
//! the thesis animator's multipliers were tuned on exactly these numbers). Unlike the recipe,
//! pixel positions are not truncated to whole pixels.

use kamen_protocol::{Legacy, MAX_LEGACY_RATIO};

use crate::geometry::Point;
use crate::landmarks::{self, CHIN, FOREHEAD, LEFT_EYE, RIGHT_EYE, THESIS_PNP};
use crate::pnp::{Intrinsics, rq_decomp3x3_angles, solve_pnp};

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
