//! A small software renderer for looking at the avatar without a browser: poses it (CPU
//! linear-blend skinning and morph blending, as a glTF viewer would) and rasterises it with
//! simple lighting. `kamen-avatar-gen --preview DIR` writes a sheet of expressions with it.

use glam::{Mat4, Quat, Vec2, Vec3, Vec4Swizzles};

use crate::expressions::Target;
use crate::image::{self, Image};
use crate::model::{Avatar, Joint, JointIndex, Material, Primitive, Texture};

/// Joint rotations (local, on top of the identity rest rotations) and morph weights.
#[derive(Debug, Clone, Default)]
pub struct Pose {
    pub rotations: Vec<(Joint, Quat)>,
    pub morphs: Vec<(Target, f32)>,
}

/// Bind-to-posed matrix of every joint of the skeleton (in its order).
pub fn skinning_matrices(avatar: &Avatar, pose: &Pose) -> Vec<Mat4> {
    let joints = &avatar.skeleton.joints;
    let mut globals = vec![Mat4::IDENTITY; joints.len()];
    for (j, joint) in joints.iter().enumerate() {
        let rotation = pose
            .rotations
            .iter()
            .filter(|(r, _)| JointIndex::from(*r) as usize == j)
            .fold(Quat::IDENTITY, |acc, (_, q)| acc * *q);
        let (parent_global, parent_position) = match joint.parent {
            Some(p) => (globals[p as usize], joints[p as usize].position),
            None => (Mat4::IDENTITY, Vec3::ZERO),
        };
        globals[j] = parent_global
            * Mat4::from_rotation_translation(rotation, joint.position - parent_position);
    }
    joints
        .iter()
        .zip(globals)
        .map(|(joint, global)| global * Mat4::from_translation(-joint.position))
        .collect()
}

/// Posed world positions and normals of a primitive.
pub fn pose_primitive(prim: &Primitive, pose: &Pose, matrices: &[Mat4]) -> Vec<(Vec3, Vec3)> {
    (0..prim.vertex_count())
        .map(|i| {
            let mut p = prim.positions[i];
            if !prim.morphs.is_empty() {
                for &(target, w) in &pose.morphs {
                    p += prim.morphs[i][target as usize] * w;
                }
            }
            let mut skinned = Vec3::ZERO;
            let mut normal = Vec3::ZERO;
            for &(joint, w) in &prim.influences[i].0 {
                if w > 0.0 {
                    let m = matrices[joint as usize];
                    skinned += m.transform_point3(p) * w;
                    normal += m.transform_vector3(prim.normals[i]) * w;
                }
            }
            (skinned, normal.normalize_or(Vec3::Y))
        })
        .collect()
}

pub struct Camera {
    pub eye: Vec3,
    pub target: Vec3,
    pub fov_y_degrees: f32,
}

/// A front view framing the head and shoulders.
pub fn portrait_camera() -> Camera {
    Camera {
        eye: Vec3::new(0.0, 1.585, 0.62),
        target: Vec3::new(0.0, 1.56, 0.0),
        fov_y_degrees: 28.0,
    }
}

struct Sampler<'a> {
    texture: &'a Texture,
}

impl Sampler<'_> {
    /// Bilinear, repeat wrapping; returns linear RGB.
    fn sample(&self, uv: Vec2) -> Vec3 {
        let t = self.texture;
        let x = uv.x.rem_euclid(1.0) * t.width as f32 - 0.5;
        let y = uv.y.rem_euclid(1.0) * t.height as f32 - 0.5;
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        let texel = |xi: f32, yi: f32| {
            let xi = (xi as i64).rem_euclid(t.width as i64) as usize;
            let yi = (yi as i64).rem_euclid(t.height as i64) as usize;
            let o = (yi * t.width as usize + xi) * 3;
            Vec3::new(t.rgb[o] as f32, t.rgb[o + 1] as f32, t.rgb[o + 2] as f32) / 255.0
        };
        let top = texel(x0, y0).lerp(texel(x0 + 1.0, y0), fx);
        let bottom = texel(x0, y0 + 1.0).lerp(texel(x0 + 1.0, y0 + 1.0), fx);
        srgb_to_linear(top.lerp(bottom, fy))
    }
}

