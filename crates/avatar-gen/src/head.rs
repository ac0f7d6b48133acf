//! The head's skin (sampled through the mouth chart), the mouth cavity, teeth and tongue.

use std::f32::consts::{PI, TAU};

use glam::{Vec2, Vec3};

use crate::anatomy::{Anatomy, HEAD_CENTRE, MOUTH_HALF_WIDTH, MouthChart, head_field, head_normal};
use crate::expressions::{FacePoint, face_deltas};
use crate::model::{Influences, Joint, Material, Primitive, fan_indices, grid_indices};
use crate::shape::{gauss, lerp, outer_crossing, smoothstep};

/// Vertices around each ring of the face chart.
const RING_VERTICES: usize = 90;
/// Half the gap between the lips at rest (chart radians): a thin dark mouth line.
const MOUTH_GAP: f32 = 0.0042;

/// Semi-minor axes of the elliptic rings, from the mouth slit outwards: fine steps over the
/// lips, about square cells over the face, coarse at the back of the head (under the hair).
fn ring_semi_minor_axes(focus: f32) -> Vec<f32> {
    let mut rings = vec![MOUTH_GAP];
    let mut step: f32 = 0.0040;
    loop {
        let b = *rings.last().expect("at least the mouth ring");
        let s = (b * b + focus * focus).sqrt();
        let cap = 0.068 * s.sin().max(0.45) * (1.0 + 2.6 * smoothstep(1.3, 2.1, s));
        step = (step * 1.28).min(cap);
        if b + step > PI - 0.6 * cap {
            return rings;
        }
        rings.push(b + step);
    }
}

/// Where on its ring a vertex sits: the chart point and what the deformations need to know.
struct RingVertex {
    q: Vec2,
    /// Semi-minor axis of the ring: distance from the mouth line in chart radians.
    b: f32,
    /// sin of the elliptic angle: +1 on the upper lip side, −1 below.
    sin_phi: f32,
}

impl RingVertex {
    /// +1 on the upper lip, −1 on the lower, blending to 0 at the corners.
    fn lip_sign(&self) -> f32 {
        (self.sin_phi * 3.0).clamp(-1.0, 1.0)
    }

    /// The jaw's share by topology alone: 1 below the mouth slit, 0 above, ½ at the corners.
    fn below_slit(&self) -> f32 {
        smoothstep(0.3, -0.3, self.sin_phi)
    }
}

fn ring_vertex(anatomy: &Anatomy, b: f32, j: usize) -> RingVertex {
    let chart = &anatomy.chart;
    let a = (b * b + chart.focus * chart.focus).sqrt();
    let phi = TAU * j as f32 / RING_VERTICES as f32;
    let x = a * phi.cos();
    let q = Vec2::new(x, b * phi.sin() + chart.smile_bend(x, a));
    RingVertex {
        q,
        b,
        sin_phi: phi.sin(),
    }
}

/// The face-deformation description of a skin vertex near (or far from) the mouth.
fn skin_face_point(anatomy: &Anatomy, v: &RingVertex, p: Vec3, n: Vec3) -> FacePoint {
    let focus = anatomy.chart.focus;
    let beyond_corner = (v.q.x.abs() - focus).max(0.0);
    // Which lip a vertex belongs to is topology near the slit, position further out.
    let jaw = lerp(
        v.below_slit(),
        anatomy.jaw_share(p),
        smoothstep(0.02, 0.085, v.b),
    );
    FacePoint {
        position: p,
        normal: n,
        jaw,
        lip: gauss(v.b, 0.055) * gauss(beyond_corner, 0.03),
        mouth_area: gauss(v.b, 0.12) * gauss(beyond_corner, 0.06),
        upper: v.lip_sign(),
        tongue: 0.0,
    }
}

fn push_face_vertex(prim: &mut Primitive, anatomy: &Anatomy, f: FacePoint, uv: Vec2) {
    prim.positions.push(f.position);
    prim.normals.push(f.normal);
    prim.uvs.push(uv);
    prim.influences
        .push(Influences::blend(Joint::Head, Joint::Jaw, f.jaw));
    prim.morphs.push(face_deltas(anatomy, &f));
}

/// Depth behind the lip edge, half-height and width factor of the mouth cavity's rings; the
/// first is the inner roll of the lips (skin), the rest the dark inside of the mouth.
const CAVITY_RINGS: [(f32, f32, f32); 6] = [
    (0.0028, 0.0013, 1.0),
    (0.0055, 0.0042, 1.03),
    (0.0105, 0.0088, 1.06),
    (0.0180, 0.0118, 1.02),
    (0.0265, 0.0110, 0.85),
    (0.0340, 0.0070, 0.5),
];
const CAVITY_BACK: f32 = 0.039;

pub struct HeadParts {
    pub skin: Primitive,
    pub mouth: Primitive,
    pub teeth: Primitive,
    pub tongue: Primitive,
}

