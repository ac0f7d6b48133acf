//! Spring bones: VRM 0.x `secondaryAnimation` and VRM 1.0 `VRMC_springBone` (with
//! `VRMC_springBone_extended_collider`), simulated as the specification's reference
//! implementation does (three-vrm's `VRMSpringBoneJoint`): verlet integration of each joint's
//! tail in world or center space, stiffness towards the rest direction, gravity, drag, sphere,
//! capsule and plane colliders, the tail kept at the bone's length, the joint turned to it.
//!
//! "World" here is the avatar's own space (its facing applied, not the page's placement), so
//! laying several avatars out never jolts their hair. [`SpringState::advance`] runs the
//! simulation at a fixed step whatever the render rate.

use std::collections::BTreeSet;

use glam::{Mat4, Quat, Vec3};
use serde_json::Value;

use crate::LoadError;
use crate::model::{Avatar, Node};
use crate::order;

/// The fixed simulation step (seconds).
pub const STEP: f32 = 1.0 / 60.0;
/// At most this many steps per [`SpringState::advance`]; a longer pause (a hidden tab) skips
/// ahead instead of freezing the page to catch up.
const MAX_STEPS_PER_ADVANCE: u32 = 10;
/// Most joints, and joint × collider tests per step, a file may ask for (real avatars have a
/// few hundred and a few thousand): each step costs their number.
const MAX_JOINTS: usize = 4096;
const MAX_COLLISION_TESTS: usize = 65536;
/// Length of VRM 0.x's virtual tail behind a chain's last node (metres, in its local space).
const VRM0_TAIL_LENGTH: f32 = 0.07;

/// A collider's shape, in its node's local coordinates.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Shape {
    /// `inside`: the joint is kept inside the sphere instead of out of it.
    Sphere {
        offset: Vec3,
        radius: f32,
        inside: bool,
    },
    Capsule {
        offset: Vec3,
        tail: Vec3,
        radius: f32,
        inside: bool,
    },
    /// Joints stay on the side the normal points to.
    Plane { offset: Vec3, normal: Vec3 },
}

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Collider {
    pub node: usize,
    pub shape: Shape,
}

/// How one joint moves.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Settings {
    pub stiffness: f32,
    pub gravity_power: f32,
    pub gravity_dir: Vec3,
    pub drag: f32,
    pub hit_radius: f32,
}

impl Default for Settings {
    /// three-vrm's defaults for values a file leaves out.
    fn default() -> Settings {
        Settings {
            stiffness: 1.0,
            gravity_power: 0.0,
            gravity_dir: Vec3::NEG_Y,
            drag: 0.4,
            hit_radius: 0.0,
        }
    }
}

/// A node turned by the simulation towards where its tail (its child, or VRM 0.x's virtual
/// tail) swings.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Joint {
    pub node: usize,
    /// The tail node; `None` for VRM 0.x's last node, whose tail is [`VRM0_TAIL_LENGTH`]
    /// along its own offset from its parent.
    pub child: Option<usize>,
    pub settings: Settings,
    /// Indices into [`SpringBones::colliders`].
    pub colliders: Vec<usize>,
    /// The node whose space the tails move in (`None`: world).
    pub center: Option<usize>,
}

/// An avatar's spring bones: joints in update order (every joint after the joints it depends
/// on) and their colliders.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SpringBones {
    pub joints: Vec<Joint>,
    pub colliders: Vec<Collider>,
}

fn vec3(value: &Value) -> Option<Vec3> {
    let a = value.as_array()?;
    (a.len() == 3).then(|| {
        Vec3::new(
            a[0].as_f64().unwrap_or(0.0) as f32,
            a[1].as_f64().unwrap_or(0.0) as f32,
            a[2].as_f64().unwrap_or(0.0) as f32,
        )
    })
}

fn xyz(value: &Value) -> Option<Vec3> {
    value.as_object()?;
    let c = |k: &str| value[k].as_f64().unwrap_or(0.0) as f32;
    Some(Vec3::new(c("x"), c("y"), c("z")))
}

fn number(value: &Value, default: f32) -> f32 {
    value.as_f64().map_or(default, |v| v as f32)
}

fn index(value: &Value) -> Option<usize> {
    value.as_u64().map(|v| v as usize)
}

fn broken(what: &str) -> LoadError {
    LoadError::Invalid(format!("spring bones: {what}"))
}

