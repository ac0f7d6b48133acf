//! Hair: a cap that follows the skull, a continuous sheet for the back of the bob, and pointed
//! locks draped over the cap (the fringe, side locks framing the face, an ahoge on the crown).

use std::f32::consts::TAU;

use glam::{Vec2, Vec3};

use crate::anatomy::{HEAD_CENTRE, head_field};
use crate::body::body_field;
use crate::drape::{DrapeSpec, drape, resample};
use crate::model::{
    Influences, Joint, JointIndex, Material, Primitive, Skeleton, Strand, StrandKind, chain_points,
    fan_indices, grid_indices,
};
use crate::shape::{gradient_normal, lerp, outer_crossing, smoothstep};
use crate::tube::{lens_tube, sections_along};

/// World heights the hair texture's v runs between.
pub const HAIR_TOP: f32 = 1.75;
pub const HAIR_BOTTOM: f32 = 1.34;
const CAP_CENTRE: Vec3 = Vec3::new(HEAD_CENTRE.x, HEAD_CENTRE.y + 0.012, HEAD_CENTRE.z - 0.012);
const CAP_THICKNESS: f32 = 0.0125;
/// Locks bend across their width to about the head's roundness.
const HEAD_CURVATURE: f32 = 1.0 / 0.085;

fn height_v(y: f32) -> f32 {
    ((HAIR_TOP - y) / (HAIR_TOP - HAIR_BOTTOM)).clamp(0.0, 1.0)
}

/// What hair rests on: the head and everything below it.
fn support_field(p: Vec3) -> f32 {
    head_field(p).min(body_field(p))
}

fn cap_direction(polar: f32, azimuth: f32) -> Vec3 {
    Vec3::new(
        polar.sin() * azimuth.sin(),
        polar.cos(),
        polar.sin() * azimuth.cos(),
    )
}

/// Polar angle (from straight up) of the hairline at `azimuth` (0 = front): high on the
/// forehead, above the ears at the sides, low at the nape.
fn hairline(azimuth: f32) -> f32 {
    let back = 0.5 - 0.5 * azimuth.cos();
    (52.0 + 72.0 * back.powf(1.25)).to_radians()
}

fn cap_thickness(polar: f32, azimuth: f32) -> f32 {
    let edge = hairline(azimuth);
    CAP_THICKNESS * smoothstep(edge, edge - 0.35, polar) - 0.0012
}

pub fn cap_point(polar: f32, azimuth: f32) -> Vec3 {
    let thickness = cap_thickness(polar, azimuth);
    outer_crossing(
        &|p| head_field(p) - thickness,
        CAP_CENTRE,
        cap_direction(polar, azimuth),
        0.25,
    )
}

/// Outward normal of the hair cap near `p`.
pub fn cap_normal(p: Vec3) -> Vec3 {
    gradient_normal(&head_field, p)
}

fn cap() -> Primitive {
    const AROUND: usize = 64;
    const ROWS: usize = 18;
    let mut prim = Primitive::new(Material::Hair);
    let mut push = |p: Vec3| {
        prim.positions.push(p);
        prim.normals.push(cap_normal(p));
        prim.uvs.push(Vec2::new(0.5, height_v(p.y)));
        prim.influences.push(Influences::rigid(Joint::Head));
    };
    push(cap_point(0.0, 0.0));
    for r in 1..=ROWS {
        for k in 0..AROUND {
            let azimuth = TAU * k as f32 / AROUND as f32;
            let polar = hairline(azimuth) * (r as f32 / ROWS as f32).powf(0.85);
            push(cap_point(polar, azimuth));
        }
    }
    prim.indices = fan_indices(1, AROUND, 0);
    prim.indices.extend(grid_indices(1, ROWS, AROUND, true));
    prim.orient_to_normals();
    prim
}

/// One lock: where it grows (degrees on the cap), how low its tip hangs and how wide it is.
struct Lock {
    polar: f32,
    azimuth: f32,
    tip_y: f32,
    width: f32,
    /// Clearance above the head at the root and at the tip.
    lift: (f32, f32),
    sweep: Vec3,
}

/// Horizontal unit vector pointing away from the head's axis at `azimuth` degrees.
fn outward(azimuth: f32) -> Vec3 {
    let a = azimuth.to_radians();
    Vec3::new(a.sin(), 0.0, a.cos())
}

