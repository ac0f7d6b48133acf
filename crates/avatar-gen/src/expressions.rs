//! Morph targets: the ARKit blendshapes kamen's tracker produces and the VRM visemes, each a
//! displacement field evaluated on every vertex of the face mesh.

use glam::Vec3;

use crate::anatomy::{Anatomy, MOUTH_HALF_WIDTH, Side};
use crate::shape::gauss;

/// Morph targets in glTF order (`mesh.extras.targetNames`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    JawOpen,
    MouthClose,
    EyeBlinkLeft,
    EyeBlinkRight,
    MouthSmileLeft,
    MouthSmileRight,
    MouthFunnel,
    MouthPucker,
    MouthStretchLeft,
    MouthStretchRight,
    BrowInnerUp,
    BrowDownLeft,
    BrowDownRight,
    BrowOuterUpLeft,
    BrowOuterUpRight,
    EyeWideLeft,
    EyeWideRight,
    CheekPuff,
    VisemeAa,
    VisemeIh,
    VisemeOu,
    VisemeEe,
    VisemeOh,
}

pub const TARGET_COUNT: usize = 23;

impl Target {
    pub const ALL: [Target; TARGET_COUNT] = [
        Target::JawOpen,
        Target::MouthClose,
        Target::EyeBlinkLeft,
        Target::EyeBlinkRight,
        Target::MouthSmileLeft,
        Target::MouthSmileRight,
        Target::MouthFunnel,
        Target::MouthPucker,
        Target::MouthStretchLeft,
        Target::MouthStretchRight,
        Target::BrowInnerUp,
        Target::BrowDownLeft,
        Target::BrowDownRight,
        Target::BrowOuterUpLeft,
        Target::BrowOuterUpRight,
        Target::EyeWideLeft,
        Target::EyeWideRight,
        Target::CheekPuff,
        Target::VisemeAa,
        Target::VisemeIh,
        Target::VisemeOu,
        Target::VisemeEe,
        Target::VisemeOh,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Target::JawOpen => "jawOpen",
            Target::MouthClose => "mouthClose",
            Target::EyeBlinkLeft => "eyeBlinkLeft",
            Target::EyeBlinkRight => "eyeBlinkRight",
            Target::MouthSmileLeft => "mouthSmileLeft",
            Target::MouthSmileRight => "mouthSmileRight",
            Target::MouthFunnel => "mouthFunnel",
            Target::MouthPucker => "mouthPucker",
            Target::MouthStretchLeft => "mouthStretchLeft",
            Target::MouthStretchRight => "mouthStretchRight",
            Target::BrowInnerUp => "browInnerUp",
            Target::BrowDownLeft => "browDownLeft",
            Target::BrowDownRight => "browDownRight",
            Target::BrowOuterUpLeft => "browOuterUpLeft",
            Target::BrowOuterUpRight => "browOuterUpRight",
            Target::EyeWideLeft => "eyeWideLeft",
            Target::EyeWideRight => "eyeWideRight",
            Target::CheekPuff => "cheekPuff",
            Target::VisemeAa => "aa",
            Target::VisemeIh => "ih",
            Target::VisemeOu => "ou",
            Target::VisemeEe => "ee",
            Target::VisemeOh => "oh",
        }
    }

    pub fn blink(side: Side) -> Target {
        match side {
            Side::Left => Target::EyeBlinkLeft,
            Side::Right => Target::EyeBlinkRight,
        }
    }

    pub fn wide(side: Side) -> Target {
        match side {
            Side::Left => Target::EyeWideLeft,
            Side::Right => Target::EyeWideRight,
        }
    }

    pub fn smile(side: Side) -> Target {
        match side {
            Side::Left => Target::MouthSmileLeft,
            Side::Right => Target::MouthSmileRight,
        }
    }

    fn stretch(side: Side) -> Target {
        match side {
            Side::Left => Target::MouthStretchLeft,
            Side::Right => Target::MouthStretchRight,
        }
    }

    pub fn brow_down(side: Side) -> Target {
        match side {
            Side::Left => Target::BrowDownLeft,
            Side::Right => Target::BrowDownRight,
        }
    }

    fn brow_outer_up(side: Side) -> Target {
        match side {
            Side::Left => Target::BrowOuterUpLeft,
            Side::Right => Target::BrowOuterUpRight,
        }
    }
}

/// Position deltas of one vertex for every target.
pub type Deltas = [Vec3; TARGET_COUNT];

/// How far `jawOpen` at weight 1 opens the jaw (radians, the same hinge as the Jaw bone).
pub const JAW_OPEN_ANGLE: f32 = 0.30;

/// Visemes as mixtures of the basic shapes, so each vowel is consistent with the ARKit set.
const VISEMES: [(Target, &[(Target, f32)]); 5] = [
    (
        Target::VisemeAa,
        &[
            (Target::JawOpen, 0.85),
            (Target::MouthStretchLeft, 0.15),
            (Target::MouthStretchRight, 0.15),
            (Target::MouthFunnel, 0.15),
        ],
    ),
    (
        Target::VisemeIh,
        &[
            (Target::JawOpen, 0.28),
            (Target::MouthStretchLeft, 0.55),
            (Target::MouthStretchRight, 0.55),
            (Target::MouthSmileLeft, 0.25),
            (Target::MouthSmileRight, 0.25),
        ],
    ),
    (
        Target::VisemeOu,
        &[
            (Target::JawOpen, 0.2),
            (Target::MouthPucker, 0.85),
            (Target::MouthFunnel, 0.45),
        ],
    ),
    (
        Target::VisemeEe,
        &[
            (Target::JawOpen, 0.38),
            (Target::MouthStretchLeft, 0.6),
            (Target::MouthStretchRight, 0.6),
            (Target::MouthSmileLeft, 0.2),
            (Target::MouthSmileRight, 0.2),
        ],
    ),
    (
        Target::VisemeOh,
        &[(Target::JawOpen, 0.55), (Target::MouthFunnel, 0.85)],
    ),
];