pub fn build(anatomy: &Anatomy) -> HeadParts {
    let rings = ring_semi_minor_axes(anatomy.chart.focus);
    let n = RING_VERTICES;
    let mut skin = Primitive::new(Material::Skin);
    let mut lip_edge = Vec::with_capacity(n);

    // Row 0: the inner roll of the lips; rows 1..: the chart rings; then the back pole.
    let ring0: Vec<(RingVertex, Vec3)> = (0..n)
        .map(|j| {
            let v = ring_vertex(anatomy, rings[0], j);
            let p = anatomy.chart.skin_point(v.q);
            (v, p)
        })
        .collect();
    for (v, p) in &ring0 {
        let (depth, half_height, _) = CAVITY_RINGS[0];
        let upper = v.lip_sign();
        let roll = *p + Vec3::new(0.0, upper * half_height, -depth);
        let inward = Vec3::new(0.0, -upper, 1.0).normalize();
        let f = skin_face_point(anatomy, v, roll, inward);
        push_face_vertex(&mut skin, anatomy, f, MouthChart::uv(v.q));
        lip_edge.push(f);
    }
    for &b in &rings {
        for j in 0..n {
            let v = ring_vertex(anatomy, b, j);
            let p = anatomy.chart.skin_point(v.q);
            let f = skin_face_point(anatomy, &v, p, head_normal(p));
            push_face_vertex(&mut skin, anatomy, f, MouthChart::uv(v.q));
        }
    }
    let pole = outer_crossing(&head_field, HEAD_CENTRE, -anatomy.chart.axis, 0.2);
    push_face_vertex(
        &mut skin,
        anatomy,
        FacePoint::rigid(pole, head_normal(pole), 0.0),
        Vec2::new(0.5, 1.0),
    );
    let rows = rings.len() + 1;
    skin.indices = grid_indices(0, rows, n, true);
    skin.indices
        .extend(fan_indices(((rows - 1) * n) as u32, n, (rows * n) as u32));
    skin.orient_to_normals();
    // Smooth normals from the implicit surface, except over the lip roll where the mesh's own
    // normals round the edge of the lips.
    let implicit_normals = skin.normals.clone();
    skin.compute_normals();
    for (i, normal) in skin.normals.iter_mut().enumerate().skip(2 * n) {
        *normal = implicit_normals[i];
    }

    HeadParts {
        mouth: build_cavity(anatomy, &ring0, &lip_edge),
        teeth: build_teeth(anatomy),
        tongue: build_tongue(anatomy),
        skin,
    }
}

fn build_cavity(
    anatomy: &Anatomy,
    ring0: &[(RingVertex, Vec3)],
    lip_edge: &[FacePoint],
) -> Primitive {
    let n = RING_VERTICES;
    let mut mouth = Primitive::new(Material::Mouth);
    let mouth_centre = anatomy.mouth;
    for (k, &(depth, half_height, width)) in CAVITY_RINGS.iter().enumerate() {
        let fade = 1.0 - k as f32 / (CAVITY_RINGS.len() - 1) as f32;
        for (j, (v, edge)) in ring0.iter().enumerate() {
            let p = if k == 0 {
                lip_edge[j].position
            } else {
                let mut p = Vec3::new(
                    mouth_centre.x + (edge.x - mouth_centre.x) * width,
                    edge.y + v.sin_phi * half_height,
                    edge.z - depth,
                );
                // Keep the inside of the mouth inside the cheeks.
                while head_field(p) > -0.0015 {
                    p.x = mouth_centre.x + (p.x - mouth_centre.x) * 0.95;
                    p.z -= 0.0003;
                }
                p
            };
            let mut f = lip_edge[j];
            f.position = p;
            f.lip *= fade * fade;
            f.mouth_area *= fade;
            // Towards the throat both halves meet, carried half by the jaw.
            f.jaw = lerp(0.5, v.below_slit(), fade.sqrt().max(0.35));
            push_face_vertex(&mut mouth, anatomy, f, Vec2::ZERO);
        }
    }
    let back = Vec3::new(
        mouth_centre.x,
        mouth_centre.y - 0.002,
        mouth_centre.z - CAVITY_BACK,
    );
    push_face_vertex(
        &mut mouth,
        anatomy,
        FacePoint::rigid(back, Vec3::Z, 0.5),
        Vec2::ZERO,
    );
    let rows = CAVITY_RINGS.len();
    mouth.indices = grid_indices(0, rows, n, true);
    mouth
        .indices
        .extend(fan_indices(((rows - 1) * n) as u32, n, (rows * n) as u32));
    let axis_y = mouth_centre.y - 0.002;
    mouth.orient_towards(|p| {
        Vec3::new(mouth_centre.x - p.x, axis_y - p.y, 0.0).normalize_or(Vec3::Z)
    });
    mouth
}

/// Z of the lip surface at horizontal position `x` on the mouth line.
fn lip_front(anatomy: &Anatomy, x: f32) -> f32 {
    let from = Vec3::new(x, anatomy.mouth.y, HEAD_CENTRE.z);
    outer_crossing(&head_field, from, Vec3::Z, 0.2).z
}

