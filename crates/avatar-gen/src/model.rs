//! The generated avatar before it becomes glTF: joints, skinned primitives with morph deltas,
//! materials and textures.

use glam::{Vec2, Vec3};

use crate::expressions::TARGET_COUNT;

/// The skeleton's joints, parents before children (the glTF node and skin joint order).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Joint {
    Hips,
    Spine,
    Chest,
    Neck,
    Head,
    Jaw,
    LeftEye,
    RightEye,
    LeftEyelid,
    RightEyelid,
}

impl Joint {
    pub const ALL: [Joint; 10] = [
        Joint::Hips,
        Joint::Spine,
        Joint::Chest,
        Joint::Neck,
        Joint::Head,
        Joint::Jaw,
        Joint::LeftEye,
        Joint::RightEye,
        Joint::LeftEyelid,
        Joint::RightEyelid,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Joint::Hips => "Hips",
            Joint::Spine => "Spine",
            Joint::Chest => "Chest",
            Joint::Neck => "Neck",
            Joint::Head => "Head",
            Joint::Jaw => "Jaw",
            Joint::LeftEye => "LeftEye",
            Joint::RightEye => "RightEye",
            Joint::LeftEyelid => "LeftEyelid",
            Joint::RightEyelid => "RightEyelid",
        }
    }

    pub fn parent(self) -> Option<Joint> {
        match self {
            Joint::Hips => None,
            Joint::Spine => Some(Joint::Hips),
            Joint::Chest => Some(Joint::Spine),
            Joint::Neck => Some(Joint::Chest),
            Joint::Head => Some(Joint::Neck),
            Joint::Jaw
            | Joint::LeftEye
            | Joint::RightEye
            | Joint::LeftEyelid
            | Joint::RightEyelid => Some(Joint::Head),
        }
    }

    pub fn index(self) -> usize {
        self as usize
    }
}

/// A joint of the skeleton by index: the body joints are `Joint::index()`, strand chains
/// follow them.
pub type JointIndex = u16;

impl From<Joint> for JointIndex {
    fn from(joint: Joint) -> JointIndex {
        joint.index() as JointIndex
    }
}

/// Up to four joint influences of one vertex; weights sum to 1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Influences(pub [(JointIndex, f32); 4]);

impl Influences {
    pub fn rigid(joint: impl Into<JointIndex>) -> Self {
        Influences([(joint.into(), 1.0), (0, 0.0), (0, 0.0), (0, 0.0)])
    }

    /// `b` with weight `t`, `a` with weight `1 − t`.
    pub fn blend(a: impl Into<JointIndex>, b: impl Into<JointIndex>, t: f32) -> Self {
        let (a, b) = (a.into(), b.into());
        let t = t.clamp(0.0, 1.0);
        if t <= 1e-4 || a == b {
            return Self::rigid(a);
        }
        if t >= 1.0 - 1e-4 {
            return Self::rigid(b);
        }
        Influences([(a, 1.0 - t), (b, t), (0, 0.0), (0, 0.0)])
    }
}

/// One joint of the skeleton: its name, parent and bind position (world, metres).
#[derive(Debug, Clone, PartialEq)]
pub struct JointNode {
    pub name: String,
    pub parent: Option<JointIndex>,
    pub position: Vec3,
}

/// The skeleton: the body joints in `Joint::ALL` order, then the strand chains' joints, each
/// after its parent (the glTF node and skin joint order).
#[derive(Debug, Clone, PartialEq)]
pub struct Skeleton {
    pub joints: Vec<JointNode>,
}

impl Skeleton {
    pub fn new(body: [Vec3; 10]) -> Skeleton {
        Skeleton {
            joints: Joint::ALL
                .iter()
                .map(|j| JointNode {
                    name: j.name().into(),
                    parent: j.parent().map(JointIndex::from),
                    position: body[j.index()],
                })
                .collect(),
        }
    }

    pub fn position(&self, joint: impl Into<JointIndex>) -> Vec3 {
        self.joints[joint.into() as usize].position
    }

    /// Adds a chain of joints at `points` (root first), named `name_0`, `name_1`, …, under
    /// `parent`; returns their indices.
    pub fn add_chain(
        &mut self,
        name: &str,
        parent: impl Into<JointIndex>,
        points: &[Vec3],
    ) -> Vec<JointIndex> {
        let mut parent = parent.into();
        points
            .iter()
            .enumerate()
            .map(|(k, &position)| {
                let index = self.joints.len() as JointIndex;
                self.joints.push(JointNode {
                    name: format!("{name}_{k}"),
                    parent: Some(parent),
                    position,
                });
                parent = index;
                index
            })
            .collect()
    }
}