impl SpringBones {
    /// The spring bones of a VRM 1.0 (`VRMC_springBone`) or 0.x (`VRM.secondaryAnimation`)
    /// file; none for other files.
    pub(crate) fn parse(
        json: &Value,
        nodes: &[Node],
        node_order: &[usize],
    ) -> Result<SpringBones, LoadError> {
        let node = |value: &Value, what: &str| -> Result<usize, LoadError> {
            index(value)
                .filter(|&n| n < nodes.len())
                .ok_or_else(|| broken(&format!("{what} names a missing node ({value})")))
        };
        let extensions = &json["extensions"];
        let mut springs = SpringBones::default();
        if let Some(ext) = extensions.get("VRMC_springBone") {
            for (i, c) in ext["colliders"]
                .as_array()
                .into_iter()
                .flatten()
                .enumerate()
            {
                let at = node(&c["node"], &format!("collider {i}"))?;
                let extended = &c["extensions"]["VRMC_springBone_extended_collider"];
                let shape = if extended["specVersion"] == "1.0" {
                    parse_shape(&extended["shape"], true)
                } else {
                    None
                }
                .or_else(|| parse_shape(&c["shape"], false))
                .ok_or_else(|| broken(&format!("collider {i} has no sphere, capsule or plane")))?;
                springs.colliders.push(Collider { node: at, shape });
            }
            let groups: Vec<Vec<usize>> = ext["colliderGroups"]
                .as_array()
                .into_iter()
                .flatten()
                .enumerate()
                .map(|(g, group)| {
                    group["colliders"]
                        .as_array()
                        .into_iter()
                        .flatten()
                        .map(|c| {
                            index(c)
                                .filter(|&c| c < springs.colliders.len())
                                .ok_or_else(|| {
                                    broken(&format!("collider group {g} names a missing collider"))
                                })
                        })
                        .collect()
                })
                .collect::<Result<_, _>>()?;
            for (s, spring) in ext["springs"].as_array().into_iter().flatten().enumerate() {
                let colliders = group_colliders(&spring["colliderGroups"], &groups, s)?;
                let center = match spring.get("center") {
                    Some(c) => Some(node(c, &format!("spring {s}'s center"))?),
                    None => None,
                };
                let chain: Vec<&Value> =
                    spring["joints"].as_array().into_iter().flatten().collect();
                for pair in chain.windows(2) {
                    let head = node(&pair[0]["node"], &format!("spring {s}'s joint"))?;
                    let tail = node(&pair[1]["node"], &format!("spring {s}'s joint"))?;
                    if !is_ancestor(nodes, head, tail) {
                        return Err(broken(&format!(
                            "spring {s}: joint node {head} is not an ancestor of the next, {tail}"
                        )));
                    }
                    let j = pair[0];
                    let d = Settings::default();
                    springs.joints.push(Joint {
                        node: head,
                        child: Some(tail),
                        settings: Settings {
                            stiffness: number(&j["stiffness"], d.stiffness),
                            gravity_power: number(&j["gravityPower"], d.gravity_power),
                            gravity_dir: vec3(&j["gravityDir"]).unwrap_or(d.gravity_dir),
                            drag: number(&j["dragForce"], d.drag),
                            hit_radius: number(&j["hitRadius"], d.hit_radius),
                        },
                        colliders: colliders.clone(),
                        center,
                    });
                }
            }
        } else if let Some(secondary) = extensions["VRM"].get("secondaryAnimation") {
            let mut groups = Vec::new();
            for (g, group) in secondary["colliderGroups"]
                .as_array()
                .into_iter()
                .flatten()
                .enumerate()
            {
                let at = node(&group["node"], &format!("collider group {g}"))?;
                let mut members = Vec::new();
                for c in group["colliders"].as_array().into_iter().flatten() {
                    // VRM 0.x stores Unity's left-handed offsets: z is mirrored.
                    let o = xyz(&c["offset"]).unwrap_or(Vec3::ZERO);
                    members.push(springs.colliders.len());
                    springs.colliders.push(Collider {
                        node: at,
                        shape: Shape::Sphere {
                            offset: Vec3::new(o.x, o.y, -o.z),
                            radius: number(&c["radius"], 0.0),
                            inside: false,
                        },
                    });
                }
                groups.push(members);
            }
            for (g, group) in secondary["boneGroups"]
                .as_array()
                .into_iter()
                .flatten()
                .enumerate()
            {
                let colliders = group_colliders(&group["colliderGroups"], &groups, g)?;
                // -1 (or nothing) is world space.
                let center = group["center"]
                    .as_i64()
                    .filter(|&c| c >= 0)
                    .map(|c| node(&Value::from(c), &format!("bone group {g}'s center")))
                    .transpose()?;
                let d = Settings::default();
                let settings = Settings {
                    // The field is spelt so in VRM 0.x.
                    stiffness: number(&group["stiffiness"], d.stiffness),
                    gravity_power: number(&group["gravityPower"], d.gravity_power),
                    gravity_dir: xyz(&group["gravityDir"]).unwrap_or(d.gravity_dir),
                    drag: number(&group["dragForce"], d.drag),
                    hit_radius: number(&group["hitRadius"], d.hit_radius),
                };
                for root in group["bones"].as_array().into_iter().flatten() {
                    let root = node(root, &format!("bone group {g}"))?;
                    // Every node under the root sways, each towards its first child.
                    let mut stack = vec![root];
                    while let Some(n) = stack.pop() {
                        springs.joints.push(Joint {
                            node: n,
                            child: nodes[n].children.first().copied(),
                            settings,
                            colliders: colliders.clone(),
                            center,
                        });
                        stack.extend(nodes[n].children.iter().rev());
                    }
                }
            }
        }
        let pairs: usize = springs.joints.iter().map(|j| j.colliders.len()).sum();
        if springs.joints.len() > MAX_JOINTS || pairs > MAX_COLLISION_TESTS {
            return Err(broken(&format!(
                "{} joints testing {pairs} colliders in all: kamen simulates at most {MAX_JOINTS} joints and {MAX_COLLISION_TESTS} collider tests",
                springs.joints.len()
            )));
        }
        springs.sort(nodes, node_order);
        Ok(springs)
    }

