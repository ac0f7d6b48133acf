//! Neck, shoulders and a hoodie (body, hood, ribbed collar, drawstrings).

use std::f32::consts::TAU;

use glam::{Vec2, Vec3};

use crate::anatomy::{Anatomy, MouthChart};
use crate::drape::{DrapeSpec, drape, resample};
use crate::model::{
    Influences, Joint, Material, Primitive, Skeleton, Strand, StrandKind, chain_points,
    grid_indices, torus_indices,
};
use crate::shape::{capsule, ellipsoid, gradient_normal, lerp, outer_crossing, smin, smoothstep};
use crate::tube::{Section, lens_tube, sections_along};

const NECK_BOTTOM: Vec3 = Vec3::new(0.0, 1.435, -0.012);
const NECK_TOP: Vec3 = Vec3::new(0.0, 1.566, -0.020);
const NECK_RADIUS: f32 = 0.0355;
/// The torso's shapes below are placed for shoulders this much lower.
const TORSO_LIFT: Vec3 = Vec3::new(0.0, 0.072, 0.0);
const TORSO_CENTRE: Vec3 = Vec3::new(0.0, 1.322, -0.022);
const COLLAR_HEIGHT: f32 = 1.474;

/// The torso under the hoodie, as an implicit surface.
pub fn torso_field(p: Vec3) -> f32 {
    let p = p - TORSO_LIFT;
    let m = Vec3::new(p.x.abs(), p.y, p.z);
    let chest = ellipsoid(
        p,
        Vec3::new(0.0, 1.225, -0.022),
        Vec3::new(0.148, 0.185, 0.098),
    );
    let shoulders = ellipsoid(
        m,
        Vec3::new(0.118, 1.338, -0.026),
        Vec3::new(0.082, 0.047, 0.062),
    );
    let arm = capsule(
        m,
        Vec3::new(0.180, 1.325, -0.026),
        Vec3::new(0.196, 1.08, -0.032),
        0.050,
        0.046,
    );
    let trapezius = ellipsoid(
        p,
        Vec3::new(0.0, 1.372, -0.030),
        Vec3::new(0.074, 0.036, 0.054),
    );
    let d = smin(chest, shoulders, 0.05);
    let d = smin(d, arm, 0.03);
    smin(d, trapezius, 0.045)
}

fn neck_field(p: Vec3) -> f32 {
    capsule(p, NECK_BOTTOM, NECK_TOP, NECK_RADIUS + 0.004, NECK_RADIUS)
}

/// Centre line of the hood bunched around the back of the neck, from the left front round to
/// the right front; with the tube radius at each point.
fn hood_line() -> Vec<(Vec3, f32)> {
    const SAMPLES: usize = 28;
    (0..=SAMPLES)
        .map(|i| {
            let u = i as f32 / SAMPLES as f32 * 2.0 - 1.0;
            let gamma = u * 118.0_f32.to_radians();
            let back = gamma.cos().max(0.0);
            let radius = 0.064 + 0.010 * back;
            let p = Vec3::new(
                -radius * gamma.sin(),
                COLLAR_HEIGHT + 0.012 + 0.026 * back * back - 0.03 * u * u * u * u,
                -0.020 - radius * gamma.cos() * 0.92,
            );
            (p, lerp(0.011, 0.026, back.powf(0.7)))
        })
        .collect()
}

fn hood_field(p: Vec3) -> f32 {
    hood_line()
        .windows(2)
        .map(|w| capsule(p, w[0].0, w[1].0, w[0].1, w[1].1))
        .fold(f32::MAX, f32::min)
}

/// Everything below the head that hair can rest on.
pub fn body_field(p: Vec3) -> f32 {
    torso_field(p).min(neck_field(p)).min(hood_field(p))
}

/// Joint weights down the neck: the head carries its top, the chest its base.
fn neck_influences(y: f32) -> Influences {
    if y > 1.49 {
        Influences::blend(Joint::Neck, Joint::Head, smoothstep(1.49, 1.535, y))
    } else {
        Influences::blend(Joint::Chest, Joint::Neck, smoothstep(1.445, 1.49, y))
    }
}

fn neck(anatomy: &Anatomy) -> Primitive {
    const AROUND: usize = 28;
    const ROWS: usize = 12;
    let mut prim = Primitive::new(Material::Skin);
    for r in 0..ROWS {
        let t = r as f32 / (ROWS - 1) as f32;
        let centre = NECK_BOTTOM.lerp(NECK_TOP, t);
        // A little wider at the base, where it meets the shoulders.
        let radius = NECK_RADIUS + 0.006 * (1.0 - smoothstep(0.0, 0.3, t));
        for k in 0..AROUND {
            let a = TAU * k as f32 / AROUND as f32;
            let unit = Vec3::new(a.sin(), 0.0, a.cos());
            // Slightly flattened front to back.
            let p = centre + unit * radius * Vec3::new(1.0, 1.0, 0.92);
            prim.positions.push(p);
            prim.normals.push(unit);
            prim.uvs.push(skin_uv_below_chin(anatomy, p));
            prim.influences.push(neck_influences(p.y));
        }
    }
    prim.indices = grid_indices(0, ROWS, AROUND, true);
    prim.orient_to_normals();
    prim
}

/// Neck skin takes the skin texture's plain colour just under the chin.
fn skin_uv_below_chin(anatomy: &Anatomy, p: Vec3) -> Vec2 {
    MouthChart::uv(
        anatomy
            .chart
            .project(Vec3::new(p.x * 0.5, anatomy.mouth.y - 0.04, p.z)),
    )
}

