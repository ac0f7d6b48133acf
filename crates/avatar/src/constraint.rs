//! VRM 1.0 node constraints (`VRMC_node_constraint`): roll, aim and rotation constraints that
//! turn a node from another one's rotation or position, as three-vrm's
//! `VRMNodeConstraintManager` evaluates them (sources before the constraints that read them).

use glam::{Mat4, Quat, Vec3};
use serde_json::Value;

use crate::LoadError;
use crate::model::{Avatar, Node};
use crate::order;

/// Most constraints a file may have (real avatars have a handful; each aim constraint costs a
/// pass over the nodes every frame).
const MAX_CONSTRAINTS: usize = 256;

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Kind {
    /// Takes the source's rotation (relative to its rest) about one local axis only.
    Roll { axis: Vec3 },
    /// Points one local axis at the source.
    Aim { axis: Vec3 },
    /// Takes the source's rotation relative to its rest.
    Rotation,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Constraint {
    pub destination: usize,
    pub source: usize,
    pub kind: Kind,
    /// 0: the destination at rest … 1: fully constrained (slerp in between).
    pub weight: f32,
}

fn broken(node: usize, what: &str) -> LoadError {
    LoadError::Invalid(format!("node {node}'s VRMC_node_constraint {what}"))
}

/// The constraints of a file's nodes, in evaluation order.
pub(crate) fn parse(
    json: &Value,
    nodes: &[Node],
    node_order: &[usize],
) -> Result<Vec<Constraint>, LoadError> {
    let mut constraints = Vec::new();
    for (n, node) in json["nodes"].as_array().into_iter().flatten().enumerate() {
        let Some(ext) = node["extensions"].get("VRMC_node_constraint") else {
            continue;
        };
        let c = &ext["constraint"];
        let (def, kind) = if let Some(roll) = c.get("roll") {
            let axis = match roll["rollAxis"].as_str() {
                Some("Y") => Vec3::Y,
                Some("Z") => Vec3::Z,
                Some("X") | None => Vec3::X,
                Some(other) => return Err(broken(n, &format!("has an unknown roll axis {other}"))),
            };
            (roll, Kind::Roll { axis })
        } else if let Some(aim) = c.get("aim") {
            let axis = match aim["aimAxis"].as_str() {
                Some("PositiveX") | None => Vec3::X,
                Some("NegativeX") => Vec3::NEG_X,
                Some("PositiveY") => Vec3::Y,
                Some("NegativeY") => Vec3::NEG_Y,
                Some("PositiveZ") => Vec3::Z,
                Some("NegativeZ") => Vec3::NEG_Z,
                Some(other) => return Err(broken(n, &format!("has an unknown aim axis {other}"))),
            };
            (aim, Kind::Aim { axis })
        } else if let Some(rotation) = c.get("rotation") {
            (rotation, Kind::Rotation)
        } else {
            continue;
        };
        let source = def["source"]
            .as_u64()
            .map(|s| s as usize)
            .filter(|&s| s < nodes.len() && s != n)
            .ok_or_else(|| broken(n, "has no valid source node"))?;
        constraints.push(Constraint {
            destination: n,
            source,
            kind,
            weight: def["weight"].as_f64().unwrap_or(1.0) as f32,
        });
    }
    if constraints.len() > MAX_CONSTRAINTS {
        return Err(LoadError::Invalid(format!(
            "{} node constraints: kamen evaluates at most {MAX_CONSTRAINTS}",
            constraints.len()
        )));
    }
    order(&mut constraints, nodes, node_order)?;
    Ok(constraints)
}

/// Sorts constraints so that a constraint on a node comes before those reading that node or a
/// node under it (its source, or an aim constraint's destination parent).
fn order(
    constraints: &mut Vec<Constraint>,
    nodes: &[Node],
    node_order: &[usize],
) -> Result<(), LoadError> {
    let mut at_node: Vec<Vec<usize>> = vec![Vec::new(); nodes.len()];
    for (i, c) in constraints.iter().enumerate() {
        at_node[c.destination].push(i);
    }
    let marked: Vec<bool> = at_node.iter().map(|c| !c.is_empty()).collect();
    let nearest = order::nearest_marked(nodes, node_order, &marked);
    let (sorted, cycle) = order::dependency_order(constraints.len(), |i| {
        let c = &constraints[i];
        let parent = match c.kind {
            Kind::Aim { .. } => nodes[c.destination].parent,
            _ => None,
        };
        // Above the source (or the aim's parent), every constraint on the way up.
        let mut deps = Vec::new();
        for start in std::iter::once(Some(c.source)).chain([parent]).flatten() {
            let mut at = nearest[start];
            while let Some(n) = at {
                deps.extend(at_node[n].iter().copied().filter(|&k| k != i));
                at = nodes[n].parent.and_then(|p| nearest[p]);
                if deps.len() > constraints.len() {
                    break;
                }
            }
        }
        deps
    });
    if cycle.is_some() {
        return Err(LoadError::Invalid(
            "VRMC_node_constraint: the constraints depend on each other in a circle".into(),
        ));
    }
    *constraints = sorted.into_iter().map(|i| constraints[i].clone()).collect();
    Ok(())
}

/// Applies every constraint to `rotations` (local rotations of every node).
pub fn apply(avatar: &Avatar, rotations: &mut [Quat]) {
    for c in &avatar.constraints {
        let rest = avatar.nodes[c.destination].rotation;
        let source_rest = avatar.nodes[c.source].rotation;
        let source = rotations[c.source];
        let target = match c.kind {
            Kind::Rotation => rest * (source_rest.inverse() * source),
            Kind::Roll { axis } => {
                let delta = rest.inverse() * source * source_rest.inverse() * rest;
                let turned = delta * axis;
                rest * Quat::from_rotation_arc(turned.normalize(), axis) * delta
            }
            Kind::Aim { axis } => {
                let world = crate::skeleton::world_matrices(avatar, rotations, Mat4::IDENTITY);
                let parent = avatar.nodes[c.destination]
                    .parent
                    .map_or(avatar.facing, |p| {
                        world[p].to_scale_rotation_translation().1.normalize()
                    });
                let from = parent * (rest * axis);
                let to = (world[c.source].w_axis - world[c.destination].w_axis)
                    .truncate()
                    .normalize_or_zero();
                if to == Vec3::ZERO {
                    continue;
                }
                parent.inverse() * Quat::from_rotation_arc(from.normalize(), to) * parent * rest
            }
        };
        rotations[c.destination] = rest.slerp(target.normalize(), c.weight).normalize();
    }
}
