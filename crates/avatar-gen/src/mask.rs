//! A small fox (kitsune) mask worn on the side of the head: kamen (仮面) means mask.
//!
//! The mask is a shell over a polar domain whose outline has two ear points; its front bulges
//! into a muzzle. The texture paints the markings in the same (u, v) domain.

use std::f32::consts::{PI, TAU};

use glam::{Vec2, Vec3};

use crate::hair::{cap_normal, cap_point};
use crate::model::{Influences, Joint, Material, Primitive, fan_indices, grid_indices};
use crate::shape::gauss;

const HALF_WIDTH: f32 = 0.030;
const HALF_HEIGHT: f32 = 0.034;
const DEPTH: f32 = 0.013;
const THICKNESS: f32 = 0.0022;
const RINGS: usize = 8;
const AROUND: usize = 40;

/// Outline radius (in units of the half sizes) at angle `theta` (0 = right, π/2 = up): a
/// rounded face with pointed ears at the top and a narrower chin.
fn outline(theta: f32) -> f32 {
    let ears: f32 = [PI / 2.0 - 0.62, PI / 2.0 + 0.62]
        .iter()
        .map(|&at| {
            let d = (theta - at + PI).rem_euclid(TAU) - PI;
            0.42 * (1.0 - (d.abs() / 0.32).min(1.0)).powf(1.4)
        })
        .sum();
    let chin = 0.16 * gauss((theta - 1.5 * PI + PI).rem_euclid(TAU) - PI, 0.7);
    1.0 + ears - chin
}

/// Domain point (u, v in about −1..1.4) of ring `s` (0 centre .. 1 rim) at angle `theta`.
fn domain(s: f32, theta: f32) -> Vec2 {
    Vec2::new(theta.cos(), theta.sin()) * s * outline(theta)
}

/// How far the front surface stands out at domain point `d`: a dome with a muzzle.
fn relief(d: Vec2, s: f32) -> f32 {
    let dome = (1.0 - s * s).max(0.0).sqrt();
    let muzzle = gauss(
        ((d - Vec2::new(0.0, -0.35)) * Vec2::new(1.6, 1.0)).length(),
        0.45,
    );
    DEPTH * (0.75 * dome + 0.55 * muzzle * dome)
}

/// The mask's frame: where it sits and which ways are right, up and out.
struct Placement {
    centre: Vec3,
    right: Vec3,
    up: Vec3,
    out: Vec3,
}

fn placement() -> Placement {
    let (polar, azimuth) = (1.16_f32, 1.26_f32);
    let base = cap_point(polar, azimuth);
    // Turned a little towards the front so it reads from the camera, top tilted back.
    let out = (cap_normal(base) + Vec3::Z * 0.9).normalize();
    let tilt = glam::Quat::from_axis_angle(out, -0.22);
    let up = tilt * (Vec3::Y - out * Vec3::Y.dot(out)).normalize();
    Placement {
        centre: base + cap_normal(base) * 0.013,
        right: up.cross(out),
        up,
        out,
    }
}

pub fn build() -> Primitive {
    let frame = placement();
    let mut prim = Primitive::new(Material::Mask);
    let point = |d: Vec2, lift: f32| {
        frame.centre
            + frame.right * (d.x * HALF_WIDTH)
            + frame.up * (d.y * HALF_HEIGHT)
            + frame.out * lift
    };
    // The front and the back surface, each a centre vertex and rings out to the rim; the back
    // is flatter, so the shell is thickest in the middle.
    let mut push = |d: Vec2, lift: f32, facing: Vec3| {
        prim.positions.push(point(d, lift));
        prim.normals.push(facing);
        prim.uvs.push(Vec2::new(0.5 + d.x * 0.35, 0.5 - d.y * 0.35));
        prim.influences.push(Influences::rigid(Joint::Head));
    };
    for (facing, scale, shift) in [(frame.out, 1.0, 0.5), (-frame.out, 0.5, -0.5)] {
        push(
            Vec2::ZERO,
            relief(Vec2::ZERO, 0.0) * scale + THICKNESS * shift,
            facing,
        );
        for r in 1..=RINGS {
            let s = r as f32 / RINGS as f32;
            for k in 0..AROUND {
                let d = domain(s, TAU * k as f32 / AROUND as f32);
                push(d, relief(d, s) * scale + THICKNESS * shift, facing);
            }
        }
    }
    let per_side = (1 + RINGS * AROUND) as u32;
    for side in 0..2 {
        let base = side * per_side;
        prim.indices.extend(fan_indices(base + 1, AROUND, base));
        prim.indices
            .extend(grid_indices(base + 1, RINGS, AROUND, true));
    }
    prim.orient_to_normals();
    // The rim joins the front's last ring to the back's, facing away from the middle.
    let front_rim = 1 + ((RINGS - 1) * AROUND) as u32;
    let back_rim = front_rim + per_side;
    for k in 0..AROUND as u32 {
        let k1 = (k + 1) % AROUND as u32;
        let outward = prim.positions[(front_rim + k) as usize] - frame.centre;
        for tri in [
            [front_rim + k, front_rim + k1, back_rim + k1],
            [front_rim + k, back_rim + k1, back_rim + k],
        ] {
            prim.push_triangle_facing(tri, outward);
        }
    }
    prim.compute_normals();
    prim
}
