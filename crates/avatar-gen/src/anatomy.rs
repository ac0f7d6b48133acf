//! Proportions of the avatar: the implicit head surface and the landmarks every part and every
//! deformation is placed from (metres, +Y up, the avatar faces +Z, its left is +X).

use std::f32::consts::TAU;

use glam::{Vec2, Vec3};

use crate::shape::{
    capsule, ellipsoid, gradient_normal, lerp, outer_crossing, smax, smin, smoothstep,
};

/// Centre of the cranium; rays from here sample the skin.
pub const HEAD_CENTRE: Vec3 = Vec3::new(0.0, 1.60, 0.0);
pub const EYE_RADIUS: f32 = 0.0195;
/// Radius of the eyelid shells, a little above the eyeball.
pub const LID_RADIUS: f32 = EYE_RADIUS + 0.0011;
/// How far the eyeball centre sits behind the skin that would cover it.
const EYE_DEPTH: f32 = 0.0146;
const EYE_OFFSET: Vec2 = Vec2::new(0.0305, -0.0125);
const MOUTH_OFFSET_Y: f32 = -0.0650;
pub const MOUTH_HALF_WIDTH: f32 = 0.0162;
/// Jaw hinge (temporomandibular joints) on the mid-plane, relative to the head centre.
const JAW_PIVOT_OFFSET: Vec3 = Vec3::new(0.0, -0.026, -0.004);

/// Avatar's own sides: `Left` is +X.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    Left,
    Right,
}

impl Side {
    pub const BOTH: [Side; 2] = [Side::Left, Side::Right];

    /// +1 for the left (+X) side, −1 for the right.
    pub fn sign(self) -> f32 {
        match self {
            Side::Left => 1.0,
            Side::Right => -1.0,
        }
    }

    pub fn index(self) -> usize {
        match self {
            Side::Left => 0,
            Side::Right => 1,
        }
    }
}

/// The skin of the head (without neck) as an implicit surface: negative inside.
pub fn head_field(p: Vec3) -> f32 {
    let q = p - HEAD_CENTRE;
    let mirrored = Vec3::new(q.x.abs(), q.y, q.z);
    let cranium = ellipsoid(
        q,
        Vec3::new(0.0, 0.021, -0.013),
        Vec3::new(0.077, 0.094, 0.091),
    );
    // The lower face narrows towards a small, soft chin.
    let taper = lerp(1.0, 0.52, smoothstep(-0.010, -0.088, q.y));
    let face = ellipsoid(
        Vec3::new(q.x / taper, q.y, q.z),
        Vec3::new(0.0, -0.026, 0.016),
        Vec3::new(0.067, 0.062, 0.064),
    );
    let chin = ellipsoid(
        q,
        Vec3::new(0.0, -0.080, 0.047),
        Vec3::new(0.018, 0.014, 0.020),
    );
    let cheek = ellipsoid(
        mirrored,
        Vec3::new(0.036, -0.040, 0.043),
        Vec3::new(0.029, 0.024, 0.030),
    );
    let nose = capsule(
        q,
        Vec3::new(0.0, -0.022, 0.073),
        Vec3::new(0.0, -0.037, 0.0805),
        0.0025,
        0.0048,
    );
    let upper_lip = ellipsoid(
        q,
        Vec3::new(0.0, -0.0600, 0.0705),
        Vec3::new(0.014, 0.0045, 0.0075),
    );
    let lower_lip = ellipsoid(
        q,
        Vec3::new(0.0, -0.0690, 0.0670),
        Vec3::new(0.012, 0.0050, 0.0075),
    );
    let ear = ellipsoid(
        mirrored,
        Vec3::new(0.073, -0.012, -0.012),
        Vec3::new(0.011, 0.025, 0.015),
    );
    let mut d = smin(cranium, face, 0.045);
    d = smin(d, chin, 0.035);
    d = smin(d, cheek, 0.022);
    d = smin(d, nose, 0.009);
    d = smin(d, upper_lip, 0.005);
    d = smin(d, lower_lip, 0.005);
    d = smin(d, ear, 0.008);
    // A shallow groove under the lower lip gives the chin its shape.
    let groove = ellipsoid(
        q,
        Vec3::new(0.0, -0.0765, 0.077),
        Vec3::new(0.011, 0.0032, 0.006),
    );
    smax(d, -groove, 0.004)
}