/// A curved bar of teeth following the lips: `top`/`bottom` are heights relative to the mouth
/// line, `setback` how far behind the lip surface its front is.
fn tooth_row(anatomy: &Anatomy, top: f32, bottom: f32, setback: f32, jaw: f32) -> Primitive {
    const COLUMNS: usize = 19;
    const THICKNESS: f32 = 0.0026;
    let mut teeth = Primitive::new(Material::Teeth);
    let half_width = MOUTH_HALF_WIDTH * 0.86;
    let edge = if top > 0.0 { bottom } else { top };
    let root = if top > 0.0 { top } else { bottom };
    // Profile around the bar: front root, front edge, rounded edge, back edge, back root.
    let profile: [(f32, f32); 6] = [
        (0.0, root),
        (0.0, lerp(root, edge, 0.85)),
        (-0.25 * THICKNESS, edge),
        (-0.75 * THICKNESS, edge),
        (-THICKNESS, lerp(root, edge, 0.85)),
        (-THICKNESS, root),
    ];
    let edge_dir = if top > 0.0 { Vec3::NEG_Y } else { Vec3::Y };
    let facing = [
        Vec3::Z,
        Vec3::Z + edge_dir,
        edge_dir,
        edge_dir - Vec3::Z,
        -Vec3::Z,
        -Vec3::Z,
    ];
    let centre_z = lip_front(anatomy, 0.0);
    for i in 0..COLUMNS {
        let u = i as f32 / (COLUMNS - 1) as f32 * 2.0 - 1.0;
        let x = anatomy.mouth.x + u * half_width;
        // The dental arch curves back faster than the lips do.
        let front = lip_front(anatomy, x).min(centre_z) - setback - 0.0045 * u * u;
        for (&(dz, dy), &normal) in profile.iter().zip(&facing) {
            let p = Vec3::new(x, anatomy.mouth.y + dy, front + dz);
            let f = FacePoint::rigid(p, normal.normalize(), jaw);
            push_face_vertex(&mut teeth, anatomy, f, Vec2::ZERO);
        }
    }
    let rows = profile.len();
    teeth.indices = grid_indices(0, COLUMNS, rows, false);
    teeth.orient_to_normals();
    // Close both ends of the bar.
    for (col, outward) in [(0, Vec3::NEG_X), (COLUMNS - 1, Vec3::X)] {
        let b = (col * rows) as u32;
        for tri in [
            [b, b + 1, b + 4],
            [b, b + 4, b + 5],
            [b + 1, b + 2, b + 3],
            [b + 1, b + 3, b + 4],
        ] {
            teeth.push_triangle_facing(tri, outward);
        }
    }
    teeth.compute_normals();
    teeth
}

fn build_teeth(anatomy: &Anatomy) -> Primitive {
    let mut teeth = tooth_row(anatomy, 0.0068, 0.0010, 0.0036, 0.0);
    teeth.append(tooth_row(anatomy, -0.0017, -0.0068, 0.0050, 1.0));
    teeth
}

fn build_tongue(anatomy: &Anatomy) -> Primitive {
    const AROUND: usize = 20;
    const ALONG: usize = 10;
    let centre = Vec3::new(
        anatomy.mouth.x,
        anatomy.mouth.y - 0.0088,
        lip_front(anatomy, 0.0) - 0.021,
    );
    let radii = Vec3::new(0.0135, 0.0044, 0.0128);
    let mut tongue = Primitive::new(Material::Tongue);
    for r in 1..ALONG {
        let theta = PI * r as f32 / ALONG as f32;
        for c in 0..AROUND {
            let phi = TAU * c as f32 / AROUND as f32;
            let unit = Vec3::new(
                theta.sin() * phi.cos(),
                theta.cos(),
                theta.sin() * phi.sin(),
            );
            let p = centre + unit * radii;
            let f = FacePoint {
                tongue: 1.0,
                ..FacePoint::rigid(p, (unit / radii).normalize(), 1.0)
            };
            push_face_vertex(&mut tongue, anatomy, f, Vec2::ZERO);
        }
    }
    for (y, normal) in [(radii.y, Vec3::Y), (-radii.y, Vec3::NEG_Y)] {
        let f = FacePoint {
            tongue: 1.0,
            ..FacePoint::rigid(centre + Vec3::Y * y, normal, 1.0)
        };
        push_face_vertex(&mut tongue, anatomy, f, Vec2::ZERO);
    }
    let rings = ALONG - 1;
    tongue.indices = grid_indices(0, rings, AROUND, true);
    let top = (rings * AROUND) as u32;
    tongue.indices.extend(fan_indices(0, AROUND, top));
    tongue
        .indices
        .extend(fan_indices(((rings - 1) * AROUND) as u32, AROUND, top + 1));
    tongue.orient_to_normals();
    tongue
}
