//! Poses, world transforms, joint (skinning) matrices, CPU skinning and head framing.

use glam::{Mat4, Quat, Vec3};

use crate::expression::Expressions;
use crate::model::{Avatar, Primitive, Skin};

/// What the mapping writes each frame: local rotations of every node and morph weights of
/// every mesh.
#[derive(Debug, Clone, PartialEq)]
pub struct Pose {
    pub rotations: Vec<Quat>,
    pub weights: Vec<Vec<f32>>,
    /// A VRM's expressions after their overrides, and what they do to its materials.
    pub expressions: Expressions,
}

impl Pose {
    /// The file's rest pose and default morph weights.
    pub fn rest(avatar: &Avatar) -> Pose {
        Pose {
            rotations: avatar.nodes.iter().map(|n| n.rotation).collect(),
            weights: avatar
                .meshes
                .iter()
                .map(|m| m.default_weights.clone())
                .collect(),
            expressions: Expressions::default(),
        }
    }
}

/// World matrix of every node: `placement · facing · parent chain · local`.
pub fn world_matrices(avatar: &Avatar, rotations: &[Quat], placement: Mat4) -> Vec<Mat4> {
    let top = placement * Mat4::from_quat(avatar.facing);
    let mut world = vec![Mat4::IDENTITY; avatar.nodes.len()];
    for &n in &avatar.node_order {
        let node = &avatar.nodes[n];
        let parent = node.parent.map_or(top, |p| world[p]);
        world[n] = parent * node.local_matrix(rotations[n]);
    }
    world
}

/// The glTF joint matrices of a skinned mesh node:
/// `inverse(world(mesh node)) · world(joint) · inverseBindMatrix`, so that
/// `world(mesh node) · Σ wᵢ·jointᵢ · p` is the skinned world position.
pub fn joint_matrices(avatar: &Avatar, mesh_node: usize, world: &[Mat4]) -> Vec<Mat4> {
    let Some(skin) = avatar.nodes[mesh_node].skin else {
        return Vec::new();
    };
    let skin = &avatar.skins[skin];
    let inverse_mesh = world[mesh_node].inverse();
    skin.joints
        .iter()
        .zip(&skin.inverse_bind_matrices)
        .map(|(&joint, ibm)| inverse_mesh * world[joint] * *ibm)
        .collect()
}

/// The bind-space box of the vertices each joint of a skinned primitive moves, by the joint's
/// slot in the skin, for bounding the primitive as posed ([`posed_joint_bounds`]).
pub fn joint_bounds(prim: &Primitive) -> Vec<(usize, Bounds)> {
    let mut by_slot: Vec<Option<Bounds>> = Vec::new();
    for (p, (j, w)) in prim
        .positions
        .iter()
        .zip(prim.joints.iter().zip(prim.weights.iter()))
    {
        for k in (0..4).filter(|&k| w[k] > 0.0) {
            let slot = j[k] as usize;
            if by_slot.len() <= slot {
                by_slot.resize(slot + 1, None);
            }
            let b = &mut by_slot[slot];
            *b = Some(b.map_or(Bounds { min: *p, max: *p }, |b| b.including(*p)));
        }
    }
    by_slot
        .into_iter()
        .enumerate()
        .filter_map(|(slot, b)| b.map(|b| (slot, b)))
        .collect()
}

/// Each joint's box of a skinned primitive ([`joint_bounds`]) moved by its joint as posed by
/// `world`, by slot, and the largest scale of those joints' matrices (world units per
/// bind-space unit).
pub fn posed_joint_bounds(
    skin: &Skin,
    joint_bounds: &[(usize, Bounds)],
    world: &[Mat4],
) -> (Vec<(usize, Bounds)>, f32) {
    let mut scale = 0.0f32;
    let moved = joint_bounds
        .iter()
        .filter_map(|&(slot, b)| {
            let m = world[*skin.joints.get(slot)?] * *skin.inverse_bind_matrices.get(slot)?;
            scale = scale.max(max_scale(m));
            Some((slot, b.transformed(m)))
        })
        .collect();
    (moved, scale)
}

/// The largest scale `m` applies along any of its axes (mirroring aside).
pub fn max_scale(m: Mat4) -> f32 {
    m.x_axis
        .truncate()
        .length()
        .max(m.y_axis.truncate().length())
        .max(m.z_axis.truncate().length())
}

/// The world box holding every vertex of a skinned primitive posed as [`posed_joint_bounds`]
/// moves its joints' boxes (morphs aside): linear blend skinning keeps a vertex within the
/// hull of where its joints move it, so within the union of its joints' moved boxes.
pub fn union(boxes: &[(usize, Bounds)]) -> Option<Bounds> {
    Bounds::of(boxes.iter().flat_map(|(_, b)| [b.min, b.max]))
}