/// Eyeball centres, left (+X) first: behind the face, so the eye bulges just a little.
fn eye_centres() -> [Vec3; 2] {
    Side::BOTH.map(|side| {
        let front = outer_crossing(
            &head_field,
            HEAD_CENTRE + Vec3::new(side.sign() * EYE_OFFSET.x, EYE_OFFSET.y, 0.0),
            Vec3::Z,
            0.2,
        );
        front - Vec3::Z * EYE_DEPTH
    })
}

pub fn head_normal(p: Vec3) -> Vec3 {
    gradient_normal(&head_field, p)
}

/// Where the ray from the head centre towards `p` leaves the skin.
pub fn skin_point_towards(p: Vec3) -> Vec3 {
    let dir = (p - HEAD_CENTRE).normalize();
    outer_crossing(&head_field, HEAD_CENTRE, dir, 0.2)
}

/// Moves `p` outwards along the skin normal until it is at least `clearance` outside the skin.
pub fn lift_above_skin(mut p: Vec3, clearance: f32) -> Vec3 {
    for _ in 0..64 {
        let d = head_field(p);
        if d >= clearance {
            break;
        }
        p += head_normal(p) * (clearance - d).max(1e-4);
    }
    p
}

/// Azimuthal-equidistant coordinates around the mouth: every skin vertex of the head is a point
/// `q` (radians) of this chart, mapped to a ray from the head centre. Rings of confocal ellipses
/// around the mouth slit give the lips concentric loops and fine detail where the face moves.
pub struct MouthChart {
    pub axis: Vec3,
    pub right: Vec3,
    pub up: Vec3,
    /// Half the mouth width, in chart radians: the foci of the elliptic rings.
    pub focus: f32,
}

impl MouthChart {
    fn new() -> Self {
        let axis = Vec3::new(0.0, MOUTH_OFFSET_Y, 0.08).normalize();
        let right = Vec3::X;
        let up = axis.cross(right);
        let mouth = outer_crossing(&head_field, HEAD_CENTRE, axis, 0.2);
        MouthChart {
            axis,
            right,
            up,
            focus: MOUTH_HALF_WIDTH / (mouth - HEAD_CENTRE).length(),
        }
    }

    pub fn direction(&self, q: Vec2) -> Vec3 {
        let t = q.length();
        if t < 1e-9 {
            return self.axis;
        }
        let tangent = (self.right * q.x + self.up * q.y) / t;
        (self.axis * t.cos() + tangent * t.sin()).normalize()
    }

    /// Chart coordinates of the direction from the head centre to `p` (inverse of `direction`).
    pub fn project(&self, p: Vec3) -> Vec2 {
        let d = (p - HEAD_CENTRE).normalize();
        let t = d.dot(self.axis).clamp(-1.0, 1.0).acos();
        let planar = Vec2::new(d.dot(self.right), d.dot(self.up));
        if planar.length() < 1e-9 {
            return Vec2::ZERO;
        }
        planar.normalize() * t
    }

    /// Skin texture coordinates of chart point `q`: the whole sphere of directions maps into a
    /// disc of the texture (the face in its middle).
    pub fn uv(q: Vec2) -> Vec2 {
        Vec2::new(0.5 + q.x / TAU, 0.5 - q.y / TAU)
    }

    /// Inverse of `uv`.
    pub fn from_uv(uv: Vec2) -> Vec2 {
        Vec2::new((uv.x - 0.5) * TAU, (0.5 - uv.y) * TAU)
    }

    /// The skin point for chart coordinates `q`.
    pub fn skin_point(&self, q: Vec2) -> Vec3 {
        outer_crossing(&head_field, HEAD_CENTRE, self.direction(q), 0.2)
    }