fn srgb_to_linear(c: Vec3) -> Vec3 {
    c.to_array().map(image::srgb_to_linear).into()
}

fn linear_to_srgb(c: Vec3) -> Vec3 {
    c.to_array().map(image::linear_to_srgb).into()
}

struct Surface {
    albedo: Vec3,
    roughness: f32,
    texture: Option<usize>,
}

fn surface(avatar: &Avatar, material: Material) -> Surface {
    let info = material.info();
    Surface {
        albedo: srgb_to_linear(Vec3::from(info.srgb.map(|v| v as f32 / 255.0))),
        roughness: info.roughness,
        texture: info
            .texture
            .and_then(|kind| avatar.textures.iter().position(|t| t.kind == kind)),
    }
}

/// Front key light, soft fill from the other side, and a back light for the rim.
fn shade(s: &Surface, albedo: Vec3, n: Vec3, to_eye: Vec3) -> Vec3 {
    let lights = [
        (Vec3::new(0.45, 0.6, 1.0).normalize(), 0.95),
        (Vec3::new(-0.8, 0.15, 0.6).normalize(), 0.30),
        (Vec3::new(0.1, 0.5, -1.0).normalize(), 0.45),
    ];
    let ambient = 0.24 + 0.10 * (0.5 + 0.5 * n.y);
    let shininess = (2.0 / s.roughness.powi(4) - 2.0).clamp(4.0, 400.0);
    let specular_strength = 0.35 * (1.0 - s.roughness).powi(2);
    let mut colour = albedo * ambient;
    for (l, intensity) in lights {
        let diffuse = n.dot(l).max(0.0);
        let h = (l + to_eye).normalize();
        let spec = if diffuse > 0.0 {
            n.dot(h).max(0.0).powf(shininess)
        } else {
            0.0
        };
        colour += (albedo * diffuse + Vec3::splat(specular_strength * spec)) * intensity;
    }
    colour
}