/// World positions of one primitive's vertices (CPU linear blend skinning), from the given
/// (possibly morphed) positions.
pub fn skin_positions(
    avatar: &Avatar,
    mesh_node: usize,
    primitive: usize,
    positions: &[Vec3],
    world: &[Mat4],
) -> Vec<Vec3> {
    let node = &avatar.nodes[mesh_node];
    let mesh = &avatar.meshes[node.mesh.expect("a mesh node")];
    let prim = &mesh.primitives[primitive];
    let model = world[mesh_node];
    if prim.joints.is_empty() || node.skin.is_none() {
        return positions
            .iter()
            .map(|p| model.transform_point3(*p))
            .collect();
    }
    let joints = joint_matrices(avatar, mesh_node, world);
    positions
        .iter()
        .zip(prim.joints.iter().zip(prim.weights.iter()))
        .map(|(p, (j, w))| {
            let mut skin = Mat4::ZERO;
            for k in 0..4 {
                if w[k] > 0.0 {
                    skin += joints[j[k] as usize] * w[k];
                }
            }
            model.transform_point3(skin.transform_point3(*p))
        })
        .collect()
}

/// An axis-aligned box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bounds {
    pub min: Vec3,
    pub max: Vec3,
}

impl Bounds {
    pub fn of(points: impl Iterator<Item = Vec3>) -> Option<Bounds> {
        points.fold(None, |b: Option<Bounds>, p| {
            Some(b.map_or(Bounds { min: p, max: p }, |b| b.including(p)))
        })
    }

    /// This box grown to hold `p`.
    pub fn including(self, p: Vec3) -> Bounds {
        Bounds {
            min: self.min.min(p),
            max: self.max.max(p),
        }
    }

    pub fn center(&self) -> Vec3 {
        (self.min + self.max) * 0.5
    }

    pub fn size(&self) -> Vec3 {
        self.max - self.min
    }

    /// The box around this one's eight corners moved by `m`.
    pub fn transformed(&self, m: Mat4) -> Bounds {
        let corner = |k: usize| {
            Vec3::select(
                glam::BVec3::new(k & 1 != 0, k & 2 != 0, k & 4 != 0),
                self.max,
                self.min,
            )
        };
        Bounds::of((0..8).map(|k| m.transform_point3(corner(k)))).expect("eight corners")
    }

    /// How far `p` is from the box (0 inside it).
    pub fn distance_to(&self, p: Vec3) -> f32 {
        p.clamp(self.min, self.max).distance(p)
    }
}

/// Where the avatar's head is at rest (world space with the given placement): the bounds of
/// the vertices mostly weighted to the head bone or its children, else the whole model.
/// Also returns the bounds of the whole avatar.
pub fn head_bounds(
    avatar: &Avatar,
    head: Option<usize>,
    placement: Mat4,
) -> Option<(Bounds, Bounds)> {
    let pose = Pose::rest(avatar);
    let world = world_matrices(avatar, &pose.rotations, placement);
    // One pass, parents first: whether each node is the head bone or below it.
    let mut below_head = vec![false; avatar.nodes.len()];
    if let Some(h) = head {
        for &n in &avatar.node_order {
            below_head[n] = n == h || avatar.nodes[n].parent.is_some_and(|p| below_head[p]);
        }
    }
    let under_head = |n: usize| below_head[n];
    let mut all = Vec::new();
    let mut head_points = Vec::new();
    for n in avatar.mesh_nodes() {
        let node = &avatar.nodes[n];
        let mesh = &avatar.meshes[node.mesh.expect("a mesh node")];
        for (pi, prim) in mesh.primitives.iter().enumerate() {
            let points = skin_positions(avatar, n, pi, &prim.positions, &world);
            for (v, p) in points.iter().enumerate() {
                let on_head = match (node.skin, prim.joints.get(v)) {
                    (Some(skin), Some(j)) => {
                        let joints = &avatar.skins[skin].joints;
                        let w = prim.weights[v];
                        let head_weight: f32 = (0..4)
                            // Unweighted slots may name any joint (the loader allows it).
                            .filter(|&k| w[k] > 0.0 && under_head(joints[j[k] as usize]))
                            .map(|k| w[k])
                            .sum();
                        head_weight > 0.5
                    }
                    _ => under_head(n),
                };
                if on_head {
                    head_points.push(*p);
                }
            }
            all.extend(points);
        }
    }
    let whole = Bounds::of(all.iter().copied())?;
    // Without a head bone the whole model is framed.
    let head = Bounds::of(head_points.into_iter()).unwrap_or(whole);
    Some((head, whole))
}