fn locks() -> Vec<Lock> {
    let mut locks = Vec::new();
    // Fringe: uneven pointed bangs, the middle ones swept a little towards the avatar's right.
    let fringe_tips = [
        1.590, 1.608, 1.620, 1.612, 1.618, 1.610, 1.621, 1.606, 1.588,
    ];
    for (i, &tip_y) in fringe_tips.iter().enumerate() {
        let u = i as f32 / (fringe_tips.len() - 1) as f32 * 2.0 - 1.0;
        locks.push(Lock {
            polar: 18.0,
            azimuth: 56.0 * u,
            tip_y,
            width: 0.046 - 0.006 * u.abs(),
            lift: (CAP_THICKNESS + 0.0012, 0.0045),
            sweep: Vec3::new(-0.12 * (1.0 - u.abs()), 0.0, 0.0),
        });
    }
    // Side locks framing the face, in front of the ears.
    for side in [1.0_f32, -1.0] {
        for (azimuth, tip_y, width) in [(70.0, 1.478, 0.036), (86.0, 1.462, 0.042)] {
            locks.push(Lock {
                polar: 34.0,
                azimuth: side * azimuth,
                tip_y,
                width,
                lift: (CAP_THICKNESS + 0.0012, 0.0055),
                sweep: Vec3::new(0.0, 0.0, 0.06) - outward(side * azimuth) * 0.03,
            });
        }
    }
    locks
}

/// The centre line of a lock, `samples` points from root to tip.
fn lock_path(spec: &Lock, samples: usize) -> Vec<Vec3> {
    // Roots start inside the cap and rise out of it, so no lock shows a cut end.
    const ROOT_SINK: f32 = 0.003;
    let polar = spec.polar.to_radians();
    let azimuth = spec.azimuth.to_radians();
    let root = cap_point(polar, azimuth);
    let along_meridian = Vec3::new(
        polar.cos() * azimuth.sin(),
        -polar.sin(),
        polar.cos() * azimuth.cos(),
    );
    let drape_spec = DrapeSpec {
        start: root - cap_normal(root) * ROOT_SINK,
        direction: along_meridian,
        stiffness: 0.9,
        stop_below: spec.tip_y,
        max_length: 0.35,
        sweep: spec.sweep,
    };
    let path = drape(&support_field, &drape_spec, |progress| {
        let rise = smoothstep(0.0, 0.12, progress);
        lerp(spec.lift.0 - ROOT_SINK, spec.lift.0, rise)
            + (spec.lift.1 - spec.lift.0) * smoothstep(0.3, 1.0, progress)
    });
    resample(&path, samples)
}

/// Which way is "out" for hair at `p`: between the support's normal and straight out from the
/// head, smooth where a lock passes from one surface to another.
fn hair_normal(p: Vec3) -> Vec3 {
    (gradient_normal(&support_field, p) + (p - CAP_CENTRE).normalize()).normalize()
}

/// Joints along each swinging lock, root and tail included.
const LOCK_JOINTS: usize = 5;
const AHOGE_JOINTS: usize = 4;

fn lock(spec: &Lock, skeleton: &mut Skeleton, name: &str, kind: StrandKind) -> (Primitive, Strand) {
    let points = lock_path(spec, 17);
    let joints = skeleton.add_chain(name, Joint::Head, &chain_points(&points, LOCK_JOINTS));
    let prim = strand(&points, spec.width, HEAD_CURVATURE, &joints, |i| {
        hair_normal(points[i])
    });
    (prim, Strand { kind, joints })
}

