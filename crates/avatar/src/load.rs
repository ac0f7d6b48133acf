//! glTF 2.0 / VRM loading into kamen's own avatar model: nodes, meshes with skin attributes and
//! sparse morph targets, skins, materials with decoded base-colour images.

use std::collections::HashMap;

use base64::Engine as _;
use glam::{Mat4, Quat, Vec3};
use serde_json::Value;

use crate::LoadError;
use crate::accessor::read_f32;
use crate::budget::{Budget, LoadOptions};
use crate::material::MaterialReader;
use crate::mesh::MeshReader;
use crate::model::{Avatar, Format, Node, Skin};
use crate::vrm;

/// Required extensions kamen renders correctly.
pub const SUPPORTED_REQUIRED_EXTENSIONS: &[&str] = &[
    "EXT_texture_webp",
    "KHR_mesh_quantization",
    "KHR_materials_unlit",
    "KHR_texture_transform",
];

/// Lists the external files (buffers, images) a `.gltf` refers to, so the caller can fetch them
/// before [`Avatar::load`]. `data:` URIs and the GLB chunk need nothing.
pub fn external_uris(bytes: &[u8]) -> Result<Vec<String>, LoadError> {
    let json = json_value(bytes)?;
    let mut uris = Vec::new();
    for key in ["buffers", "images"] {
        for item in json[key].as_array().into_iter().flatten() {
            if let Some(uri) = item["uri"].as_str()
                && !uri.starts_with("data:")
            {
                uris.push(uri.to_string());
            }
        }
    }
    Ok(uris)
}

fn json_value(bytes: &[u8]) -> Result<Value, LoadError> {
    let json = if bytes.starts_with(b"glTF") {
        gltf::binary::Glb::from_slice(bytes)
            .map_err(|e| LoadError::Invalid(format!("not a valid GLB file: {e}")))?
            .json
            .into_owned()
    } else {
        bytes.to_vec()
    };
    serde_json::from_slice(&json)
        .map_err(|e| LoadError::Invalid(format!("the glTF JSON does not parse: {e}")))
}

fn decode_data_uri(uri: &str) -> Option<Vec<u8>> {
    let (_, data) = uri.strip_prefix("data:")?.split_once(";base64,")?;
    base64::engine::general_purpose::STANDARD.decode(data).ok()
}

pub(crate) fn resolve_uri(
    uri: &str,
    resources: &HashMap<String, Vec<u8>>,
    what: &str,
) -> Result<Vec<u8>, LoadError> {
    if uri.starts_with("data:") {
        return decode_data_uri(uri)
            .ok_or_else(|| LoadError::Invalid(format!("{what}: broken data URI")));
    }
    resources
        .get(uri)
        .cloned()
        .ok_or_else(|| LoadError::MissingResource(uri.to_string()))
}

impl Avatar {
    /// Loads a `.glb`, `.vrm` or `.gltf` from memory with the default [`LoadOptions`];
    /// `resources` holds the external files named by [`external_uris`].
    pub fn load(bytes: &[u8], resources: &HashMap<String, Vec<u8>>) -> Result<Avatar, LoadError> {
        Avatar::load_with(bytes, resources, &LoadOptions::default())
    }