    /// Upward bend of the mouth line (chart radians) at horizontal chart position `x` and ring
    /// size `s`: the resting mouth has slightly raised corners, a gentle smile.
    pub fn smile_bend(&self, x: f32, s: f32) -> f32 {
        let u = (x / self.focus).clamp(-1.3, 1.3);
        0.11 * self.focus * u * u * (-(s / (2.4 * self.focus)).powi(2)).exp()
    }
}

/// One eye: the eyeball centre is also the pivot of the eye and eyelid joints.
#[derive(Debug, Clone, Copy)]
pub struct EyePlacement {
    pub side: Side,
    pub centre: Vec3,
    pub radius: f32,
}

pub struct Anatomy {
    pub chart: MouthChart,
    pub eyes: [EyePlacement; 2],
    /// Middle of the mouth line, on the skin.
    pub mouth: Vec3,
    /// Mouth corners, left (+X) first.
    pub mouth_corners: [Vec3; 2],
    pub jaw_pivot: Vec3,
    /// Centres of the cheeks' roundest part, left first.
    pub cheeks: [Vec3; 2],
    /// Inner and outer ends of each brow, on the skin, left first.
    pub brow_inner: [Vec3; 2],
    pub brow_outer: [Vec3; 2],
    /// The nose wings (alae), on the skin, left first.
    pub nose_wings: [Vec3; 2],
}

impl Anatomy {
    pub fn new() -> Self {
        let chart = MouthChart::new();
        let centres = eye_centres();
        let eyes = Side::BOTH.map(|side| EyePlacement {
            side,
            centre: centres[side.index()],
            radius: EYE_RADIUS,
        });
        let mouth = chart.skin_point(Vec2::ZERO);
        let mouth_corners = Side::BOTH.map(|side| {
            let x = side.sign() * chart.focus;
            chart.skin_point(Vec2::new(x, chart.smile_bend(x, chart.focus)))
        });
        let on_skin = |side: Side, offset: Vec3| {
            skin_point_towards(HEAD_CENTRE + Vec3::new(side.sign() * offset.x, offset.y, offset.z))
        };
        Anatomy {
            eyes,
            mouth,
            mouth_corners,
            jaw_pivot: HEAD_CENTRE + JAW_PIVOT_OFFSET,
            cheeks: Side::BOTH.map(|s| on_skin(s, Vec3::new(0.040, -0.043, 0.06))),
            brow_inner: Side::BOTH.map(|s| on_skin(s, Vec3::new(0.011, 0.0105, 0.08))),
            brow_outer: Side::BOTH.map(|s| on_skin(s, Vec3::new(0.052, 0.0075, 0.06))),
            nose_wings: Side::BOTH.map(|s| on_skin(s, Vec3::new(0.0115, -0.0345, 0.075))),
            chart,
        }
    }

    pub fn eye(&self, side: Side) -> &EyePlacement {
        &self.eyes[side.index()]
    }

    /// `p` after the jaw has opened by `angle` radians (rotation about the hinge's X axis).
    pub fn jaw_rotated(&self, p: Vec3, angle: f32) -> Vec3 {
        let q = glam::Quat::from_rotation_x(angle);
        self.jaw_pivot + q * (p - self.jaw_pivot)
    }

    /// How much the jaw carries a point of the face, judged by position alone: points below the
    /// line from the hinge to the mouth and in front of the ears.
    pub fn jaw_share(&self, p: Vec3) -> f32 {
        let to_mouth = self.mouth - self.jaw_pivot;
        let to_p = p - self.jaw_pivot;
        let angle = |v: Vec3| v.y.atan2(v.z);
        let below = angle(to_mouth) - angle(to_p);
        // Tight near the lips, broad towards the cheeks, so the corners stretch smoothly.
        let lateral = ((p.x - self.mouth.x).abs() - MOUTH_HALF_WIDTH).max(0.0);
        let spread = lerp(0.06, 0.30, smoothstep(0.0, 0.035, lateral));
        // Nothing behind the hinge or as far out as the ears.
        let front = smoothstep(-0.025, 0.03, to_p.z) * smoothstep(0.072, 0.055, p.x.abs());
        smoothstep(-0.2 * spread, spread, below) * front
    }
}

impl Default for Anatomy {
    fn default() -> Self {
        Self::new()
    }
}