/// Where a strand's joints lie along it: `count` joints evenly from root (0) to tip (1) of a
/// polyline, positions interpolated between its points.
pub fn chain_points(points: &[Vec3], count: usize) -> Vec<Vec3> {
    let last = (points.len() - 1) as f32;
    (0..count)
        .map(|k| {
            let at = last * k as f32 / (count - 1) as f32;
            let i = (at.floor() as usize).min(points.len() - 2);
            points[i].lerp(points[i + 1], at - i as f32)
        })
        .collect()
}

/// The influences of a point `along` (0 root … 1 tip) a strand skinned to `chain` (joints
/// evenly along it): the two joints around it, blended.
pub fn along_chain(chain: &[JointIndex], along: f32) -> Influences {
    let at = along.clamp(0.0, 1.0) * (chain.len() - 1) as f32;
    let k = (at.floor() as usize).min(chain.len() - 2);
    Influences::blend(chain[k], chain[k + 1], at - k as f32)
}

/// What a spring chain is (its settings in the VRM come from it).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StrandKind {
    Fringe,
    SideLock,
    Ahoge,
    Drawstring,
}

/// A chain of joints that swings (a VRM spring), root first; the last joint is its tail.
#[derive(Debug, Clone, PartialEq)]
pub struct Strand {
    pub kind: StrandKind,
    pub joints: Vec<JointIndex>,
}

/// Surface materials (glTF PBR metallic-roughness, no metal anywhere).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Material {
    Skin,
    Mouth,
    Teeth,
    Tongue,
    Eye,
    Lash,
    Brow,
    Hair,
    Hoodie,
    Accent,
    Mask,
}

/// Base colour textures generated for some materials.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum TextureKind {
    Skin,
    Eye,
    Hair,
    Mask,
}

pub struct MaterialInfo {
    pub name: &'static str,
    /// sRGB base colour; multiplied by the texture when there is one.
    pub srgb: [u8; 3],
    pub roughness: f32,
    pub texture: Option<TextureKind>,
}

impl Material {
    pub const ALL: [Material; 11] = [
        Material::Skin,
        Material::Mouth,
        Material::Teeth,
        Material::Tongue,
        Material::Eye,
        Material::Lash,
        Material::Brow,
        Material::Hair,
        Material::Hoodie,
        Material::Accent,
        Material::Mask,
    ];

    pub fn info(self) -> MaterialInfo {
        let (name, srgb, roughness, texture) = match self {
            Material::Skin => ("Skin", [255, 255, 255], 0.62, Some(TextureKind::Skin)),
            Material::Mouth => ("MouthInside", [92, 30, 38], 0.8, None),
            Material::Teeth => ("Teeth", [250, 247, 240], 0.35, None),
            Material::Tongue => ("Tongue", [214, 102, 112], 0.55, None),
            Material::Eye => ("Eye", [255, 255, 255], 0.12, Some(TextureKind::Eye)),
            Material::Lash => ("Lash", [40, 28, 44], 0.7, None),
            Material::Brow => ("Brow", [58, 50, 96], 0.75, None),
            Material::Hair => ("Hair", [255, 255, 255], 0.45, Some(TextureKind::Hair)),
            Material::Hoodie => ("Hoodie", [52, 58, 74], 0.85, None),
            Material::Accent => ("Accent", [236, 118, 92], 0.7, None),
            Material::Mask => ("FoxMask", [255, 255, 255], 0.4, Some(TextureKind::Mask)),
        };
        MaterialInfo {
            name,
            srgb,
            roughness,
            texture,
        }
    }
}

/// One draw call's worth of triangles: positions in the bind pose (metres, glTF axes).
#[derive(Default)]
pub struct Primitive {
    pub material: Option<Material>,
    pub positions: Vec<Vec3>,
    pub normals: Vec<Vec3>,
    pub uvs: Vec<Vec2>,
    pub indices: Vec<u32>,
    pub influences: Vec<Influences>,
    /// Per vertex, the position delta of every morph target (empty for unmorphed meshes).
    pub morphs: Vec<[Vec3; TARGET_COUNT]>,
}

impl Primitive {
    pub fn new(material: Material) -> Self {
        Primitive {
            material: Some(material),
            ..Default::default()
        }
    }

    pub fn material(&self) -> Material {
        self.material.expect("every primitive has a material")
    }

    pub fn vertex_count(&self) -> usize {
        self.positions.len()
    }

    pub fn triangle_count(&self) -> usize {
        self.indices.len() / 3
    }

    /// Appends another primitive's geometry (same material); its indices are rebased.
    pub fn append(&mut self, other: Primitive) {
        let base = self.positions.len() as u32;
        self.positions.extend(other.positions);
        self.normals.extend(other.normals);
        self.uvs.extend(other.uvs);
        self.influences.extend(other.influences);
        self.morphs.extend(other.morphs);
        self.indices
            .extend(other.indices.into_iter().map(|i| i + base));
    }

