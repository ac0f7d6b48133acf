//! VRM 0.x (`VRM`) and 1.0 (`VRMC_vrm`) extensions: humanoid bones and expressions (VRM 0.x
//! blend shape groups), normalized to VRM 1.0 names and semantics: morph target, material
//! colour and texture transform binds, `isBinary`, and the overrides of blink, lookAt and mouth
//! expressions.

use std::collections::BTreeMap;

use serde_json::Value;

use crate::LoadError;
use crate::model::{Format, Material, Mesh, Node};

/// VRM humanoid bone name (`head`, `neck`, `jaw`, `leftEye`, …) → node index.
pub type Humanoid = BTreeMap<String, usize>;

/// VRM 1.0's preset expression names.
pub const PRESETS: [&str; 18] = [
    "happy",
    "angry",
    "sad",
    "relaxed",
    "surprised",
    "aa",
    "ih",
    "ou",
    "ee",
    "oh",
    "blink",
    "blinkLeft",
    "blinkRight",
    "lookUp",
    "lookDown",
    "lookLeft",
    "lookRight",
    "neutral",
];

/// The expressions another expression's overrides act on.
pub const BLINK_EXPRESSIONS: [&str; 3] = ["blink", "blinkLeft", "blinkRight"];
pub const LOOK_AT_EXPRESSIONS: [&str; 4] = ["lookLeft", "lookRight", "lookUp", "lookDown"];
pub const MOUTH_EXPRESSIONS: [&str; 5] = ["aa", "ee", "ih", "oh", "ou"];

/// How an expression, while it shows, holds back the blink, lookAt or mouth expressions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum Override {
    #[default]
    None,
    /// Fully, as soon as its weight is above 0.
    Block,
    /// In proportion to its weight.
    Blend,
}

impl Override {
    fn parse(value: &Value) -> Override {
        match value.as_str() {
            Some("block") => Override::Block,
            Some("blend") => Override::Blend,
            _ => Override::None,
        }
    }
}

/// The material property a colour bind moves (`materialColorBinds[].type`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum ColorProperty {
    /// The base (lit) colour; its alpha is the material's opacity.
    Color,
    EmissionColor,
    ShadeColor,
    MatcapColor,
    RimColor,
    OutlineColor,
}

impl ColorProperty {
    fn parse(name: &str) -> Option<ColorProperty> {
        Some(match name {
            "color" | "_Color" => ColorProperty::Color,
            "emissionColor" | "_EmissionColor" => ColorProperty::EmissionColor,
            "shadeColor" | "_ShadeColor" => ColorProperty::ShadeColor,
            "matcapColor" => ColorProperty::MatcapColor,
            "rimColor" | "_RimColor" => ColorProperty::RimColor,
            "outlineColor" | "_OutlineColor" => ColorProperty::OutlineColor,
            _ => return None,
        })
    }
}

/// A material colour an expression moves towards `target` (linear RGBA) by its weight.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ColorBind {
    pub material: usize,
    pub property: ColorProperty,
    pub target: [f32; 4],
}

/// A material's texture coordinates an expression moves towards `offset` and `scale` (the
/// texture transform's, in glTF's UV convention) by its weight.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TextureTransformBind {
    pub material: usize,
    pub offset: [f32; 2],
    pub scale: [f32; 2],
}

/// A VRM expression.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Expression {
    /// VRM 1.0 preset name (`aa`, `blink`, `blinkLeft`, `happy`, …) or the custom name.
    pub name: String,
    /// Morph target binds: `(mesh, target, weight 0..1)`.
    pub binds: Vec<(usize, usize, f32)>,
    pub colors: Vec<ColorBind>,
    pub texture_transforms: Vec<TextureTransformBind>,
    /// Weights above 0.5 count as 1, the others as 0.
    pub binary: bool,
    pub override_blink: Override,
    pub override_look_at: Override,
    pub override_mouth: Override,
}

