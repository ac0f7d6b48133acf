//! Tapered tubes with a flattened (lens-shaped) cross-section along a curve: hair locks,
//! eyebrows and eyelashes.

use std::f32::consts::TAU;

use glam::{Vec2, Vec3};

use crate::expressions::Deltas;
use crate::model::{Influences, Joint, JointIndex, Material, Primitive, along_chain};

/// One cross-section of a tube.
#[derive(Debug, Clone, Copy)]
pub struct Section {
    pub centre: Vec3,
    /// Direction of the section's thickness (usually away from the surface it lies on).
    pub normal: Vec3,
    /// Direction of the section's width; perpendicular to `normal` and the curve.
    pub across: Vec3,
    pub half_width: f32,
    pub half_thickness: f32,
}

/// A closed tube: the sections' rings, a flat cap at the root and a single tip vertex.
pub struct Tube {
    pub positions: Vec<Vec3>,
    pub normals: Vec<Vec3>,
    pub indices: Vec<u32>,
    /// Per vertex: position along the tube (0 at the root, 1 at the tip).
    pub along: Vec<f32>,
    /// Per vertex: position across the width (0 and 1 at the two edges, 0.5 in the middle).
    pub across: Vec<f32>,
}

impl Tube {
    /// The tube as a primitive carried rigidly by `joint`: `uv` maps a vertex (position, across)
    /// to texture coordinates, `morphs` gives each vertex's deltas (position, normal) when the
    /// tube belongs to the morphed face.
    pub fn into_primitive(
        self,
        material: Material,
        joint: Joint,
        uv: impl Fn(Vec3, f32) -> Vec2,
        morphs: Option<&dyn Fn(Vec3, Vec3) -> Deltas>,
    ) -> Primitive {
        let influences = vec![Influences::rigid(joint); self.positions.len()];
        self.into_skinned(material, influences, uv, morphs)
    }

    /// The tube as a primitive skinned along `chain` (joints evenly from its root to its tip),
    /// so a swinging chain bends it.
    pub fn into_chain_primitive(
        self,
        material: Material,
        chain: &[JointIndex],
        uv: impl Fn(Vec3, f32) -> Vec2,
    ) -> Primitive {
        let influences = self.along.iter().map(|&a| along_chain(chain, a)).collect();
        self.into_skinned(material, influences, uv, None)
    }

    fn into_skinned(
        self,
        material: Material,
        influences: Vec<Influences>,
        uv: impl Fn(Vec3, f32) -> Vec2,
        morphs: Option<&dyn Fn(Vec3, Vec3) -> Deltas>,
    ) -> Primitive {
        let mut prim = Primitive::new(material);
        prim.uvs = self
            .positions
            .iter()
            .zip(&self.across)
            .map(|(&p, &u)| uv(p, u))
            .collect();
        prim.influences = influences;
        if let Some(morphs) = morphs {
            prim.morphs = self
                .positions
                .iter()
                .zip(&self.normals)
                .map(|(&p, &n)| morphs(p, n))
                .collect();
        }
        prim.positions = self.positions;
        prim.normals = self.normals;
        prim.indices = self.indices;
        prim
    }
}

/// Builds a tube through `sections` ending in a point at `tip`, with `around` vertices per ring.
/// `curvature` (1/radius, 0 for flat) bends each section's width down towards `-normal`, so a
/// wide lock lies on a round head instead of standing off it at its edges.
pub fn lens_tube(sections: &[Section], tip: Vec3, around: usize, curvature: f32) -> Tube {
    let mut tube = Tube {
        positions: Vec::new(),
        normals: Vec::new(),
        indices: Vec::new(),
        along: Vec::new(),
        across: Vec::new(),
    };
    let count = sections.len();
    for (i, s) in sections.iter().enumerate() {
        for k in 0..around {
            let theta = TAU * k as f32 / around as f32;
            let (sin, cos) = theta.sin_cos();
            let x = s.half_width * cos;
            let bend = (x * curvature).clamp(-0.9, 0.9).asin();
            let drop = if curvature > 0.0 {
                (1.0 - bend.cos()) / curvature
            } else {
                0.0
            };
            tube.positions
                .push(s.centre + s.across * x + s.normal * (s.half_thickness * sin - drop));
            let flat = (s.across * (cos / s.half_width.max(1e-5))
                + s.normal * (sin / s.half_thickness.max(1e-5)))
            .normalize();
            // The bend turns the section's frame about the curve's tangent.
            let tangent = s.normal.cross(s.across);
            tube.normals
                .push(glam::Quat::from_axis_angle(tangent, -bend) * flat);
            tube.along.push(i as f32 / count as f32);
            tube.across.push(0.5 + 0.5 * cos);
        }
        for r in 0..around as u32 {
            if i + 1 < count {
                let a = (i * around) as u32;
                let b = a + around as u32;
                let r1 = (r + 1) % around as u32;
                tube.indices
                    .extend([a + r, b + r, b + r1, a + r, b + r1, a + r1]);
            }
        }
    }
    let last_ring = ((count - 1) * around) as u32;
    let tip_index = tube.positions.len() as u32;
    let last = sections[count - 1];
    tube.positions.push(tip);
    tube.normals
        .push((tip - last.centre).normalize_or(last.normal));
    tube.along.push(1.0);
    tube.across.push(0.5);
    for r in 0..around as u32 {
        tube.indices.extend([
            last_ring + r,
            tip_index,
            last_ring + (r + 1) % around as u32,
        ]);
    }
    let root_index = tube.positions.len() as u32;
    let first = sections[0];
    let root_normal = if count > 1 {
        (first.centre - sections[1].centre).normalize_or(first.normal)
    } else {
        first.normal
    };
    tube.positions.push(first.centre);
    tube.normals.push(root_normal);
    tube.along.push(0.0);
    tube.across.push(0.5);
    for r in 0..around as u32 {
        tube.indices
            .extend([root_index, r, (r + 1) % around as u32]);
    }
    orient(&mut tube);
    tube
}

/// Makes every triangle face the way its vertex normals point.
fn orient(tube: &mut Tube) {
    for tri in tube.indices.chunks_exact_mut(3) {
        let [a, b, c] = [tri[0], tri[1], tri[2]].map(|i| i as usize);
        let p = &tube.positions;
        let face = (p[b] - p[a]).cross(p[c] - p[a]);
        if face.dot(tube.normals[a] + tube.normals[b] + tube.normals[c]) < 0.0 {
            tri.swap(1, 2);
        }
    }
}

/// Sections along a polyline: `normal_at(i)` gives the thickness direction, `size_at(t)` the
/// (half width, half thickness) at parameter t in 0..1; the last point becomes the tip.
pub fn sections_along(
    points: &[Vec3],
    normal_at: impl Fn(usize) -> Vec3,
    size_at: impl Fn(f32) -> (f32, f32),
) -> Vec<Section> {
    let n = points.len();
    (0..n - 1)
        .map(|i| {
            let tangent = (points[(i + 1).min(n - 1)] - points[i.saturating_sub(1)]).normalize();
            let normal = normal_at(i);
            let across = tangent.cross(normal).normalize();
            let normal = across.cross(tangent).normalize();
            let (half_width, half_thickness) = size_at(i as f32 / (n - 1) as f32);
            Section {
                centre: points[i],
                normal,
                across,
                half_width,
                half_thickness,
            }
        })
        .collect()
}
