//! Eyeballs, eyelids, eyelashes and eyebrows.
//!
//! The lids are thin shells concentric with the eyeball, so a rotation about the eye centre (the
//! Eyelid joint) or a change of elevation (the blink morphs) slides them over the eye without
//! ever cutting into it; where they leave the skin reads as the lid crease.

use std::f32::consts::{FRAC_PI_2, PI, TAU};

use glam::{Vec2, Vec3};

use crate::anatomy::{
    Anatomy, EyePlacement, LID_RADIUS, MouthChart, Side, lift_above_skin, skin_point_towards,
};
use crate::expressions::{Deltas, FacePoint, TARGET_COUNT, Target, face_deltas, mix_visemes};
use crate::model::{Influences, Joint, Material, Primitive, grid_indices};
use crate::shape::{lerp, smoothstep};
use crate::tube::{lens_tube, sections_along};

/// Angle (from straight ahead, towards the outer side) of the eye corners.
const CORNER: f32 = 46.0 * PI / 180.0;
/// How far round the eye the lid shells reach sideways and over the top/bottom.
const LID_SPAN: f32 = 82.0 * PI / 180.0;
const LID_TOP: f32 = 112.0 * PI / 180.0;
/// How far the lower lid rises in a blink, and the upper lid's overlap over it when closed.
const BLINK_LOWER_RISE: f32 = 4.0 * PI / 180.0;
const BLINK_OVERLAP: f32 = 2.0 * PI / 180.0;
/// Radius of the lids' rolled inner edge, just above the eyeball.
const LID_INNER_RADIUS: f32 = crate::anatomy::EYE_RADIUS + 0.00025;
/// Extent of the iris seen from the eye centre (the texture paints it).
pub const EYE_SPAN: f32 = 128.0 * PI / 180.0;

fn deg(d: f32) -> f32 {
    d * PI / 180.0
}

/// Lid-edge elevations at `t` = angle / CORNER (positive towards the outer corner).
fn upper_edge(t: f32) -> f32 {
    let corner = deg(-3.0) + deg(2.5) * t.clamp(-1.0, 1.0);
    if t.abs() < 1.0 {
        corner + deg(31.0) * (1.0 - t * t).powf(0.55) * (1.0 - 0.10 * t)
    } else {
        corner - deg(8.0) * (t.abs() - 1.0)
    }
}

fn lower_edge(t: f32) -> f32 {
    let corner = deg(-3.0) + deg(2.5) * t.clamp(-1.0, 1.0);
    if t.abs() < 1.0 {
        corner - deg(25.0) * (1.0 - t * t).powf(0.85)
    } else {
        corner + deg(8.0) * (t.abs() - 1.0)
    }
}

/// 1 in the middle of the lid, 0 at and beyond the corners.
fn bell(t: f32) -> f32 {
    (1.0 - t * t).max(0.0)
}

/// Unit direction from the eye centre at horizontal angle `a` (positive towards the outer
/// corner) and elevation `e`.
fn eye_direction(side: Side, a: f32, e: f32) -> Vec3 {
    Vec3::new(side.sign() * a.sin() * e.cos(), e.sin(), a.cos() * e.cos())
}