/// Renders the posed avatar at `width × height` over a soft grey backdrop.
pub fn render(avatar: &Avatar, pose: &Pose, camera: &Camera, width: u32, height: u32) -> Image {
    const SUPERSAMPLE: u32 = 2;
    let (w, h) = (width * SUPERSAMPLE, height * SUPERSAMPLE);
    let view = glam::camera::rh::view::look_at_mat4(camera.eye, camera.target, Vec3::Y);
    let projection = glam::camera::rh::proj::opengl::perspective(
        camera.fov_y_degrees.to_radians(),
        w as f32 / h as f32,
        0.05,
        10.0,
    );
    let view_projection = projection * view;
    let mut colour: Vec<Vec3> = (0..h)
        .flat_map(|y| {
            let t = y as f32 / h as f32;
            (0..w).map(move |_| Vec3::splat(0.30 - 0.12 * t))
        })
        .collect();
    let mut depth = vec![f32::INFINITY; (w * h) as usize];
    let matrices = skinning_matrices(avatar, pose);

    for prim in avatar.meshes.iter().flat_map(|m| &m.primitives) {
        let s = surface(avatar, prim.material());
        let sampler = s.texture.map(|i| Sampler {
            texture: &avatar.textures[i],
        });
        let posed = pose_primitive(prim, pose, &matrices);
        let clip: Vec<_> = posed
            .iter()
            .map(|(p, _)| view_projection * p.extend(1.0))
            .collect();
        for tri in prim.indices.chunks_exact(3) {
            let ids = [tri[0], tri[1], tri[2]].map(|i| i as usize);
            let c = ids.map(|i| clip[i]);
            if c.iter().any(|v| v.w < 0.05) {
                continue;
            }
            let ndc = c.map(|v| v.xyz() / v.w);
            let area = (ndc[1].x - ndc[0].x) * (ndc[2].y - ndc[0].y)
                - (ndc[2].x - ndc[0].x) * (ndc[1].y - ndc[0].y);
            if area <= 0.0 {
                continue;
            }
            let screen =
                ndc.map(|v| Vec2::new((v.x + 1.0) * 0.5 * w as f32, (1.0 - v.y) * 0.5 * h as f32));
            let min = screen[0]
                .min(screen[1])
                .min(screen[2])
                .floor()
                .max(Vec2::ZERO);
            let max = screen[0]
                .max(screen[1])
                .max(screen[2])
                .ceil()
                .min(Vec2::new(w as f32 - 1.0, h as f32 - 1.0));
            let edge =
                |a: Vec2, b: Vec2, p: Vec2| (b.x - a.x) * (p.y - a.y) - (b.y - a.y) * (p.x - a.x);
            let total = edge(screen[0], screen[1], screen[2]);
            if total.abs() < 1e-12 {
                continue;
            }
            for py in min.y as u32..=max.y as u32 {
                for px in min.x as u32..=max.x as u32 {
                    let p = Vec2::new(px as f32 + 0.5, py as f32 + 0.5);
                    let b = [
                        edge(screen[1], screen[2], p) / total,
                        edge(screen[2], screen[0], p) / total,
                        edge(screen[0], screen[1], p) / total,
                    ];
                    if b.iter().any(|&v| v < 0.0) {
                        continue;
                    }
                    let z = b[0] * ndc[0].z + b[1] * ndc[1].z + b[2] * ndc[2].z;
                    let index = (py * w + px) as usize;
                    if z >= depth[index] {
                        continue;
                    }
                    depth[index] = z;
                    // Perspective-correct attribute weights.
                    let pw = [b[0] / c[0].w, b[1] / c[1].w, b[2] / c[2].w];
                    let sum = pw[0] + pw[1] + pw[2];
                    let pw = pw.map(|v| v / sum);
                    let world =
                        posed[ids[0]].0 * pw[0] + posed[ids[1]].0 * pw[1] + posed[ids[2]].0 * pw[2];
                    let normal = (posed[ids[0]].1 * pw[0]
                        + posed[ids[1]].1 * pw[1]
                        + posed[ids[2]].1 * pw[2])
                        .normalize_or(Vec3::Y);
                    let albedo = match &sampler {
                        Some(sampler) => {
                            let uv = prim.uvs[ids[0]] * pw[0]
                                + prim.uvs[ids[1]] * pw[1]
                                + prim.uvs[ids[2]] * pw[2];
                            s.albedo * sampler.sample(uv)
                        }
                        None => s.albedo,
                    };
                    colour[index] = shade(&s, albedo, normal, (camera.eye - world).normalize());
                }
            }
        }
    }

    let ss = SUPERSAMPLE as usize;
    Image::from_fn(width, height, |u, v| {
        let x0 = (u * width as f32) as usize * ss;
        let y0 = (v * height as f32) as usize * ss;
        let mut sum = Vec3::ZERO;
        for dy in 0..ss {
            for dx in 0..ss {
                sum += colour[(y0 + dy) * w as usize + x0 + dx];
            }
        }
        linear_to_srgb(sum / (ss * ss) as f32)
    })
}

/// Tiles equally sized images into one, `columns` wide.
pub fn contact_sheet(images: &[Image], columns: usize) -> Image {
    let (w, h) = (images[0].width as usize, images[0].height as usize);
    let rows = images.len().div_ceil(columns);
    let mut pixels = vec![Vec3::splat(0.1); w * h * columns * rows];
    for (i, image) in images.iter().enumerate() {
        let (ox, oy) = ((i % columns) * w, (i / columns) * h);
        for y in 0..h {
            let dst = (oy + y) * w * columns + ox;
            pixels[dst..dst + w].copy_from_slice(&image.pixels[y * w..(y + 1) * w]);
        }
    }
    Image {
        width: (w * columns) as u32,
        height: (h * rows) as u32,
        pixels,
    }
}

/// One image of a preview sheet.
pub struct Shot {
    pub name: String,
    pub pose: Pose,
    pub camera: Camera,
}