impl Expression {
    /// Whether the expression changes anything when weighted.
    pub fn binds_anything(&self) -> bool {
        !self.binds.is_empty() || !self.colors.is_empty() || !self.texture_transforms.is_empty()
    }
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

pub(crate) fn index(value: &Value) -> Option<usize> {
    value.as_u64().map(|v| v as usize)
}

fn floats<const N: usize>(value: &Value) -> Option<[f32; N]> {
    let a = value.as_array()?;
    (a.len() >= N).then(|| std::array::from_fn(|i| a[i].as_f64().unwrap_or(0.0) as f32))
}

pub(crate) fn parse(
    json: &Value,
    nodes: &[Node],
    meshes: &[Mesh],
    materials: &[Material],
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
    let check_material = |material: usize, what: &str| {
        if material < materials.len() {
            Ok(material)
        } else {
            Err(LoadError::Invalid(format!(
                "VRM expression {what} binds missing material {material}"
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
                // A custom expression may not take a preset's name, nor a preset be unknown
                // (three-vrm ignores both).
                if (group == "preset") != PRESETS.contains(&name.as_str()) {
                    continue;
                }
                let mut e = Expression {
                    name: name.clone(),
                    binary: entry["isBinary"].as_bool().unwrap_or(false),
                    override_blink: Override::parse(&entry["overrideBlink"]),
                    override_look_at: Override::parse(&entry["overrideLookAt"]),
                    override_mouth: Override::parse(&entry["overrideMouth"]),
                    ..Default::default()
                };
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
                    e.binds
                        .push((mesh, target, bind["weight"].as_f64().unwrap_or(1.0) as f32));
                }
                for bind in entry["materialColorBinds"].as_array().into_iter().flatten() {
                    let (Some(material), Some(property), Some(target)) = (
                        index(&bind["material"]),
                        bind["type"].as_str().and_then(ColorProperty::parse),
                        floats::<4>(&bind["targetValue"]),
                    ) else {
                        continue;
                    };
                    e.colors.push(ColorBind {
                        material: check_material(material, name)?,
                        property,
                        target,
                    });
                }
                for bind in entry["textureTransformBinds"]
                    .as_array()
                    .into_iter()
                    .flatten()
                {
                    let Some(material) = index(&bind["material"]) else {
                        continue;
                    };
                    e.texture_transforms.push(TextureTransformBind {
                        material: check_material(material, name)?,
                        offset: floats::<2>(&bind["offset"]).unwrap_or([0.0, 0.0]),
                        scale: floats::<2>(&bind["scale"]).unwrap_or([1.0, 1.0]),
                    });
                }
                expressions.push(e);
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
        let mut expressions: Vec<Expression> = Vec::new();
        let groups = vrm0["blendShapeMaster"]["blendShapeGroups"].as_array();
        for group in groups.into_iter().flatten() {
            let preset = group["presetName"].as_str().unwrap_or("unknown");
            let name = if preset == "unknown" || preset.is_empty() {
                group["name"].as_str().unwrap_or("").to_string()
            } else {
                vrm0_preset(&preset.to_lowercase()).to_string()
            };
            if expressions.iter().any(|e| e.name == name) {
                continue; // a duplicated preset: the first one counts (as in three-vrm)
            }
            let mut e = Expression {
                binary: group["isBinary"].as_bool().unwrap_or(false),
                ..Default::default()
            };
            for bind in group["binds"].as_array().into_iter().flatten() {
                if let (Some(mesh), Some(target)) = (index(&bind["mesh"]), index(&bind["index"])) {
                    check_target(mesh, target, &name)?;
                    // VRM 0.x weights are percentages.
                    let weight = bind["weight"].as_f64().unwrap_or(100.0) as f32 / 100.0;
                    e.binds.push((mesh, target, weight));
                }
            }
            for value in group["materialValues"].as_array().into_iter().flatten() {
                let (Some(material_name), Some(property), Some(target)) = (
                    value["materialName"].as_str(),
                    value["propertyName"].as_str(),
                    floats::<4>(&value["targetValue"]),
                ) else {
                    continue;
                };
                for (material, _) in materials
                    .iter()
                    .enumerate()
                    .filter(|(_, m)| m.name == material_name)
                {
                    if property == "_MainTex_ST" {
                        // Unity's (scale, offset) with v from the bottom.
                        let scale = [target[0], target[1]];
                        let offset = [target[2], 1.0 - target[3] - target[1]];
                        e.texture_transforms.push(TextureTransformBind {
                            material,
                            offset,
                            scale,
                        });
                    } else if let Some(property) = ColorProperty::parse(property) {
                        // As three-vrm: the target is used as stored, without the gamma
                        // conversion VRM 0.x's material colours get.
                        e.colors.push(ColorBind {
                            material,
                            property,
                            target,
                        });
                    }
                }
            }
            e.name = name;
            expressions.push(e);
        }
        return Ok((Format::Vrm0, humanoid, expressions));
    }
    Ok((Format::Gltf, Humanoid::new(), Vec::new()))
}