fn torso() -> Primitive {
    const AROUND: usize = 48;
    const ROWS: usize = 20;
    let mut prim = Primitive::new(Material::Hoodie);
    let top = outer_crossing(&torso_field, TORSO_CENTRE, Vec3::Y, 0.4);
    prim.positions.push(top);
    prim.normals.push(Vec3::Y);
    prim.uvs.push(Vec2::ZERO);
    prim.influences.push(Influences::rigid(Joint::Chest));
    for r in 1..=ROWS {
        let polar = lerp(0.0, 122.0_f32.to_radians(), r as f32 / ROWS as f32);
        for k in 0..AROUND {
            let a = TAU * k as f32 / AROUND as f32;
            let dir = Vec3::new(polar.sin() * a.sin(), polar.cos(), polar.sin() * a.cos());
            let p = outer_crossing(&torso_field, TORSO_CENTRE, dir, 0.4);
            prim.positions.push(p);
            prim.normals.push(gradient_normal(&torso_field, p));
            prim.uvs.push(Vec2::ZERO);
            prim.influences.push(Influences::rigid(Joint::Chest));
        }
    }
    prim.indices = crate::model::fan_indices(1, AROUND, 0);
    prim.indices.extend(grid_indices(1, ROWS, AROUND, true));
    prim.orient_to_normals();
    prim
}

fn hood() -> Primitive {
    let line = hood_line();
    let points: Vec<Vec3> = line.iter().map(|&(p, _)| p).collect();
    let radii: Vec<f32> = line.iter().map(|&(_, r)| r).collect();
    let sections = sections_along(
        &points,
        |_| Vec3::Y,
        |t| {
            let r = radii[(t * (radii.len() - 1) as f32).round() as usize];
            (r * 1.15, r * 0.85)
        },
    );
    let tip = *points.last().expect("hood points");
    rigid_tube(&sections, tip, 10, Material::Hoodie, Joint::Chest)
}

fn collar() -> Primitive {
    const AROUND: usize = 40;
    let centre = NECK_BOTTOM.lerp(
        NECK_TOP,
        (COLLAR_HEIGHT - NECK_BOTTOM.y) / (NECK_TOP.y - NECK_BOTTOM.y),
    );
    let mut prim = Primitive::new(Material::Accent);
    let major = NECK_RADIUS + 0.0075;
    for k in 0..AROUND {
        let a = TAU * k as f32 / AROUND as f32;
        let out = Vec3::new(a.sin(), 0.0, a.cos());
        for m in 0..8 {
            let b = TAU * m as f32 / 8.0;
            let normal = out * b.cos() + Vec3::Y * b.sin();
            let p = centre
                + out * major * Vec3::new(1.0, 1.0, 0.92)
                + Vec3::new(0.0, 0.0055, 0.0) * b.sin()
                + out * 0.0045 * b.cos();
            prim.positions.push(p);
            prim.normals.push(normal);
            prim.uvs.push(Vec2::ZERO);
            prim.influences.push(Influences::rigid(Joint::Chest));
        }
    }
    prim.indices = torus_indices(AROUND, 8);
    prim.orient_to_normals();
    prim
}

/// Joints along each drawstring, root and tail included.
const STRING_JOINTS: usize = 4;

fn drawstrings(skeleton: &mut Skeleton) -> (Primitive, Vec<Strand>) {
    let mut prim = Primitive::new(Material::Accent);
    let mut strands = Vec::new();
    for side in [1.0_f32, -1.0] {
        let start = outer_crossing(
            &torso_field,
            Vec3::new(side * 0.021, COLLAR_HEIGHT - 0.012, 0.0),
            Vec3::Z,
            0.3,
        ) + Vec3::Z * 0.004;
        let spec = DrapeSpec {
            start,
            direction: Vec3::new(side * 0.15, -1.0, 0.4),
            stiffness: 0.7,
            stop_below: 1.355,
            max_length: 0.2,
            sweep: Vec3::ZERO,
        };
        let path = resample(&drape(&torso_field, &spec, |_| 0.0032), 16);
        let sections = sections_along(
            &path,
            |i| gradient_normal(&torso_field, path[i]),
            |t| (0.0021 + 0.0012 * smoothstep(0.85, 0.95, t), 0.0021),
        );
        let tip = *path.last().expect("string points");
        let name = if side > 0.0 {
            "DrawstringL"
        } else {
            "DrawstringR"
        };
        let joints = skeleton.add_chain(name, Joint::Chest, &chain_points(&path, STRING_JOINTS));
        prim.append(lens_tube(&sections, tip, 8, 0.0).into_chain_primitive(
            Material::Accent,
            &joints,
            |_, _| Vec2::ZERO,
        ));
        strands.push(Strand {
            kind: StrandKind::Drawstring,
            joints,
        });
    }
    (prim, strands)
}

fn rigid_tube(
    sections: &[Section],
    tip: Vec3,
    around: usize,
    material: Material,
    joint: Joint,
) -> Primitive {
    lens_tube(sections, tip, around, 0.0).into_primitive(material, joint, |_, _| Vec2::ZERO, None)
}

pub struct BodyParts {
    pub neck: Primitive,
    pub hoodie: Primitive,
    pub accents: Primitive,
    /// The drawstrings' chains, which swing.
    pub strands: Vec<Strand>,
}

pub fn build(anatomy: &Anatomy, skeleton: &mut Skeleton) -> BodyParts {
    let mut hoodie = torso();
    hoodie.append(hood());
    let mut accents = collar();
    let (strings, strands) = drawstrings(skeleton);
    accents.append(strings);
    BodyParts {
        neck: neck(anatomy),
        hoodie,
        accents,
        strands,
    }
}
