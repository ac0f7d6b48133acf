//! Morph targets: the ARKit blendshapes kamen's tracker produces and the VRM visemes, each a
//! displacement field evaluated on every vertex of the face mesh.

use glam::Vec3;

use crate::anatomy::{Anatomy, MOUTH_HALF_WIDTH, Side};
use crate::shape::{gauss, smoothstep};

/// Morph targets in glTF order (`mesh.extras.targetNames`): the 52 ARKit blendshapes in
/// ARKit's order, then the VRM visemes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    EyeBlinkLeft,
    EyeLookDownLeft,
    EyeLookInLeft,
    EyeLookOutLeft,
    EyeLookUpLeft,
    EyeSquintLeft,
    EyeWideLeft,
    EyeBlinkRight,
    EyeLookDownRight,
    EyeLookInRight,
    EyeLookOutRight,
    EyeLookUpRight,
    EyeSquintRight,
    EyeWideRight,
    JawForward,
    JawLeft,
    JawRight,
    JawOpen,
    MouthClose,
    MouthFunnel,
    MouthPucker,
    MouthLeft,
    MouthRight,
    MouthSmileLeft,
    MouthSmileRight,
    MouthFrownLeft,
    MouthFrownRight,
    MouthDimpleLeft,
    MouthDimpleRight,
    MouthStretchLeft,
    MouthStretchRight,
    MouthRollLower,
    MouthRollUpper,
    MouthShrugLower,
    MouthShrugUpper,
    MouthPressLeft,
    MouthPressRight,
    MouthLowerDownLeft,
    MouthLowerDownRight,
    MouthUpperUpLeft,
    MouthUpperUpRight,
    BrowDownLeft,
    BrowDownRight,
    BrowInnerUp,
    BrowOuterUpLeft,
    BrowOuterUpRight,
    CheekPuff,
    CheekSquintLeft,
    CheekSquintRight,
    NoseSneerLeft,
    NoseSneerRight,
    TongueOut,
    VisemeAa,
    VisemeIh,
    VisemeOu,
    VisemeEe,
    VisemeOh,
}

pub const TARGET_COUNT: usize = 57;