    /// Loads an avatar within `options.budget_bytes` of decoded data.
    pub fn load_with(
        bytes: &[u8],
        resources: &HashMap<String, Vec<u8>>,
        options: &LoadOptions,
    ) -> Result<Avatar, LoadError> {
        let json = json_value(bytes)?;
        let unsupported: Vec<String> = json["extensionsRequired"]
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(Value::as_str)
            .filter(|e| !SUPPORTED_REQUIRED_EXTENSIONS.contains(e))
            .map(str::to_string)
            .collect();
        if !unsupported.is_empty() {
            return Err(LoadError::UnsupportedExtensions(unsupported));
        }
        let gltf = gltf::Gltf::from_slice_without_validation(bytes)
            .map_err(|e| LoadError::Invalid(e.to_string()))?;
        check_position_accessors(&json)?;
        validate(&gltf)?;
        let mut budget = Budget::new(options.budget_bytes);

        let buffers = gltf
            .buffers()
            .map(|buffer| {
                let data = match buffer.source() {
                    gltf::buffer::Source::Bin => gltf.blob.clone().ok_or_else(|| {
                        LoadError::Invalid("buffer refers to a missing GLB chunk".into())
                    })?,
                    gltf::buffer::Source::Uri(uri) => {
                        resolve_uri(uri, resources, &format!("buffer {}", buffer.index()))?
                    }
                };
                if data.len() < buffer.length() {
                    return Err(LoadError::Invalid(format!(
                        "buffer {} has {} bytes, the file says {}",
                        buffer.index(),
                        data.len(),
                        buffer.length()
                    )));
                }
                Ok(data)
            })
            .collect::<Result<Vec<_>, _>>()?;

        let (nodes, node_order) = hierarchy(&gltf, &mut budget)?;
        let roots = match gltf.default_scene().or_else(|| gltf.scenes().next()) {
            Some(scene) => scene_roots(&scene, &nodes)?,
            None => (0..nodes.len())
                .filter(|&i| nodes[i].parent.is_none())
                .collect(),
        };

        let mut material_reader = MaterialReader::new(&gltf, &json, &buffers, resources);
        let materials = gltf
            .materials()
            .map(|material| material_reader.material(&material, &mut budget))
            .collect::<Result<Vec<_>, _>>()?;
        let images = material_reader.images;

        let mut mesh_reader = MeshReader::new(&buffers, &mut budget);
        let meshes = gltf
            .meshes()
            .map(|mesh| mesh_reader.mesh(&mesh, &json, &materials))
            .collect::<Result<Vec<_>, _>>()?;

        let skins = gltf
            .skins()
            .map(|skin| {
                let joints: Vec<usize> = skin.joints().map(|j| j.index()).collect();
                let inverse_bind_matrices = match skin.inverse_bind_matrices() {
                    Some(accessor) => read_f32::<16>(&accessor, &buffers, &mut budget)?
                        .iter()
                        .map(Mat4::from_cols_array)
                        .collect(),
                    None => {
                        budget.charge_array::<Mat4>(joints.len(), || {
                            format!("skin {} ({} joints)", skin.index(), joints.len())
                        })?;
                        vec![Mat4::IDENTITY; joints.len()]
                    }
                };
                if inverse_bind_matrices.len() < joints.len() {
                    return Err(LoadError::Invalid(format!(
                        "skin {} has fewer inverse bind matrices than joints",
                        skin.index()
                    )));
                }
                Ok(Skin {
                    joints,
                    inverse_bind_matrices,
                })
            })
            .collect::<Result<Vec<_>, _>>()?;

        for (i, node) in nodes.iter().enumerate() {
            if let (Some(mesh), Some(skin)) = (node.mesh, node.skin) {
                let joint_count = skins[skin].joints.len();
                // Each skinned mesh node has its own joint matrices, every frame, on the GPU.
                budget.charge_array::<Mat4>(joint_count, || {
                    format!("the joint matrices of node {i} ({joint_count} joints)")
                })?;
                let too_far = meshes[mesh]
                    .primitives
                    .iter()
                    .flat_map(|p| p.joints.iter().zip(p.weights.iter()))
                    .any(|(j, w)| (0..4).any(|k| w[k] > 0.0 && j[k] as usize >= joint_count));
                if too_far {
                    return Err(LoadError::Invalid(format!(
                        "mesh of node {i} uses a joint its skin does not have"
                    )));
                }
            }
        }

        let (format, humanoid, expressions) = vrm::parse(&json, &nodes, &meshes)?;
        let facing = if format == Format::Vrm0 {
            Quat::from_rotation_y(std::f32::consts::PI)
        } else {
            Quat::IDENTITY
        };
        Ok(Avatar {
            format,
            nodes,
            node_order,
            roots,
            meshes,
            skins,
            materials,
            images,
            facing,
            humanoid,
            expressions,
        })
    }
}

