//! kamen's own avatar model, independent of glTF and of the GPU: what [`Avatar::load`] makes.
//!
//! It is serializable because the page decodes avatars in a Web Worker (so a hostile or huge
//! file never freezes the page) and sends the result to the page as bytes
//! ([`Avatar::to_bytes`] / [`Avatar::from_bytes`]).

use std::sync::Arc;

use glam::{Mat3, Mat4, Quat, Vec3};
use serde::{Deserialize, Serialize};

use crate::LoadError;
use crate::constraint::Constraint;
use crate::look_at::LookAt;
use crate::mtoon::MToon;
use crate::spring::SpringBones;
use crate::vrm::{Expression, Humanoid};

/// A scene node with its rest transform.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Node {
    pub name: String,
    pub parent: Option<usize>,
    pub children: Vec<usize>,
    pub translation: Vec3,
    pub rotation: Quat,
    pub scale: Vec3,
    pub mesh: Option<usize>,
    pub skin: Option<usize>,
}

impl Node {
    pub fn local_matrix(&self, rotation: Quat) -> Mat4 {
        Mat4::from_scale_rotation_translation(self.scale, rotation, self.translation)
    }
}

/// One sparse morph target of a primitive: only the vertices it moves.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MorphTarget {
    #[serde(with = "crate::pod")]
    pub vertices: Vec<u32>,
    #[serde(with = "crate::pod")]
    pub positions: Vec<Vec3>,
    /// Normal deltas for the same vertices (zero where the file has none).
    #[serde(with = "crate::pod")]
    pub normals: Vec<Vec3>,
}

/// A triangle list with everything the renderer needs. Arrays read from the same accessors are
/// shared between primitives (files often give every primitive of a mesh the same vertices).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Primitive {
    #[serde(with = "crate::pod")]
    pub positions: Arc<[Vec3]>,
    #[serde(with = "crate::pod")]
    pub normals: Arc<[Vec3]>,
    #[serde(with = "crate::pod::option")]
    pub uvs: Option<Arc<[[f32; 2]]>>,
    /// Joint indices (into the node's skin) and weights, four per vertex; empty if unskinned.
    #[serde(with = "crate::pod")]
    pub joints: Arc<[[u16; 4]]>,
    #[serde(with = "crate::pod")]
    pub weights: Arc<[[f32; 4]]>,
    #[serde(with = "crate::pod")]
    pub indices: Arc<[u32]>,
    pub material: Option<usize>,
    pub targets: Vec<Arc<MorphTarget>>,
}

impl Primitive {
    /// How many of the four joint slots a skinning shader must blend for every vertex to come
    /// out as with all four: up to the last slot any vertex gives a non-zero weight (1, 2 or 4;
    /// 3 is rounded up to 4, the shader's other variant), 0 if unskinned. Most primitives of
    /// real avatars need fewer than four (kamen.glb's none more than 2; VALID's hair and eyes
    /// 1), and a software renderer pays for every joint matrix it reads per vertex.
    pub fn influences(&self) -> u8 {
        if self.joints.is_empty() {
            return 0;
        }
        let used = self
            .weights
            .iter()
            .filter_map(|w| w.iter().rposition(|&x| x != 0.0))
            .max()
            .map_or(1, |last| last + 1);
        if used == 3 { 4 } else { used as u8 }
    }
}

/// A glTF mesh: primitives sharing one set of morph weights.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Mesh {
    pub name: String,
    pub primitives: Vec<Primitive>,
    /// Morph target names (`mesh.extras.targetNames`), `target<i>` where missing.
    pub target_names: Vec<String>,
    pub default_weights: Vec<f32>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Skin {
    pub joints: Vec<usize>,
    pub inverse_bind_matrices: Vec<Mat4>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum AlphaMode {
    Opaque,
    Mask,
    Blend,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Material {
    pub name: String,
    pub base_color: [f32; 4],
    /// Index into [`Avatar::images`].
    pub base_color_image: Option<usize>,
    /// `KHR_texture_transform` of the base colour texture, on glTF's UV coordinates
    /// (`T · R · S`, identity without the extension).
    pub base_color_transform: Mat3,
    /// The `TEXCOORD_n` set the base colour texture reads.
    pub base_color_uv_set: u32,
    pub double_sided: bool,
    pub alpha_mode: AlphaMode,
    pub alpha_cutoff: f32,
    pub unlit: bool,
    /// VRM's toon material, when the file uses it for this material.
    pub mtoon: Option<Box<MToon>>,
}

/// A decoded image, RGBA8, rows from the top.
#[derive(Clone, Serialize, Deserialize)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    #[serde(with = "serde_bytes")]
    pub rgba: Vec<u8>,
}

impl std::fmt::Debug for Image {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Image({}x{})", self.width, self.height)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Format {
    Gltf,
    Vrm0,
    Vrm1,
}

/// A loaded avatar, independent of the GPU.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Avatar {
    pub format: Format,
    pub nodes: Vec<Node>,
    /// Every node once, parents before children (computed once: hierarchies can be deep).
    pub node_order: Vec<usize>,
    /// Root nodes of the displayed scene.
    pub roots: Vec<usize>,
    pub meshes: Vec<Mesh>,
    pub skins: Vec<Skin>,
    pub materials: Vec<Material>,
    pub images: Vec<Image>,
    /// Applied above the roots so the avatar faces +Z (VRM 0.x faces −Z).
    pub facing: Quat,
    pub humanoid: Humanoid,
    pub expressions: Vec<Expression>,
    /// VRM spring bones (none for plain glTF).
    pub springs: SpringBones,
    pub look_at: Option<LookAt>,
    /// VRM node constraints, in evaluation order.
    pub constraints: Vec<Constraint>,
}

impl Avatar {
    /// A node by exact name.
    pub fn node_by_name(&self, name: &str) -> Option<usize> {
        self.nodes.iter().position(|n| n.name == name)
    }

    /// Number of vertices over all primitives.
    pub fn vertex_count(&self) -> usize {
        self.meshes
            .iter()
            .flat_map(|m| &m.primitives)
            .map(|p| p.positions.len())
            .sum()
    }

    /// The nodes that draw a mesh, in scene order (only those under the scene's roots).
    pub fn mesh_nodes(&self) -> Vec<usize> {
        let mut out = Vec::new();
        let mut stack: Vec<usize> = self.roots.iter().rev().copied().collect();
        while let Some(n) = stack.pop() {
            if self.nodes[n].mesh.is_some() {
                out.push(n);
            }
            stack.extend(self.nodes[n].children.iter().rev());
        }
        out
    }

    /// The avatar as bytes for [`Avatar::from_bytes`] (what the page's loader worker sends).
    pub fn to_bytes(&self) -> Vec<u8> {
        postcard::to_allocvec(self).expect("an avatar always serializes")
    }

    /// An avatar from [`Avatar::to_bytes`].
    pub fn from_bytes(bytes: &[u8]) -> Result<Avatar, LoadError> {
        postcard::from_bytes(bytes)
            .map_err(|e| LoadError::Invalid(format!("the decoded avatar does not read back: {e}")))
    }
}
