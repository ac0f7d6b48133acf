//! VRM 1.0 node constraints (`VRMC_node_constraint`): roll, aim and rotation constraints that
//! turn a node from another one's rotation or position, as three-vrm's
//! `VRMNodeConstraintManager` evaluates them (sources before the constraints that read them).

use glam::{Mat4, Quat, Vec3};
use serde_json::Value;

use crate::LoadError;
use crate::model::{Avatar, Node};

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
pub(crate) fn parse(json: &Value, nodes: &[Node]) -> Result<Vec<Constraint>, LoadError> {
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
    order(&mut constraints, nodes)?;
    Ok(constraints)
}

/// Sorts constraints so that a constraint on a node comes before those reading that node or a
/// descendant of it (its source, or an aim constraint's destination parent).
fn order(constraints: &mut Vec<Constraint>, nodes: &[Node]) -> Result<(), LoadError> {
    fn visit(
        i: usize,
        constraints: &[Constraint],
        nodes: &[Node],
        state: &mut [u8],
        order: &mut Vec<usize>,
    ) -> Result<(), LoadError> {
        match state[i] {
            2 => return Ok(()),
            1 => {
                return Err(LoadError::Invalid(
                    "VRMC_node_constraint: the constraints depend on each other in a circle".into(),
                ));
            }
            _ => {}
        }
        state[i] = 1;
        let c = &constraints[i];
        let mut dependencies = vec![c.source];
        if matches!(c.kind, Kind::Aim { .. }) {
            dependencies.extend(nodes[c.destination].parent);
        }
        for dependency in dependencies {
            let mut at = Some(dependency);
            while let Some(n) = at {
                for (k, other) in constraints.iter().enumerate() {
                    if other.destination == n {
                        visit(k, constraints, nodes, state, order)?;
                    }
                }
                at = nodes[n].parent;
            }
        }
        state[i] = 2;
        order.push(i);
        Ok(())
    }
    let mut state = vec![0; constraints.len()];
    let mut sorted = Vec::with_capacity(constraints.len());
    for i in 0..constraints.len() {
        visit(i, constraints, nodes, &mut state, &mut sorted)?;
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