/// The nodes with their parents, and every node once with parents before children — in time
/// linear in the number of nodes, since a file may hold a chain of 100 000 of them.
fn hierarchy(gltf: &gltf::Gltf, budget: &mut Budget) -> Result<(Vec<Node>, Vec<usize>), LoadError> {
    let count = gltf.nodes().len();
    budget.charge_array::<Node>(count, || format!("{count} nodes"))?;
    let mut nodes: Vec<Node> = gltf
        .nodes()
        .map(|node| {
            let (t, r, s) = node.transform().decomposed();
            Node {
                name: node
                    .name()
                    .map(str::to_string)
                    .unwrap_or_else(|| format!("node{}", node.index())),
                parent: None,
                children: node.children().map(|c| c.index()).collect(),
                translation: Vec3::from(t),
                rotation: Quat::from_array(r).normalize(),
                scale: Vec3::from(s),
                mesh: node.mesh().map(|m| m.index()),
                skin: node.skin().map(|s| s.index()),
            }
        })
        .collect();
    for i in 0..nodes.len() {
        for k in 0..nodes[i].children.len() {
            let c = nodes[i].children[k];
            if nodes[c].parent.is_some() || c == i {
                return Err(LoadError::Invalid(format!(
                    "node {c} has two parents or is its own child"
                )));
            }
            nodes[c].parent = Some(i);
        }
    }
    // With one parent per node, a cycle is a set of nodes no root reaches.
    let mut order = Vec::with_capacity(nodes.len());
    let mut stack: Vec<usize> = (0..nodes.len())
        .rev()
        .filter(|&i| nodes[i].parent.is_none())
        .collect();
    while let Some(n) = stack.pop() {
        order.push(n);
        stack.extend(nodes[n].children.iter().rev());
    }
    if order.len() < nodes.len() {
        return Err(LoadError::Invalid("the node hierarchy has a cycle".into()));
    }
    Ok((nodes, order))
}

/// A scene's root nodes, each once; the specification requires them to be roots.
fn scene_roots(scene: &gltf::Scene, nodes: &[Node]) -> Result<Vec<usize>, LoadError> {
    let mut seen = vec![false; nodes.len()];
    let mut roots = Vec::new();
    for n in scene.nodes().map(|n| n.index()) {
        if nodes[n].parent.is_some() {
            return Err(LoadError::Invalid(format!(
                "scene {} lists node {n}, which is another node's child",
                scene.index()
            )));
        }
        if !std::mem::replace(&mut seen[n], true) {
            roots.push(n);
        }
    }
    Ok(roots)
}

/// gltf-json 1.4's validation indexes the accessors with a primitive's POSITION before checking
/// the index (and panics on a bad one), so that one is checked first.
fn check_position_accessors(json: &Value) -> Result<(), LoadError> {
    let accessors = json["accessors"].as_array().map_or(0, Vec::len) as u64;
    for (m, mesh) in json["meshes"].as_array().into_iter().flatten().enumerate() {
        for (p, primitive) in mesh["primitives"]
            .as_array()
            .into_iter()
            .flatten()
            .enumerate()
        {
            if let Some(index) = primitive["attributes"]["POSITION"].as_u64()
                && index >= accessors
            {
                return Err(LoadError::Invalid(format!(
                    "mesh {m} primitive {p}: POSITION names accessor {index}, the file has {accessors}"
                )));
            }
        }
    }
    Ok(())
}

/// Structural validation by the `gltf` crate, minus its list of known extensions (we check
/// those ourselves, against what kamen supports).
fn validate(gltf: &gltf::Gltf) -> Result<(), LoadError> {
    use gltf::json::validation::Validate;
    let root = gltf.document.as_json();
    let mut errors = Vec::new();
    root.validate(root, gltf::json::Path::new, &mut |path, error| {
        let path = path().to_string();
        if !path.starts_with("extensionsRequired") && !path.starts_with("extensionsUsed") {
            errors.push(format!("{path}: {error}"));
        }
    });
    // A hostile file can break thousands of rules: the first few say what is wrong.
    const SHOWN: usize = 3;
    match errors.len() {
        0 => Ok(()),
        n => Err(LoadError::Invalid(format!(
            "the file is not valid glTF: {}{}",
            errors[..n.min(SHOWN)].join("; "),
            if n > SHOWN {
                format!(" (and {} more)", n - SHOWN)
            } else {
                String::new()
            }
        ))),
    }
}