/// Inverse of `eye_direction`: (angle, elevation, radius) of `p` around the eye.
fn eye_coordinates(eye: &EyePlacement, p: Vec3) -> (f32, f32, f32) {
    let v = p - eye.centre;
    let r = v.length();
    (
        (eye.side.sign() * v.x).atan2(v.z),
        (v.y / r).clamp(-1.0, 1.0).asin(),
        r,
    )
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Lid {
    Upper,
    Lower,
}

/// Angle and elevation change `(da, de)` of a point of `lid` at angle `a` for one target at
/// full weight: the lids follow the eye's gaze, close in a blink, open wide, narrow in a squint.
fn lid_change(lid: Lid, side: Side, target: Target, a: f32) -> (f32, f32) {
    let t = a / CORNER;
    let up = |degrees: f32| (0.0, deg(degrees) * bell(t));
    let sideways = |degrees: f32| (deg(degrees) * bell(t), 0.0);
    match lid {
        Lid::Upper if target == Target::blink(side) => {
            let closed_lower = lower_edge(t) + BLINK_LOWER_RISE * bell(t);
            (
                0.0,
                -(upper_edge(t) - closed_lower + BLINK_OVERLAP).max(BLINK_OVERLAP),
            )
        }
        Lid::Upper if target == Target::wide(side) => up(9.0),
        Lid::Upper if target == Target::brow_down(side) => up(-5.0),
        Lid::Upper if target == Target::look_up(side) => up(7.0),
        Lid::Upper if target == Target::look_down(side) => up(-10.0),
        Lid::Upper if target == Target::eye_squint(side) => up(-3.0),
        Lid::Lower if target == Target::blink(side) => (0.0, BLINK_LOWER_RISE * bell(t)),
        Lid::Lower if target == Target::wide(side) => up(-4.0),
        Lid::Lower if target == Target::look_up(side) => up(3.0),
        Lid::Lower if target == Target::look_down(side) => up(-5.0),
        Lid::Lower if target == Target::eye_squint(side) => up(8.0),
        // A smile or a squinting cheek pushes the cheek up into the lower lid.
        Lid::Lower if target == Target::smile(side) => up(5.0),
        Lid::Lower if target == Target::cheek_squint(side) => up(4.0),
        // Both lids drift a little with the eye looking in (to the nose) or out.
        _ if target == Target::look_out(side) => sideways(4.0),
        _ if target == Target::look_in(side) => sideways(-4.0),
        _ => (0.0, 0.0),
    }
}

/// Morph deltas of a point riding on a lid (the lid itself or its lashes).
fn lid_deltas(eye: &EyePlacement, lid: Lid, p: Vec3) -> Deltas {
    let (a, e, r) = eye_coordinates(eye, p);
    let mut d = [Vec3::ZERO; TARGET_COUNT];
    for target in Target::ALL {
        let (da, de) = lid_change(lid, eye.side, target, a);
        if da != 0.0 || de != 0.0 {
            d[target as usize] = eye.centre + eye_direction(eye.side, a + da, e + de) * r - p;
        }
    }
    mix_visemes(&mut d);
    d
}

fn eyelid_joint(side: Side) -> Joint {
    match side {
        Side::Left => Joint::LeftEyelid,
        Side::Right => Joint::RightEyelid,
    }
}

fn eye_joint(side: Side) -> Joint {
    match side {
        Side::Left => Joint::LeftEye,
        Side::Right => Joint::RightEye,
    }
}

/// An eyeball: a sphere open at the back (inside the head), its pole looking forward; the UV
/// map is polar around the pole so the texture's centre is the pupil.
pub fn eyeball(eye: &EyePlacement) -> Primitive {
    const AROUND: usize = 32;
    const RINGS: usize = 16;
    let mut prim = Primitive::new(Material::Eye);
    let mut push = |unit: Vec3, uv: Vec2| {
        prim.positions.push(eye.centre + unit * eye.radius);
        prim.normals.push(unit);
        prim.uvs.push(uv);
        prim.influences.push(Influences::rigid(eye_joint(eye.side)));
    };
    push(Vec3::Z, Vec2::splat(0.5));
    for ring in 1..=RINGS {
        let polar = EYE_SPAN * ring as f32 / RINGS as f32;
        let texture_radius = 0.5 * (polar / EYE_SPAN).sqrt();
        for k in 0..AROUND {
            let azimuth = TAU * k as f32 / AROUND as f32;
            let (sin, cos) = azimuth.sin_cos();
            let unit = Vec3::new(polar.sin() * cos, polar.sin() * sin, polar.cos());
            push(
                unit,
                Vec2::new(0.5 + texture_radius * cos, 0.5 - texture_radius * sin),
            );
        }
    }
    prim.indices = crate::model::fan_indices(1, AROUND, 0);
    prim.indices.extend(grid_indices(1, RINGS, AROUND, true));
    prim.orient_to_normals();
    prim
}

/// Elevation offsets (from the edge) and radius offsets (from the shell) of the lid rows: the
/// first three roll the edge over so the lid has thickness, the rest cover the eyeball.
fn lid_rows(lid: Lid) -> Vec<(f32, f32)> {
    let mut rows = vec![
        (deg(3.0), LID_INNER_RADIUS - LID_RADIUS),
        (0.0, -0.0005),
        (deg(2.0), 0.0),
    ];
    let first = deg(2.0);
    let span = LID_TOP - deg(20.0);
    for k in 1..=9 {
        let u = k as f32 / 9.0;
        rows.push((first + span * u * u, 0.0));
    }
    if lid == Lid::Lower {
        for row in &mut rows {
            row.0 = -row.0;
        }
    }
    rows
}

fn lid(anatomy: &Anatomy, eye: &EyePlacement, lid: Lid) -> Primitive {
    const COLUMNS: usize = 27;
    let shell = LID_RADIUS;
    let rows = lid_rows(lid);
    let mut prim = Primitive::new(Material::Skin);
    let joint = match lid {
        Lid::Upper => eyelid_joint(eye.side),
        Lid::Lower => Joint::Head,
    };
    for &(de, dr) in &rows {
        for c in 0..COLUMNS {
            let a = lerp(-LID_SPAN, LID_SPAN, c as f32 / (COLUMNS - 1) as f32);
            let t = a / CORNER;
            let edge = match lid {
                Lid::Upper => upper_edge(t),
                Lid::Lower => lower_edge(t),
            };
            let e = (edge + de).clamp(-LID_TOP, LID_TOP);
            let unit = eye_direction(eye.side, a, e);
            let p = eye.centre + unit * (shell + dr);
            // The rolled edge faces the opening; the rest faces away from the eye.
            let towards_opening = match lid {
                Lid::Upper => -eye_direction(eye.side, a, e + FRAC_PI_2),
                Lid::Lower => eye_direction(eye.side, a, e + FRAC_PI_2),
            };
            let facing = if dr < -0.0004 {
                towards_opening + unit * 0.3
            } else {
                unit
            };
            prim.positions.push(p);
            prim.normals.push(facing.normalize());
            prim.uvs.push(skin_uv_behind(anatomy, p));
            prim.influences.push(Influences::rigid(joint));
            prim.morphs.push(lid_deltas(eye, lid, p));
        }
    }
    prim.indices = grid_indices(0, rows.len(), COLUMNS, false);
    prim.orient_to_normals();
    prim.compute_normals();
    // Away from its edge the lower lid takes on the normals of the skin around it, so it shades
    // like the face instead of showing as a disc where it leaves the skin. (The upper lid keeps
    // its own: the Eyelid joint rotates it, normals included, into view.)
    if lid == Lid::Lower {
        for (r, &(de, _)) in rows.iter().enumerate() {
            let blend = 0.9 * smoothstep(deg(3.0), deg(20.0), de.abs());
            for i in r * COLUMNS..(r + 1) * COLUMNS {
                let skin = crate::anatomy::head_normal(prim.positions[i]);
                prim.normals[i] = prim.normals[i].lerp(skin, blend).normalize();
            }
        }
    }
    prim
}

/// The skin texture's coordinates behind a point near the skin, so parts lying on the face
/// (lids, brows) share its colouring.
fn skin_uv_behind(anatomy: &Anatomy, p: Vec3) -> Vec2 {
    MouthChart::uv(anatomy.chart.project(p))
}

/// The upper lash line: a tapered band along the lid edge ending in a flick at the outer corner.
fn lashes(eye: &EyePlacement) -> Primitive {
    const SAMPLES: usize = 30;
    let shell = LID_RADIUS + 0.00035;
    let start = -0.92;
    let end = 1.22;
    let points: Vec<Vec3> = (0..=SAMPLES)
        .map(|i| {
            let t = lerp(start, end, i as f32 / SAMPLES as f32);
            let (e, lift) = if t <= 1.0 {
                (upper_edge(t) + deg(1.6) + deg(1.4) * ((t + 1.0) * 0.5), 0.0)
            } else {
                let w = t - 1.0;
                (upper_edge(1.0) + deg(3.0) + deg(55.0) * w, 0.004 * w)
            };
            let unit = eye_direction(eye.side, t * CORNER, e);
            lift_above_skin(eye.centre + unit * (shell + lift), 0.0004)
        })
        .collect();
    let sections = sections_along(
        &points,
        |i| (points[i] - eye.centre).normalize(),
        |u| {
            let width = lerp(0.0005, 0.0012, u) * smoothstep(0.0, 0.12, u).sqrt();
            let flick = 1.0 - 0.65 * smoothstep(0.75, 1.0, u);
            (width * flick + 0.00012, 0.00028)
        },
    );
    let tip = *points.last().expect("lash points");
    lens_tube(&sections, tip, 6, 0.0).into_primitive(
        Material::Lash,
        eyelid_joint(eye.side),
        |_, _| Vec2::ZERO,
        Some(&|p, _| lid_deltas(eye, Lid::Upper, p)),
    )
}

fn brow(anatomy: &Anatomy, side: Side) -> Primitive {
    const SAMPLES: usize = 16;
    let inner = anatomy.brow_inner[side.index()];
    let outer = anatomy.brow_outer[side.index()];
    let points: Vec<Vec3> = (0..=SAMPLES)
        .map(|i| {
            let t = i as f32 / SAMPLES as f32;
            let arch = 0.0038 * (PI * t.powf(0.85)).sin();
            let guide = inner.lerp(outer, t) + Vec3::Y * arch + Vec3::Z * 0.02;
            lift_above_skin(skin_point_towards(guide), 0.0008)
        })
        .collect();
    let sections = sections_along(
        &points,
        |i| crate::anatomy::head_normal(points[i]),
        |t| {
            let width = 0.0024 * smoothstep(-0.05, 0.12, t).sqrt() * (1.0 - 0.6 * t);
            (width, 0.0005)
        },
    );
    let tip = *points.last().expect("brow points");
    lens_tube(&sections, tip, 6, 0.0).into_primitive(
        Material::Brow,
        Joint::Head,
        |_, _| Vec2::ZERO,
        Some(&|p, n| face_deltas(anatomy, &FacePoint::rigid(p, n, 0.0))),
    )
}

pub struct EyeParts {
    pub eyeballs: Primitive,
    /// Both lids of both eyes (skin material).
    pub lids: Primitive,
    pub lashes: Primitive,
    pub brows: Primitive,
}

pub fn build(anatomy: &Anatomy) -> EyeParts {
    let mut parts = EyeParts {
        eyeballs: Primitive::new(Material::Eye),
        lids: Primitive::new(Material::Skin),
        lashes: Primitive::new(Material::Lash),
        brows: Primitive::new(Material::Brow),
    };
    for eye in &anatomy.eyes {
        parts.eyeballs.append(eyeball(eye));
        parts.lids.append(lid(anatomy, eye, Lid::Upper));
        parts.lids.append(lid(anatomy, eye, Lid::Lower));
        parts.lashes.append(lashes(eye));
        parts.brows.append(brow(anatomy, eye.side));
    }
    parts
}