fn shot(name: &str, pose: Pose, camera: Camera) -> Shot {
    Shot {
        name: name.to_string(),
        pose,
        camera,
    }
}

fn morphs(targets: &[(Target, f32)]) -> Pose {
    Pose {
        rotations: Vec::new(),
        morphs: targets.to_vec(),
    }
}

fn bones(rotations: &[(Joint, Quat)]) -> Pose {
    Pose {
        rotations: rotations.to_vec(),
        morphs: Vec::new(),
    }
}

fn face_camera() -> Camera {
    Camera {
        eye: Vec3::new(0.0, 1.575, 0.40),
        target: Vec3::new(0.0, 1.565, 0.0),
        fov_y_degrees: 22.0,
    }
}

/// The preview sheets: `portraits` (the README's expressions and a side view), `targets`
/// (neutral, then every morph target at full weight in glTF order) and `bones` (each joint
/// rotated the way the configs drive it).
pub fn sheets() -> Vec<(&'static str, Vec<Shot>)> {
    let side = Camera {
        eye: Vec3::new(0.55, 1.60, 0.30),
        target: Vec3::new(0.0, 1.56, 0.0),
        fov_y_degrees: 28.0,
    };
    let portraits = vec![
        shot("neutral", Pose::default(), portrait_camera()),
        shot(
            "mouth-open",
            morphs(&[(Target::JawOpen, 1.0)]),
            portrait_camera(),
        ),
        shot(
            "eyes-closed",
            morphs(&[(Target::EyeBlinkLeft, 1.0), (Target::EyeBlinkRight, 1.0)]),
            portrait_camera(),
        ),
        shot(
            "smile",
            morphs(&[
                (Target::MouthSmileLeft, 1.0),
                (Target::MouthSmileRight, 1.0),
            ]),
            portrait_camera(),
        ),
        shot(
            "head-turned",
            bones(&[
                (Joint::Head, Quat::from_rotation_y(0.5)),
                (Joint::LeftEye, Quat::from_rotation_y(0.3)),
                (Joint::RightEye, Quat::from_rotation_y(0.3)),
            ]),
            portrait_camera(),
        ),
        shot("side", Pose::default(), side),
    ];
    let mask_camera = Camera {
        eye: Vec3::new(0.30, 1.66, 0.42),
        target: Vec3::new(0.05, 1.64, 0.0),
        fov_y_degrees: 16.0,
    };
    let back = Camera {
        eye: Vec3::new(-0.35, 1.75, -0.50),
        target: Vec3::new(0.0, 1.58, 0.0),
        fov_y_degrees: 30.0,
    };
    let mut portraits = portraits;
    portraits.push(shot("mask", Pose::default(), mask_camera));
    portraits.push(shot("back", Pose::default(), back));
    let mut targets = vec![shot("neutral", Pose::default(), face_camera())];
    for target in Target::ALL {
        targets.push(shot(target.name(), morphs(&[(target, 1.0)]), face_camera()));
    }
    let rotations: [(&str, Joint, Quat); 8] = [
        ("Jaw", Joint::Jaw, Quat::from_rotation_x(0.3)),
        ("LeftEyelid", Joint::LeftEyelid, Quat::from_rotation_x(1.0)),
        (
            "RightEyelid",
            Joint::RightEyelid,
            Quat::from_rotation_x(0.8),
        ),
        ("LeftEye", Joint::LeftEye, Quat::from_rotation_y(0.35)),
        ("RightEye-up", Joint::RightEye, Quat::from_rotation_x(-0.3)),
        ("Head-pitch", Joint::Head, Quat::from_rotation_x(0.3)),
        ("Head-roll", Joint::Head, Quat::from_rotation_z(0.3)),
        ("Neck", Joint::Neck, Quat::from_rotation_y(0.5)),
    ];
    let bone_shots = rotations
        .into_iter()
        .map(|(name, joint, q)| shot(name, bones(&[(joint, q)]), portrait_camera()))
        .collect();
    vec![
        ("portraits", portraits),
        ("targets", targets),
        ("bones", bone_shots),
    ]
}