    /// Orders the joints so that each comes after the joints on its parent's ancestry and on
    /// its colliders' ancestry (as three-vrm's `VRMSpringBoneManager` does), keeping the file's
    /// order otherwise; a circular dependency is broken, as three-vrm breaks it.
    fn sort(&mut self, nodes: &[Node], node_order: &[usize]) {
        let mut at_node: Vec<Vec<usize>> = vec![Vec::new(); nodes.len()];
        for (j, joint) in self.joints.iter().enumerate() {
            at_node[joint.node].push(j);
        }
        let marked: Vec<bool> = at_node.iter().map(|j| !j.is_empty()).collect();
        let nearest = order::nearest_marked(nodes, node_order, &marked);
        let (sorted, _) = order::dependency_order(self.joints.len(), |j| {
            let joint = &self.joints[j];
            let parent = nodes[joint.node].parent;
            let colliders = joint
                .colliders
                .iter()
                .map(|&c| Some(self.colliders[c].node));
            std::iter::once(parent)
                .chain(colliders)
                .flatten()
                .filter_map(|n| nearest[n])
                .flat_map(|n| at_node[n].iter().copied())
                .collect()
        });
        self.joints = sorted.into_iter().map(|j| self.joints[j].clone()).collect();
    }

    pub fn is_empty(&self) -> bool {
        self.joints.is_empty()
    }
}

fn parse_shape(shape: &Value, extended: bool) -> Option<Shape> {
    let inside = |s: &Value| extended && s["inside"].as_bool().unwrap_or(false);
    if let Some(s) = shape.get("sphere") {
        return Some(Shape::Sphere {
            offset: vec3(&s["offset"]).unwrap_or(Vec3::ZERO),
            radius: number(&s["radius"], 0.0),
            inside: inside(s),
        });
    }
    if let Some(s) = shape.get("capsule") {
        return Some(Shape::Capsule {
            offset: vec3(&s["offset"]).unwrap_or(Vec3::ZERO),
            tail: vec3(&s["tail"]).unwrap_or(Vec3::ZERO),
            radius: number(&s["radius"], 0.0),
            inside: inside(s),
        });
    }
    if extended && let Some(s) = shape.get("plane") {
        return Some(Shape::Plane {
            offset: vec3(&s["offset"]).unwrap_or(Vec3::ZERO),
            normal: vec3(&s["normal"]).unwrap_or(Vec3::Z),
        });
    }
    None
}

/// The colliders of the groups a spring names, each once.
fn group_colliders(
    names: &Value,
    groups: &[Vec<usize>],
    spring: usize,
) -> Result<Vec<usize>, LoadError> {
    let mut colliders = BTreeSet::new();
    let mut ordered = Vec::new();
    for g in names.as_array().into_iter().flatten() {
        let group = index(g)
            .and_then(|g| groups.get(g))
            .ok_or_else(|| broken(&format!("spring {spring} names a missing collider group")))?;
        for &c in group {
            if colliders.insert(c) {
                ordered.push(c);
            }
        }
    }
    Ok(ordered)
}

fn is_ancestor(nodes: &[Node], ancestor: usize, mut node: usize) -> bool {
    while let Some(p) = nodes[node].parent {
        if p == ancestor {
            return true;
        }
        node = p;
    }
    false
}