/// Fills in the viseme deltas from the basic ones.
pub fn mix_visemes(deltas: &mut Deltas) {
    for (viseme, mix) in VISEMES {
        deltas[viseme as usize] = mix
            .iter()
            .map(|&(target, weight)| deltas[target as usize] * weight)
            .sum();
    }
}

/// What a face vertex is, as far as the deformations care.
#[derive(Debug, Clone, Copy)]
pub struct FacePoint {
    pub position: Vec3,
    pub normal: Vec3,
    /// Weight of the Jaw bone, also how much `jawOpen` carries the point.
    pub jaw: f32,
    /// 1 on the lip edge, fading to 0 over the lips.
    pub lip: f32,
    /// 1 around the mouth, fading over a wider area (for pucker and funnel).
    pub mouth_area: f32,
    /// +1 on the upper lip side of the mouth, −1 on the lower, 0 at the corners.
    pub upper: f32,
}

impl FacePoint {
    /// A point of a part that only follows the head (e.g. the brows) or the jaw rigidly.
    pub fn rigid(position: Vec3, normal: Vec3, jaw: f32) -> Self {
        FacePoint {
            position,
            normal,
            jaw,
            lip: 0.0,
            mouth_area: 0.0,
            upper: 0.0,
        }
    }
}

/// Deltas of the skin, mouth, teeth, tongue and brows: every target except the eyelids' own
/// motion, which `eyes` adds on top.
pub fn face_deltas(anatomy: &Anatomy, f: &FacePoint) -> Deltas {
    let mut d = [Vec3::ZERO; TARGET_COUNT];
    let p = f.position;
    let mouth = anatomy.mouth;
    let x_rel = p.x - mouth.x;
    let lower = (-f.upper).max(0.0);
    let upper = f.upper.max(0.0);

    let jaw = anatomy.jaw_rotated(p, JAW_OPEN_ANGLE * f.jaw) - p;
    d[Target::JawOpen as usize] = jaw;
    // The lips meet again over an open jaw: the lower lip undoes the jaw's motion near its
    // edge and the upper lip comes down to it.
    d[Target::MouthClose as usize] = -jaw * f.lip + Vec3::NEG_Y * (0.0025 * f.lip * upper);

    for side in Side::BOTH {
        let s = side.sign();
        let corner = anatomy.mouth_corners[side.index()];
        let to_corner = (p - corner).length();
        let cheek = gauss((p - anatomy.cheeks[side.index()]).length(), 0.018);

        let smile = gauss(to_corner, 0.0135);
        d[Target::smile(side) as usize] = Vec3::new(0.0028 * s, 0.0068, -0.0026) * smile
            + Vec3::new(0.0004 * s, 0.0024, 0.0010) * cheek;

        let stretch = gauss(to_corner, 0.015);
        d[Target::stretch(side) as usize] = Vec3::new(0.0048 * s, -0.0016, -0.0014) * stretch
            + Vec3::NEG_Y * (0.0018 * f.lip * lower * gauss(to_corner, 0.02));

        let inner = anatomy.brow_inner[side.index()];
        let outer = anatomy.brow_outer[side.index()];
        let mid = (inner + outer) * 0.5;
        d[Target::BrowInnerUp as usize] +=
            Vec3::new(0.0006 * s, 0.0042, 0.0) * gauss((p - inner).length(), 0.015);
        d[Target::brow_down(side) as usize] =
            Vec3::new(-0.0013 * s, -0.0032, 0.0007) * gauss((p - mid).length(), 0.02);
        d[Target::brow_outer_up(side) as usize] =
            Vec3::new(0.0, 0.0040, -0.0004) * gauss((p - outer).length(), 0.016);

        let eye = anatomy.eye(side).centre;
        let above_lid = eye + Vec3::new(0.0, 0.014, 0.011);
        d[Target::blink(side) as usize] =
            Vec3::NEG_Y * (0.0012 * gauss((p - above_lid).length(), 0.009));
        d[Target::wide(side) as usize] =
            Vec3::Y * (0.0010 * gauss((p - above_lid).length(), 0.011));

        d[Target::CheekPuff as usize] += f.normal * (0.0068 * cheek * (1.0 - f.mouth_area));
    }
    d[Target::CheekPuff as usize] += Vec3::Z * (0.0015 * f.mouth_area);

    // Funnel: lips forward and open into a rounded shape; pucker: forward, narrow and pressed.
    let centre_open = (1.0 - (x_rel / MOUTH_HALF_WIDTH).powi(2)).max(0.0);
    d[Target::MouthFunnel as usize] = Vec3::new(-0.32 * x_rel, 0.0, 0.0060) * f.mouth_area
        + Vec3::Y * (0.0060 * f.upper * centre_open * f.lip);
    d[Target::MouthPucker as usize] =
        Vec3::new(-0.50 * x_rel, 0.0, 0.0080) * f.mouth_area - Vec3::Y * (0.0008 * f.upper * f.lip);

    mix_visemes(&mut d);
    d
}