    /// Flips every triangle whose winding disagrees with its vertex normals, so the outside is
    /// always counter-clockwise whatever order a builder emitted.
    pub fn orient_to_normals(&mut self) {
        for tri in self.indices.chunks_exact_mut(3) {
            let [a, b, c] = [tri[0], tri[1], tri[2]].map(|i| i as usize);
            let face = (self.positions[b] - self.positions[a])
                .cross(self.positions[c] - self.positions[a]);
            let vertex_normals = self.normals[a] + self.normals[b] + self.normals[c];
            if face.dot(vertex_normals) < 0.0 {
                tri.swap(1, 2);
            }
        }
    }

    /// Adds a triangle wound so that its front faces `outward`.
    pub fn push_triangle_facing(&mut self, [a, b, c]: [u32; 3], outward: Vec3) {
        let [pa, pb, pc] = [a, b, c].map(|i| self.positions[i as usize]);
        if (pb - pa).cross(pc - pa).dot(outward) >= 0.0 {
            self.indices.extend([a, b, c]);
        } else {
            self.indices.extend([a, c, b]);
        }
    }

    /// Area-weighted vertex normals from the current winding.
    pub fn compute_normals(&mut self) {
        let mut normals = vec![Vec3::ZERO; self.positions.len()];
        for tri in self.indices.chunks_exact(3) {
            let [a, b, c] = [tri[0], tri[1], tri[2]].map(|i| i as usize);
            let face = (self.positions[b] - self.positions[a])
                .cross(self.positions[c] - self.positions[a]);
            for i in [a, b, c] {
                normals[i] += face;
            }
        }
        self.normals = normals
            .into_iter()
            .map(|n| n.normalize_or(Vec3::Y))
            .collect();
    }

    /// Orients every triangle towards `outward(position)` and then derives smooth normals: for
    /// surfaces built from point sets whose outside is known but whose winding is not.
    pub fn orient_towards(&mut self, outward: impl Fn(Vec3) -> Vec3) {
        self.normals = self.positions.iter().map(|&p| outward(p)).collect();
        self.orient_to_normals();
        self.compute_normals();
    }
}

/// Quad-grid triangle indices for `rows × cols` vertices laid out row-major from `base`;
/// `wrap` closes each row into a loop.
pub fn grid_indices(base: u32, rows: usize, cols: usize, wrap: bool) -> Vec<u32> {
    let mut indices = Vec::new();
    let col_quads = if wrap { cols } else { cols - 1 };
    for r in 0..rows - 1 {
        for c in 0..col_quads {
            let c1 = (c + 1) % cols;
            let at = |r: usize, c: usize| base + (r * cols + c) as u32;
            indices.extend([at(r, c), at(r + 1, c), at(r + 1, c1)]);
            indices.extend([at(r, c), at(r + 1, c1), at(r, c1)]);
        }
    }
    indices
}

/// Quad-grid indices for a surface closed in both directions (a torus): `rows` loops of
/// `cols` vertices, the last loop joined back to the first.
pub fn torus_indices(rows: usize, cols: usize) -> Vec<u32> {
    grid_indices(0, rows + 1, cols, true)
        .into_iter()
        .map(|i| i % (rows * cols) as u32)
        .collect()
}

/// Triangles joining a vertex loop of `cols` vertices starting at `ring` to a single `pole`.
pub fn fan_indices(ring: u32, cols: usize, pole: u32) -> Vec<u32> {
    (0..cols as u32)
        .flat_map(|c| [ring + c, ring + (c + 1) % cols as u32, pole])
        .collect()
}

pub struct Mesh {
    pub name: &'static str,
    pub primitives: Vec<Primitive>,
    /// Whether this mesh carries the morph targets (every primitive then has deltas).
    pub morphed: bool,
}

pub struct Texture {
    pub kind: TextureKind,
    pub width: u32,
    pub height: u32,
    /// sRGB, 8-bit RGB, row-major from the top.
    pub rgb: Vec<u8>,
}

impl Texture {
    pub fn name(&self) -> &'static str {
        match self.kind {
            TextureKind::Skin => "SkinColour",
            TextureKind::Eye => "EyeColour",
            TextureKind::Hair => "HairColour",
            TextureKind::Mask => "FoxMaskColour",
        }
    }
}

pub struct Avatar {
    pub skeleton: Skeleton,
    /// The chains of the skeleton that swing.
    pub strands: Vec<Strand>,
    pub meshes: Vec<Mesh>,
    pub textures: Vec<Texture>,
}

impl Avatar {
    pub fn joint_position(&self, joint: impl Into<JointIndex>) -> Vec3 {
        self.skeleton.position(joint)
    }

    pub fn triangle_count(&self) -> usize {
        self.meshes
            .iter()
            .flat_map(|m| &m.primitives)
            .map(Primitive::triangle_count)
            .sum()
    }

    pub fn vertex_count(&self) -> usize {
        self.meshes
            .iter()
            .flat_map(|m| &m.primitives)
            .map(Primitive::vertex_count)
            .sum()
    }
}
