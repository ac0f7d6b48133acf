//! VRM 0.x (`VRM`) and 1.0 (`VRMC_vrm`) extensions: humanoid bones and expressions
//! (blend shape groups), normalized to VRM 1.0 names.

use std::collections::BTreeMap;

use serde_json::Value;

use crate::LoadError;
use crate::model::{Format, Mesh, Node};

/// VRM humanoid bone name (`head`, `neck`, `jaw`, `leftEye`, …) → node index.
pub type Humanoid = BTreeMap<String, usize>;

/// A VRM expression: a named set of morph target weights.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Expression {
    /// VRM 1.0 preset name (`aa`, `blink`, `blinkLeft`, `happy`, …) or the custom name.
    pub name: String,
    /// `(mesh, target, weight 0..1)`.
    pub binds: Vec<(usize, usize, f32)>,
    pub binary: bool,
}

/// VRM 0.x preset names as VRM 1.0 calls them.
fn vrm0_preset(name: &str) -> &str {
    match name {
        "a" => "aa",
        "i" => "ih",
        "u" => "ou",
        "e" => "ee",
        "o" => "oh",
        "blink_l" => "blinkLeft",
        "blink_r" => "blinkRight",
        "joy" => "happy",
        "sorrow" => "sad",
        "fun" => "relaxed",
        "lookup" => "lookUp",
        "lookdown" => "lookDown",
        "lookleft" => "lookLeft",
        "lookright" => "lookRight",
        other => other,
    }
}

fn index(value: &Value) -> Option<usize> {
    value.as_u64().map(|v| v as usize)
}

pub(crate) fn parse(
    json: &Value,
    nodes: &[Node],
    meshes: &[Mesh],
) -> Result<(Format, Humanoid, Vec<Expression>), LoadError> {
    let check_node = |node: usize, what: &str| {
        if node < nodes.len() {
            Ok(node)
        } else {
            Err(LoadError::Invalid(format!(
                "VRM {what} names missing node {node}"
            )))
        }
    };
    let check_target = |mesh: usize, target: usize, what: &str| {
        let ok = meshes
            .get(mesh)
            .is_some_and(|m| target < m.target_names.len());
        if ok {
            Ok(())
        } else {
            Err(LoadError::Invalid(format!(
                "VRM expression {what} binds missing morph target {target} of mesh {mesh}"
            )))
        }
    };
    let extensions = &json["extensions"];
    if let Some(vrm1) = extensions.get("VRMC_vrm") {
        let mut humanoid = Humanoid::new();
        if let Some(bones) = vrm1["humanoid"]["humanBones"].as_object() {
            for (bone, entry) in bones {
                if let Some(node) = index(&entry["node"]) {
                    humanoid.insert(bone.clone(), check_node(node, "humanoid")?);
                }
            }
        }
        let mut expressions = Vec::new();
        for group in ["preset", "custom"] {
            for (name, entry) in vrm1["expressions"][group].as_object().into_iter().flatten() {
                let mut binds = Vec::new();
                for bind in entry["morphTargetBinds"].as_array().into_iter().flatten() {
                    let (Some(node), Some(target)) = (index(&bind["node"]), index(&bind["index"]))
                    else {
                        continue;
                    };
                    let Some(mesh) = nodes
                        .get(check_node(node, "expression")?)
                        .and_then(|n| n.mesh)
                    else {
                        continue;
                    };
                    check_target(mesh, target, name)?;
                    binds.push((mesh, target, bind["weight"].as_f64().unwrap_or(1.0) as f32));
                }
                expressions.push(Expression {
                    name: name.clone(),
                    binds,
                    binary: entry["isBinary"].as_bool().unwrap_or(false),
                });
            }
        }
        return Ok((Format::Vrm1, humanoid, expressions));
    }
    if let Some(vrm0) = extensions.get("VRM") {
        let mut humanoid = Humanoid::new();
        for bone in vrm0["humanoid"]["humanBones"]
            .as_array()
            .into_iter()
            .flatten()
        {
            if let (Some(name), Some(node)) = (bone["bone"].as_str(), index(&bone["node"])) {
                humanoid.insert(name.to_string(), check_node(node, "humanoid")?);
            }
        }
        let mut expressions = Vec::new();
        let groups = vrm0["blendShapeMaster"]["blendShapeGroups"].as_array();
        for group in groups.into_iter().flatten() {
            let preset = group["presetName"].as_str().unwrap_or("unknown");
            let name = if preset == "unknown" || preset.is_empty() {
                group["name"].as_str().unwrap_or("").to_string()
            } else {
                vrm0_preset(&preset.to_lowercase()).to_string()
            };
            let mut binds = Vec::new();
            for bind in group["binds"].as_array().into_iter().flatten() {
                if let (Some(mesh), Some(target)) = (index(&bind["mesh"]), index(&bind["index"])) {
                    check_target(mesh, target, &name)?;
                    // VRM 0.x weights are percentages.
                    let weight = bind["weight"].as_f64().unwrap_or(100.0) as f32 / 100.0;
                    binds.push((mesh, target, weight));
                }
            }
            expressions.push(Expression {
                name,
                binds,
                binary: group["isBinary"].as_bool().unwrap_or(false),
            });
        }
        return Ok((Format::Vrm0, humanoid, expressions));
    }
    Ok((Format::Gltf, Humanoid::new(), Vec::new()))
}