impl Target {
    pub const ALL: [Target; TARGET_COUNT] = [
        Target::EyeBlinkLeft,
        Target::EyeLookDownLeft,
        Target::EyeLookInLeft,
        Target::EyeLookOutLeft,
        Target::EyeLookUpLeft,
        Target::EyeSquintLeft,
        Target::EyeWideLeft,
        Target::EyeBlinkRight,
        Target::EyeLookDownRight,
        Target::EyeLookInRight,
        Target::EyeLookOutRight,
        Target::EyeLookUpRight,
        Target::EyeSquintRight,
        Target::EyeWideRight,
        Target::JawForward,
        Target::JawLeft,
        Target::JawRight,
        Target::JawOpen,
        Target::MouthClose,
        Target::MouthFunnel,
        Target::MouthPucker,
        Target::MouthLeft,
        Target::MouthRight,
        Target::MouthSmileLeft,
        Target::MouthSmileRight,
        Target::MouthFrownLeft,
        Target::MouthFrownRight,
        Target::MouthDimpleLeft,
        Target::MouthDimpleRight,
        Target::MouthStretchLeft,
        Target::MouthStretchRight,
        Target::MouthRollLower,
        Target::MouthRollUpper,
        Target::MouthShrugLower,
        Target::MouthShrugUpper,
        Target::MouthPressLeft,
        Target::MouthPressRight,
        Target::MouthLowerDownLeft,
        Target::MouthLowerDownRight,
        Target::MouthUpperUpLeft,
        Target::MouthUpperUpRight,
        Target::BrowDownLeft,
        Target::BrowDownRight,
        Target::BrowInnerUp,
        Target::BrowOuterUpLeft,
        Target::BrowOuterUpRight,
        Target::CheekPuff,
        Target::CheekSquintLeft,
        Target::CheekSquintRight,
        Target::NoseSneerLeft,
        Target::NoseSneerRight,
        Target::TongueOut,
        Target::VisemeAa,
        Target::VisemeIh,
        Target::VisemeOu,
        Target::VisemeEe,
        Target::VisemeOh,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Target::EyeBlinkLeft => "eyeBlinkLeft",
            Target::EyeLookDownLeft => "eyeLookDownLeft",
            Target::EyeLookInLeft => "eyeLookInLeft",
            Target::EyeLookOutLeft => "eyeLookOutLeft",
            Target::EyeLookUpLeft => "eyeLookUpLeft",
            Target::EyeSquintLeft => "eyeSquintLeft",
            Target::EyeWideLeft => "eyeWideLeft",
            Target::EyeBlinkRight => "eyeBlinkRight",
            Target::EyeLookDownRight => "eyeLookDownRight",
            Target::EyeLookInRight => "eyeLookInRight",
            Target::EyeLookOutRight => "eyeLookOutRight",
            Target::EyeLookUpRight => "eyeLookUpRight",
            Target::EyeSquintRight => "eyeSquintRight",
            Target::EyeWideRight => "eyeWideRight",
            Target::JawForward => "jawForward",
            Target::JawLeft => "jawLeft",
            Target::JawRight => "jawRight",
            Target::JawOpen => "jawOpen",
            Target::MouthClose => "mouthClose",
            Target::MouthFunnel => "mouthFunnel",
            Target::MouthPucker => "mouthPucker",
            Target::MouthLeft => "mouthLeft",
            Target::MouthRight => "mouthRight",
            Target::MouthSmileLeft => "mouthSmileLeft",
            Target::MouthSmileRight => "mouthSmileRight",
            Target::MouthFrownLeft => "mouthFrownLeft",
            Target::MouthFrownRight => "mouthFrownRight",
            Target::MouthDimpleLeft => "mouthDimpleLeft",
            Target::MouthDimpleRight => "mouthDimpleRight",
            Target::MouthStretchLeft => "mouthStretchLeft",
            Target::MouthStretchRight => "mouthStretchRight",
            Target::MouthRollLower => "mouthRollLower",
            Target::MouthRollUpper => "mouthRollUpper",
            Target::MouthShrugLower => "mouthShrugLower",
            Target::MouthShrugUpper => "mouthShrugUpper",
            Target::MouthPressLeft => "mouthPressLeft",
            Target::MouthPressRight => "mouthPressRight",
            Target::MouthLowerDownLeft => "mouthLowerDownLeft",
            Target::MouthLowerDownRight => "mouthLowerDownRight",
            Target::MouthUpperUpLeft => "mouthUpperUpLeft",
            Target::MouthUpperUpRight => "mouthUpperUpRight",
            Target::BrowDownLeft => "browDownLeft",
            Target::BrowDownRight => "browDownRight",
            Target::BrowInnerUp => "browInnerUp",
            Target::BrowOuterUpLeft => "browOuterUpLeft",
            Target::BrowOuterUpRight => "browOuterUpRight",
            Target::CheekPuff => "cheekPuff",
            Target::CheekSquintLeft => "cheekSquintLeft",
            Target::CheekSquintRight => "cheekSquintRight",
            Target::NoseSneerLeft => "noseSneerLeft",
            Target::NoseSneerRight => "noseSneerRight",
            Target::TongueOut => "tongueOut",
            Target::VisemeAa => "aa",
            Target::VisemeIh => "ih",
            Target::VisemeOu => "ou",
            Target::VisemeEe => "ee",
            Target::VisemeOh => "oh",
        }
    }

    /// `left` on the avatar's left (+X), `right` on its right.
    pub fn sided(side: Side, left: Target, right: Target) -> Target {
        match side {
            Side::Left => left,
            Side::Right => right,
        }
    }

    pub fn blink(side: Side) -> Target {
        Self::sided(side, Target::EyeBlinkLeft, Target::EyeBlinkRight)
    }

    pub fn wide(side: Side) -> Target {
        Self::sided(side, Target::EyeWideLeft, Target::EyeWideRight)
    }

    pub fn smile(side: Side) -> Target {
        Self::sided(side, Target::MouthSmileLeft, Target::MouthSmileRight)
    }

    pub fn brow_down(side: Side) -> Target {
        Self::sided(side, Target::BrowDownLeft, Target::BrowDownRight)
    }

    pub fn look_up(side: Side) -> Target {
        Self::sided(side, Target::EyeLookUpLeft, Target::EyeLookUpRight)
    }

    pub fn look_down(side: Side) -> Target {
        Self::sided(side, Target::EyeLookDownLeft, Target::EyeLookDownRight)
    }

    pub fn look_in(side: Side) -> Target {
        Self::sided(side, Target::EyeLookInLeft, Target::EyeLookInRight)
    }

    pub fn look_out(side: Side) -> Target {
        Self::sided(side, Target::EyeLookOutLeft, Target::EyeLookOutRight)
    }

    pub fn eye_squint(side: Side) -> Target {
        Self::sided(side, Target::EyeSquintLeft, Target::EyeSquintRight)
    }

    pub fn cheek_squint(side: Side) -> Target {
        Self::sided(side, Target::CheekSquintLeft, Target::CheekSquintRight)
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
    /// 1 on the tongue, 0 elsewhere.
    pub tongue: f32,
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
            tongue: 0.0,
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
        let sided = |left, right| Target::sided(side, left, right) as usize;
        let corner = anatomy.mouth_corners[side.index()];
        let to_corner = (p - corner).length();
        let cheek = gauss((p - anatomy.cheeks[side.index()]).length(), 0.018);
        // Its own half of the mouth, fading across the mid-line.
        let half = smoothstep(-0.004, 0.008, s * x_rel);

        let smile = gauss(to_corner, 0.0135);
        d[Target::smile(side) as usize] = Vec3::new(0.0028 * s, 0.0068, -0.0026) * smile
            + Vec3::new(0.0004 * s, 0.0024, 0.0010) * cheek;

        let stretch = gauss(to_corner, 0.015);
        d[sided(Target::MouthStretchLeft, Target::MouthStretchRight)] =
            Vec3::new(0.0048 * s, -0.0016, -0.0014) * stretch
                + Vec3::NEG_Y * (0.0018 * f.lip * lower * gauss(to_corner, 0.02));

        let inner = anatomy.brow_inner[side.index()];
        let outer = anatomy.brow_outer[side.index()];
        let mid = (inner + outer) * 0.5;
        d[Target::BrowInnerUp as usize] +=
            Vec3::new(0.0006 * s, 0.0042, 0.0) * gauss((p - inner).length(), 0.015);
        d[Target::brow_down(side) as usize] =
            Vec3::new(-0.0013 * s, -0.0032, 0.0007) * gauss((p - mid).length(), 0.02);
        d[sided(Target::BrowOuterUpLeft, Target::BrowOuterUpRight)] =
            Vec3::new(0.0, 0.0040, -0.0004) * gauss((p - outer).length(), 0.016);

        let eye = anatomy.eye(side).centre;
        let above_lid = eye + Vec3::new(0.0, 0.014, 0.011);
        d[Target::blink(side) as usize] =
            Vec3::NEG_Y * (0.0012 * gauss((p - above_lid).length(), 0.009));
        d[Target::wide(side) as usize] =
            Vec3::Y * (0.0010 * gauss((p - above_lid).length(), 0.011));

        d[Target::CheekPuff as usize] += f.normal * (0.0068 * cheek * (1.0 - f.mouth_area));

        // The corners: down for a frown, back and out into a dimple.
        d[sided(Target::MouthFrownLeft, Target::MouthFrownRight)] =
            Vec3::new(0.0008 * s, -0.0042, 0.0) * gauss(to_corner, 0.012);
        d[sided(Target::MouthDimpleLeft, Target::MouthDimpleRight)] =
            Vec3::new(0.0016 * s, 0.0004, -0.0024) * gauss(to_corner, 0.010);
        // One half of the lips: pressed back, the lower lip down, the upper lip up.
        let press = f.lip * half * gauss(to_corner, 0.022);
        d[sided(Target::MouthPressLeft, Target::MouthPressRight)] =
            Vec3::new(0.0, -0.0006 * f.upper, -0.0020) * press;
        d[sided(Target::MouthLowerDownLeft, Target::MouthLowerDownRight)] =
            Vec3::new(0.0, -0.0042, 0.0005) * (lower * half * (0.6 * f.lip + 0.4 * f.mouth_area));
        d[sided(Target::MouthUpperUpLeft, Target::MouthUpperUpRight)] =
            Vec3::new(0.0, 0.0036, -0.0004) * (upper * half * (0.6 * f.lip + 0.4 * f.mouth_area));

        // The cheek rises towards the eye; a squint lifts the skin under the lower lid.
        let cheek_top = anatomy.cheeks[side.index()] + Vec3::new(0.0, 0.012, 0.0);
        d[Target::cheek_squint(side) as usize] =
            Vec3::new(0.0, 0.0032, 0.0005) * gauss((p - cheek_top).length(), 0.015);
        let under_lid = eye + Vec3::new(0.0, -0.013, 0.011);
        d[Target::eye_squint(side) as usize] =
            Vec3::new(0.0, 0.0016, 0.0002) * gauss((p - under_lid).length(), 0.008);

        // The nose wing pulled up (and the skin beside it).
        let wing = anatomy.nose_wings[side.index()];
        d[sided(Target::NoseSneerLeft, Target::NoseSneerRight)] =
            Vec3::new(0.0004 * s, 0.0032, -0.0006) * gauss((p - wing).length(), 0.009);
    }

    // The jaw shifted forward or sideways, with what it carries.
    d[Target::JawForward as usize] = Vec3::Z * (0.0045 * f.jaw);
    d[Target::JawLeft as usize] = Vec3::X * (0.0045 * f.jaw);
    d[Target::JawRight as usize] = Vec3::NEG_X * (0.0045 * f.jaw);
    // The whole mouth shifted sideways.
    d[Target::MouthLeft as usize] = Vec3::X * (0.0042 * f.mouth_area);
    d[Target::MouthRight as usize] = Vec3::NEG_X * (0.0042 * f.mouth_area);
    // A lip rolled in over the teeth; a lip pushed up (the lower one with the chin).
    d[Target::MouthRollLower as usize] = Vec3::new(0.0, 0.0016, -0.0032) * (f.lip * lower);
    d[Target::MouthRollUpper as usize] = Vec3::new(0.0, -0.0016, -0.0032) * (f.lip * upper);
    d[Target::MouthShrugLower as usize] =
        Vec3::new(0.0, 0.0030, 0.0008) * (lower * f.mouth_area.max(0.5 * f.lip));
    d[Target::MouthShrugUpper as usize] =
        Vec3::new(0.0, 0.0026, 0.0004) * (upper * f.mouth_area.max(0.5 * f.lip));
    // The tongue slides out over the lower lip, which gives way a little.
    d[Target::TongueOut as usize] =
        Vec3::new(0.0, -0.0035, 0.022) * f.tongue + Vec3::NEG_Y * (0.0015 * f.lip * lower);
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