/// One joint's simulation state.
#[derive(Debug, Clone)]
struct JointState {
    /// Tail positions now and one step ago, in center space.
    current_tail: Vec3,
    prev_tail: Vec3,
    /// The tail's rest direction in the joint's local space.
    bone_axis: Vec3,
    /// The tail's rest offset in the joint's local space.
    local_tail: Vec3,
    initial_local: Mat4,
    initial_rotation: Quat,
    /// The rotation the simulation last gave the joint.
    rotation: Quat,
    /// Where the tail node was at the end of the last step (world): the bone's length is
    /// measured to it, as three-vrm measures it to the child's last world matrix.
    child_position: Vec3,
}

/// The running simulation of one avatar's spring bones.
#[derive(Debug, Clone)]
pub struct SpringState {
    joints: Vec<JointState>,
    /// Whether each node is some joint's (its subtree is refreshed joint by joint).
    is_joint: Vec<bool>,
    /// Time not yet simulated (seconds).
    pending: f32,
}

/// The translation of a matrix.
fn position(m: &Mat4) -> Vec3 {
    m.w_axis.truncate()
}

/// `m`'s linear part applied to `v`, normalized (three.js's `transformDirection`).
fn direction(m: &Mat4, v: Vec3) -> Vec3 {
    m.transform_vector3(v).normalize_or_zero()
}

impl SpringState {
    /// The simulation at rest: every tail where the rest pose puts it.
    pub fn new(avatar: &Avatar) -> SpringState {
        let rest: Vec<Quat> = avatar.nodes.iter().map(|n| n.rotation).collect();
        let world = avatar_world(avatar, &rest);
        let mut is_joint = vec![false; avatar.nodes.len()];
        let joints = avatar
            .springs
            .joints
            .iter()
            .map(|j| {
                is_joint[j.node] = true;
                let node = &avatar.nodes[j.node];
                let local_tail = match j.child {
                    Some(c) => avatar.nodes[c].translation,
                    None => node.translation.normalize_or_zero() * VRM0_TAIL_LENGTH,
                };
                let to_center = center_inverse(&world, j.center);
                let tail_world = world[j.node].transform_point3(local_tail);
                let tail = to_center.transform_point3(tail_world);
                JointState {
                    child_position: tail_world,
                    current_tail: tail,
                    prev_tail: tail,
                    bone_axis: local_tail.normalize_or_zero(),
                    local_tail,
                    initial_local: node.local_matrix(node.rotation),
                    initial_rotation: node.rotation,
                    rotation: node.rotation,
                }
            })
            .collect();
        SpringState {
            joints,
            is_joint,
            pending: 0.0,
        }
    }

    /// Simulates `elapsed` more seconds in fixed [`STEP`]s, the rest of the pose (`rotations`,
    /// every other node as the mapping set it) moving as it is now; then writes the joints'
    /// rotations into `rotations`.
    pub fn advance(&mut self, avatar: &Avatar, rotations: &mut [Quat], elapsed: f32) {
        self.pending += elapsed.max(0.0);
        let mut steps = 0;
        while self.pending >= STEP {
            self.pending -= STEP;
            steps += 1;
            if steps > MAX_STEPS_PER_ADVANCE {
                self.pending = 0.0;
                break;
            }
            self.step(avatar, rotations, STEP);
        }
        self.write(avatar, rotations);
    }

    /// Writes the joints' current rotations into a pose.
    pub fn write(&self, avatar: &Avatar, rotations: &mut [Quat]) {
        for (joint, state) in avatar.springs.joints.iter().zip(&self.joints) {
            rotations[joint.node] = state.rotation;
        }
    }