/// The back of the bob as one continuous sheet of hair from the crown to the nape: its lower
/// edge zig-zags into pointed clumps and curls in under the nape. (Separate wide locks here
/// overlap each other in jagged seams.)
fn back_curtain() -> Primitive {
    const COLUMNS: usize = 41;
    const ROWS: usize = 17;
    const CLUMPS: f32 = 8.0;
    const THICKNESS: f32 = 0.003;
    let mut prim = Primitive::new(Material::Hair);
    let mut inner = Vec::new();
    for c in 0..COLUMNS {
        let u = c as f32 / (COLUMNS - 1) as f32;
        let azimuth = lerp(96.0, 264.0, u);
        // 1 in the middle of a clump, 0 between clumps.
        let clump = 1.0 - (2.0 * (u * CLUMPS).fract() - 1.0).abs();
        let back = 0.5 - 0.5 * azimuth.to_radians().cos();
        let spec = Lock {
            polar: 26.0,
            azimuth,
            tip_y: 1.494 - 0.024 * clump.powf(1.5) * smoothstep(0.0, 0.4, back),
            width: 0.0,
            lift: (CAP_THICKNESS + 0.0015, 0.009),
            sweep: -outward(azimuth) * (0.25 * smoothstep(0.75, 1.0, back)),
        };
        for (r, p) in lock_path(&spec, ROWS).into_iter().enumerate() {
            let out = hair_normal(p);
            // The sheet thins to an edge at its tip.
            let thickness = THICKNESS * (1.0 - 0.8 * (r as f32 / (ROWS - 1) as f32));
            let uv = Vec2::new(0.5 + 0.5 * (1.0 - clump), height_v(p.y));
            prim.positions.push(p);
            prim.normals.push(out);
            prim.uvs.push(uv);
            inner.push((p - out * thickness, -out, uv));
        }
    }
    let per_side = (COLUMNS * ROWS) as u32;
    for (p, n, uv) in inner {
        prim.positions.push(p);
        prim.normals.push(n);
        prim.uvs.push(uv);
    }
    prim.influences = vec![Influences::rigid(Joint::Head); prim.positions.len()];
    // Columns run root to tip, so the grid's rows are the columns.
    prim.indices = grid_indices(0, COLUMNS, ROWS, false);
    prim.indices
        .extend(grid_indices(per_side, COLUMNS, ROWS, false));
    prim.orient_to_normals();
    // Close the tip edge and the two side edges between the outer and inner sheets.
    let at = |c: usize, r: usize| (c * ROWS + r) as u32;
    for c in 0..COLUMNS - 1 {
        let (a, b) = (at(c, ROWS - 1), at(c + 1, ROWS - 1));
        let down = prim.positions[a as usize] - prim.positions[at(c, ROWS - 2) as usize];
        prim.push_triangle_facing([a, b, b + per_side], down);
        prim.push_triangle_facing([a, b + per_side, a + per_side], down);
    }
    for (c, side) in [(0, -1.0_f32), (COLUMNS - 1, 1.0)] {
        for r in 0..ROWS - 1 {
            let (a, b) = (at(c, r), at(c, r + 1));
            let across = (prim.positions[at(c.min(COLUMNS - 2) + 1, r) as usize]
                - prim.positions[at(c.min(COLUMNS - 2), r) as usize])
                * side;
            prim.push_triangle_facing([a, b, b + per_side], across);
            prim.push_triangle_facing([a, b + per_side, a + per_side], across);
        }
    }
    prim.compute_normals();
    prim
}

/// A lock's tube along `points`: wide and flat, tapering to a point, skinned to `chain`.
fn strand(
    points: &[Vec3],
    width: f32,
    curvature: f32,
    chain: &[JointIndex],
    normal_at: impl Fn(usize) -> Vec3,
) -> Primitive {
    let sections = sections_along(points, normal_at, |u| {
        let taper = (1.0 - u.powf(2.2)).max(0.0).powf(0.8) * (0.5 + 0.5 * smoothstep(0.0, 0.2, u));
        (0.5 * width * taper.max(0.02), 0.0036 * (1.0 - 0.55 * u))
    });
    let tip = *points.last().expect("lock points");
    lens_tube(&sections, tip, 6, curvature).into_chain_primitive(
        Material::Hair,
        chain,
        |p, across| Vec2::new(across, height_v(p.y)),
    )
}

/// The single lock standing up from the crown and curling over to one side.
fn ahoge(skeleton: &mut Skeleton) -> (Primitive, Strand) {
    let root = cap_point(0.16, 0.5) - Vec3::Y * 0.002;
    let points: Vec<Vec3> = (0..=14)
        .map(|i| {
            let angle = i as f32 / 14.0 * 2.7;
            root + Vec3::new(
                0.016 * (1.0 - angle.cos()),
                0.030 * angle.sin(),
                0.002 * angle,
            )
        })
        .collect();
    let joints = skeleton.add_chain("Ahoge", Joint::Head, &chain_points(&points, AHOGE_JOINTS));
    let prim = strand(&points, 0.012, 0.0, &joints, |_| Vec3::Z);
    (
        prim,
        Strand {
            kind: StrandKind::Ahoge,
            joints,
        },
    )
}

/// The hair, and its strands that swing (each lock's own chain of joints under the Head).
pub fn build(skeleton: &mut Skeleton) -> (Primitive, Vec<Strand>) {
    let mut hair = cap();
    let mut strands = Vec::new();
    let (mut fringe, mut side) = (0, 0);
    for spec in locks() {
        let (name, kind) = if spec.polar < 25.0 {
            fringe += 1;
            (format!("Fringe{fringe}"), StrandKind::Fringe)
        } else {
            side += 1;
            let which = if spec.azimuth > 0.0 { "L" } else { "R" };
            (format!("SideLock{which}{side}"), StrandKind::SideLock)
        };
        let (prim, strand) = lock(&spec, skeleton, &name, kind);
        hair.append(prim);
        strands.push(strand);
    }
    hair.append(back_curtain());
    let (prim, strand) = ahoge(skeleton);
    hair.append(prim);
    strands.push(strand);
    (hair, strands)
}