    /// One simulation step of `dt` seconds (three-vrm's `VRMSpringBoneManager.update`): the
    /// joints in order, each from its parent's newest transform.
    pub fn step(&mut self, avatar: &Avatar, rotations: &mut [Quat], dt: f32) {
        if dt <= 0.0 || self.joints.is_empty() {
            return;
        }
        self.write(avatar, rotations);
        let mut world = avatar_world(avatar, rotations);
        for (joint, state) in avatar.springs.joints.iter().zip(&mut self.joints) {
            let node = &avatar.nodes[joint.node];
            let parent = node
                .parent
                .map_or(Mat4::from_quat(avatar.facing), |p| world[p]);
            world[joint.node] = parent * node.local_matrix(state.rotation);
            let head = position(&world[joint.node]);
            let tail_now = match joint.child {
                Some(_) => state.child_position,
                None => world[joint.node].transform_point3(state.local_tail),
            };
            let length = (head - tail_now).length();
            let s = &joint.settings;
            let axis = direction(&parent, direction(&state.initial_local, state.bone_axis));
            let from_center = joint.center.map_or(Mat4::IDENTITY, |c| world[c]);
            let to_center = center_inverse(&world, joint.center);
            let inertia = (state.current_tail - state.prev_tail) * (1.0 - s.drag);
            let mut next = from_center.transform_point3(state.current_tail + inertia)
                + axis * (s.stiffness * dt)
                + s.gravity_dir * (s.gravity_power * dt);
            next = head + (next - head).normalize_or_zero() * length;
            for &c in &joint.colliders {
                let collider = &avatar.springs.colliders[c];
                let (distance, push) =
                    collide(&collider.shape, &world[collider.node], next, s.hit_radius);
                if distance < 0.0 {
                    next += push * -distance;
                    next = head + (next - head).normalize_or_zero() * length;
                }
            }
            state.prev_tail = state.current_tail;
            state.current_tail = to_center.transform_point3(next);
            let to_initial = (parent * state.initial_local).inverse();
            let towards = to_initial.transform_point3(next).normalize_or_zero();
            state.rotation = (state.initial_rotation
                * Quat::from_rotation_arc(state.bone_axis, towards))
            .normalize();
            rotations[joint.node] = state.rotation;
            world[joint.node] = parent * node.local_matrix(state.rotation);
            refresh_subtree(avatar, rotations, &mut world, &self.is_joint, joint.node);
        }
        for (joint, state) in avatar.springs.joints.iter().zip(&mut self.joints) {
            if let Some(c) = joint.child {
                state.child_position = position(&world[c]);
            }
        }
    }

    /// Whether `node` is turned by a spring joint.
    pub fn moves(&self, node: usize) -> bool {
        self.is_joint.get(node).copied().unwrap_or(false)
    }
}

/// World matrices in the avatar's own space (its facing, no placement).
fn avatar_world(avatar: &Avatar, rotations: &[Quat]) -> Vec<Mat4> {
    crate::skeleton::world_matrices(avatar, rotations, Mat4::IDENTITY)
}

fn center_inverse(world: &[Mat4], center: Option<usize>) -> Mat4 {
    center.map_or(Mat4::IDENTITY, |c| world[c].inverse())
}

/// Recomputes the world matrices under `node` from its own, down to (not into) other joints,
/// which recompute theirs when their turn comes (so a step costs the nodes once).
fn refresh_subtree(
    avatar: &Avatar,
    rotations: &[Quat],
    world: &mut [Mat4],
    is_joint: &[bool],
    node: usize,
) {
    let mut stack: Vec<usize> = avatar.nodes[node].children.clone();
    while let Some(n) = stack.pop() {
        let parent = avatar.nodes[n].parent.expect("a child has a parent");
        world[n] = world[parent] * avatar.nodes[n].local_matrix(rotations[n]);
        if !is_joint[n] {
            stack.extend(&avatar.nodes[n].children);
        }
    }
}

/// Signed distance of a joint's sphere (`point`, `radius`) from a collider (negative when
/// they overlap) and the direction that separates them (three-vrm's `calculateCollision`).
fn collide(shape: &Shape, node_world: &Mat4, point: Vec3, radius: f32) -> (f32, Vec3) {
    // The collider's frame: the node's rotation and scale, its origin at the offset.
    let at = |offset: Vec3| node_world.transform_point3(offset);
    let sphere = |to: Vec3, r: f32, inside: bool| {
        let length = to.length();
        let distance = if inside {
            r - radius - length
        } else {
            length - radius - r
        };
        let push = if inside {
            -to.normalize_or_zero()
        } else {
            to.normalize_or_zero()
        };
        (distance, push)
    };
    match *shape {
        Shape::Sphere {
            offset,
            radius: r,
            inside,
        } => sphere(point - at(offset), r, inside),
        Shape::Capsule {
            offset,
            tail,
            radius: r,
            inside,
        } => {
            let start = at(offset);
            let along = node_world.transform_vector3(tail - offset);
            let mut to = point - start;
            let dot = along.dot(to);
            let length_sq = along.length_squared();
            if dot > 0.0 {
                to -= if length_sq <= dot {
                    along
                } else {
                    along * (dot / length_sq)
                };
            }
            sphere(to, r, inside)
        }
        Shape::Plane { offset, normal } => {
            let n = glam::Mat3::from_mat4(*node_world)
                .inverse()
                .transpose()
                .mul_vec3(normal)
                .normalize_or_zero();
            ((point - at(offset)).dot(n) - radius, n)
        }
    }
}
