//! glTF 2.0 / VRM loading into kamen's own avatar model: nodes, meshes with skin attributes and
//! sparse morph targets, skins, materials with decoded base-colour images.

use std::collections::HashMap;

use base64::Engine as _;
use glam::{Mat3, Mat4, Quat, Vec2, Vec3};
use gltf::mesh::Mode;
use serde_json::Value;

use crate::LoadError;
use crate::accessor::{read_f32, read_u32};
use crate::constraint::{self, Constraint};
use crate::look_at::LookAt;
use crate::mtoon::{self, MToon, TextureRef};
use crate::spring::SpringBones;
use crate::vrm::{self, Expression, Humanoid};

/// Required extensions kamen renders correctly.
pub const SUPPORTED_REQUIRED_EXTENSIONS: &[&str] = &[
    "EXT_texture_webp",
    "KHR_mesh_quantization",
    "KHR_materials_unlit",
    "KHR_texture_transform",
];

/// A scene node with its rest transform.
#[derive(Debug, Clone)]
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
#[derive(Debug, Clone, Default)]
pub struct MorphTarget {
    pub vertices: Vec<u32>,
    pub positions: Vec<Vec3>,
    /// Normal deltas for the same vertices (zero where the file has none).
    pub normals: Vec<Vec3>,
}

/// A triangle list with everything the renderer needs.
#[derive(Debug, Clone)]
pub struct Primitive {
    pub positions: Vec<Vec3>,
    pub normals: Vec<Vec3>,
    pub uvs: Option<Vec<[f32; 2]>>,
    /// Joint indices (into the node's skin) and weights, four per vertex; empty if unskinned.
    pub joints: Vec<[u16; 4]>,
    pub weights: Vec<[f32; 4]>,
    pub indices: Vec<u32>,
    pub material: Option<usize>,
    pub targets: Vec<MorphTarget>,
}

/// A glTF mesh: primitives sharing one set of morph weights.
#[derive(Debug, Clone)]
pub struct Mesh {
    pub name: String,
    pub primitives: Vec<Primitive>,
    /// Morph target names (`mesh.extras.targetNames`), `target<i>` where missing.
    pub target_names: Vec<String>,
    pub default_weights: Vec<f32>,
}

#[derive(Debug, Clone)]
pub struct Skin {
    pub joints: Vec<usize>,
    pub inverse_bind_matrices: Vec<Mat4>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AlphaMode {
    Opaque,
    Mask,
    Blend,
}

#[derive(Debug, Clone)]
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
#[derive(Clone)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    pub rgba: Vec<u8>,
}

impl std::fmt::Debug for Image {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Image({}x{})", self.width, self.height)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Gltf,
    Vrm0,
    Vrm1,
}

/// A loaded avatar, independent of the GPU.
#[derive(Debug, Clone)]
pub struct Avatar {
    pub format: Format,
    pub nodes: Vec<Node>,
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

fn resolve_uri(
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
    /// Loads a `.glb`, `.vrm` or `.gltf` from memory; `resources` holds the external files named
    /// by [`external_uris`].
    pub fn load(bytes: &[u8], resources: &HashMap<String, Vec<u8>>) -> Result<Avatar, LoadError> {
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
        validate(&gltf)?;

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
            for c in nodes[i].children.clone() {
                if nodes[c].parent.is_some() || c == i {
                    return Err(LoadError::Invalid(format!(
                        "node {c} has two parents or is its own child"
                    )));
                }
                nodes[c].parent = Some(i);
            }
        }
        check_acyclic(&nodes)?;
        let roots = match gltf.default_scene().or_else(|| gltf.scenes().next()) {
            Some(scene) => scene.nodes().map(|n| n.index()).collect(),
            None => (0..nodes.len())
                .filter(|&i| nodes[i].parent.is_none())
                .collect(),
        };

        let mut images = Vec::new();
        let mut image_slots: HashMap<usize, usize> = HashMap::new();
        // A glTF texture's image, decoded once however many materials sample it.
        let mut texture_image = |texture: usize| -> Result<usize, LoadError> {
            let source = json["textures"][texture]["source"]
                .as_u64()
                .or_else(|| json["textures"][texture]["extensions"]["EXT_texture_webp"]["source"].as_u64())
                .map(|s| s as usize)
                .ok_or_else(|| LoadError::Invalid(format!("texture {texture} has no image source")))?;
            if let Some(&slot) = image_slots.get(&source) {
                return Ok(slot);
            }
            images.push(decode_image(&gltf, source, &buffers, resources)?);
            image_slots.insert(source, images.len() - 1);
            Ok(images.len() - 1)
        };
        let mut materials = Vec::new();
        for material in gltf.materials() {
            let pbr = material.pbr_metallic_roughness();
            let (base_color_image, base_color_transform, base_color_uv_set) =
                match pbr.base_color_texture() {
                    Some(info) => {
                        let slot = texture_image(info.texture().index())?;
                        let transform = info.texture_transform();
                        let uv_set = transform
                            .as_ref()
                            .and_then(|t| t.tex_coord())
                            .unwrap_or(info.tex_coord());
                        let matrix = transform.map_or(Mat3::IDENTITY, |t| uv_transform(&t));
                        (Some(slot), matrix, uv_set)
                    }
                    None => (None, Mat3::IDENTITY, 0),
                };
            materials.push(Material {
                name: material.name().unwrap_or("").to_string(),
                base_color: pbr.base_color_factor(),
                base_color_image,
                base_color_transform,
                base_color_uv_set,
                double_sided: material.double_sided(),
                alpha_mode: match material.alpha_mode() {
                    gltf::material::AlphaMode::Opaque => AlphaMode::Opaque,
                    gltf::material::AlphaMode::Mask => AlphaMode::Mask,
                    gltf::material::AlphaMode::Blend => AlphaMode::Blend,
                },
                alpha_cutoff: material.alpha_cutoff().unwrap_or(0.5),
                unlit: material.unlit(),
                mtoon: None,
            });
        }
        mtoon::parse(&json, &mut materials, &mut |info: &Value| {
            let texture = info["index"]
                .as_u64()
                .ok_or_else(|| LoadError::Invalid(format!("a material names a texture without index: {info}")))?;
            let transform = &info["extensions"]["KHR_texture_transform"];
            Ok(TextureRef {
                image: texture_image(texture as usize)?,
                transform: json_uv_transform(transform),
                uv_set: transform["texCoord"]
                    .as_u64()
                    .or(info["texCoord"].as_u64())
                    .unwrap_or(0) as u32,
            })
        })?;

        let meshes = gltf
            .meshes()
            .map(|mesh| load_mesh(&mesh, &json, &buffers, &materials))
            .collect::<Result<Vec<_>, _>>()?;

        let skins = gltf
            .skins()
            .map(|skin| {
                let joints: Vec<usize> = skin.joints().map(|j| j.index()).collect();
                let inverse_bind_matrices = match skin.inverse_bind_matrices() {
                    Some(accessor) => read_f32::<16>(&accessor, &buffers)?
                        .iter()
                        .map(Mat4::from_cols_array)
                        .collect(),
                    None => vec![Mat4::IDENTITY; joints.len()],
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
                let too_far = meshes[mesh]
                    .primitives
                    .iter()
                    .flat_map(|p| p.joints.iter().zip(&p.weights))
                    .any(|(j, w)| (0..4).any(|k| w[k] > 0.0 && j[k] as usize >= joint_count));
                if too_far {
                    return Err(LoadError::Invalid(format!(
                        "mesh of node {i} uses a joint its skin does not have"
                    )));
                }
            }
        }

        let (format, humanoid, expressions) = vrm::parse(&json, &nodes, &meshes, &materials)?;
        let springs = SpringBones::parse(&json, &nodes)?;
        let look_at = LookAt::parse(&json);
        let constraints = constraint::parse(&json, &nodes)?;
        let facing = if format == Format::Vrm0 {
            Quat::from_rotation_y(std::f32::consts::PI)
        } else {
            Quat::IDENTITY
        };
        Ok(Avatar {
            format,
            nodes,
            roots,
            meshes,
            skins,
            materials,
            images,
            facing,
            humanoid,
            expressions,
            springs,
            look_at,
            constraints,
        })
    }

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
}

fn check_acyclic(nodes: &[Node]) -> Result<(), LoadError> {
    for start in 0..nodes.len() {
        let mut steps = 0;
        let mut at = start;
        while let Some(p) = nodes[at].parent {
            at = p;
            steps += 1;
            if steps > nodes.len() {
                return Err(LoadError::Invalid("the node hierarchy has a cycle".into()));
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
    if errors.is_empty() {
        Ok(())
    } else {
        Err(LoadError::Invalid(format!(
            "the file is not valid glTF: {}",
            errors.join("; ")
        )))
    }
}

fn decode_image(
    gltf: &gltf::Gltf,
    index: usize,
    buffers: &[Vec<u8>],
    resources: &HashMap<String, Vec<u8>>,
) -> Result<Image, LoadError> {
    let image = gltf
        .images()
        .nth(index)
        .ok_or_else(|| LoadError::Invalid(format!("image {index} does not exist")))?;
    let what = format!("image {index}");
    let bytes = match image.source() {
        gltf::image::Source::View { view, .. } => {
            let buffer = &buffers[view.buffer().index()];
            buffer
                .get(view.offset()..view.offset() + view.length())
                .ok_or_else(|| LoadError::Invalid(format!("{what}: view outside its buffer")))?
                .to_vec()
        }
        gltf::image::Source::Uri { uri, .. } => resolve_uri(uri, resources, &what)?,
    };
    let decoded = image::load_from_memory(&bytes)
        .map_err(|e| LoadError::Image(format!("{what}: {e}")))?
        .to_rgba8();
    Ok(Image {
        width: decoded.width(),
        height: decoded.height(),
        rgba: decoded.into_raw(),
    })
}

/// KHR_texture_transform's matrix: translation · rotation · scale, as its specification's GLSL.
fn uv_transform(t: &gltf::texture::TextureTransform) -> Mat3 {
    transform_matrix(Vec2::from(t.offset()), t.rotation(), Vec2::from(t.scale()))
}

fn transform_matrix(offset: Vec2, rotation: f32, scale: Vec2) -> Mat3 {
    let (sin, cos) = rotation.sin_cos();
    Mat3::from_translation(offset)
        * Mat3::from_cols(Vec3::new(cos, sin, 0.0), Vec3::new(-sin, cos, 0.0), Vec3::Z)
        * Mat3::from_scale(scale)
}

/// The same from the extension's JSON (identity where it is absent).
fn json_uv_transform(t: &Value) -> Mat3 {
    let pair = |key: &str, default: f32| {
        let v = &t[key];
        Vec2::new(
            v[0].as_f64().map_or(default, |x| x as f32),
            v[1].as_f64().map_or(default, |x| x as f32),
        )
    };
    transform_matrix(
        pair("offset", 0.0),
        t["rotation"].as_f64().unwrap_or(0.0) as f32,
        pair("scale", 1.0),
    )
}

fn load_mesh(
    mesh: &gltf::Mesh,
    json: &Value,
    buffers: &[Vec<u8>],
    materials: &[Material],
) -> Result<Mesh, LoadError> {
    let mut primitives = Vec::new();
    let mut target_count = 0;
    for primitive in mesh.primitives() {
        if primitive.mode() != Mode::Triangles {
            continue; // points and lines are not part of an avatar's skin
        }
        let what = |a: &str| format!("mesh {} ({}): {a}", mesh.index(), mesh.name().unwrap_or(""));
        let positions: Vec<Vec3> = read_f32::<3>(
            &primitive
                .get(&gltf::Semantic::Positions)
                .ok_or_else(|| LoadError::Invalid(what("a primitive has no POSITION")))?,
            buffers,
        )?
        .into_iter()
        .map(Vec3::from)
        .collect();
        let n = positions.len();
        let attribute = |semantic: gltf::Semantic| primitive.get(&semantic);
        let indices = match primitive.indices() {
            Some(a) => read_u32(&a, buffers)?,
            None => (0..n as u32).collect(),
        };
        if indices.iter().any(|&i| i as usize >= n) {
            return Err(LoadError::Invalid(what("an index is out of range")));
        }
        let indices: Vec<u32> = indices[..indices.len() / 3 * 3].to_vec();
        let normals = match attribute(gltf::Semantic::Normals) {
            Some(a) => read_f32::<3>(&a, buffers)?
                .into_iter()
                .map(|v| Vec3::from(v).normalize_or_zero())
                .collect(),
            None => smooth_normals(&positions, &indices),
        };
        // The set the material's texture reads (TEXCOORD_0 unless it says otherwise).
        let uv_set = primitive
            .material()
            .index()
            .and_then(|m| materials.get(m))
            .map_or(0, |m| m.base_color_uv_set);
        let uvs = attribute(gltf::Semantic::TexCoords(uv_set))
            .map(|a| read_f32::<2>(&a, buffers))
            .transpose()?;
        let (joints, weights) = match (
            attribute(gltf::Semantic::Joints(0)),
            attribute(gltf::Semantic::Weights(0)),
        ) {
            (Some(j), Some(w)) => {
                let joints: Vec<[u16; 4]> = read_u32(&j, buffers)?
                    .chunks_exact(4)
                    .map(|c| [c[0] as u16, c[1] as u16, c[2] as u16, c[3] as u16])
                    .collect();
                let weights: Vec<[f32; 4]> = read_f32::<4>(&w, buffers)?
                    .into_iter()
                    .map(|w| {
                        let sum: f32 = w.iter().sum();
                        if sum > 0.0 {
                            w.map(|x| x / sum)
                        } else {
                            [1.0, 0.0, 0.0, 0.0]
                        }
                    })
                    .collect();
                (joints, weights)
            }
            _ => (Vec::new(), Vec::new()),
        };
        for (name, len) in [
            ("NORMAL", normals.len()),
            ("TEXCOORD", uvs.as_ref().map_or(n, Vec::len)),
            ("JOINTS_0", if joints.is_empty() { n } else { joints.len() }),
            (
                "WEIGHTS_0",
                if weights.is_empty() { n } else { weights.len() },
            ),
        ] {
            if len != n {
                return Err(LoadError::Invalid(what(&format!(
                    "{name} has {len} elements, POSITION has {n}"
                ))));
            }
        }
        let mut targets = Vec::new();
        for target in primitive.morph_targets() {
            let dpos = target
                .positions()
                .map(|a| read_f32::<3>(&a, buffers))
                .transpose()?;
            let dnor = target
                .normals()
                .map(|a| read_f32::<3>(&a, buffers))
                .transpose()?;
            for (attribute, len) in [
                ("POSITION", dpos.as_ref().map(Vec::len)),
                ("NORMAL", dnor.as_ref().map(Vec::len)),
            ] {
                if let Some(len) = len.filter(|&len| len != n) {
                    return Err(LoadError::Invalid(what(&format!(
                        "morph target {} {attribute} has {len} elements, POSITION has {n}",
                        targets.len()
                    ))));
                }
            }
            let mut sparse = MorphTarget::default();
            for v in 0..n {
                let p = dpos.as_ref().map_or(Vec3::ZERO, |d| Vec3::from(d[v]));
                let q = dnor.as_ref().map_or(Vec3::ZERO, |d| Vec3::from(d[v]));
                if p != Vec3::ZERO || q != Vec3::ZERO {
                    sparse.vertices.push(v as u32);
                    sparse.positions.push(p);
                    sparse.normals.push(q);
                }
            }
            targets.push(sparse);
        }
        target_count = target_count.max(targets.len());
        primitives.push(Primitive {
            positions,
            normals,
            uvs,
            joints,
            weights,
            indices,
            material: primitive.material().index(),
            targets,
        });
    }
    let names_json = &json["meshes"][mesh.index()]["extras"]["targetNames"];
    let target_names = (0..target_count)
        .map(|i| {
            names_json[i]
                .as_str()
                .map(str::to_string)
                .unwrap_or_else(|| format!("target{i}"))
        })
        .collect();
    let mut default_weights = mesh.weights().map(<[f32]>::to_vec).unwrap_or_default();
    default_weights.resize(target_count, 0.0);
    Ok(Mesh {
        name: mesh
            .name()
            .map(str::to_string)
            .unwrap_or_else(|| format!("mesh{}", mesh.index())),
        primitives,
        target_names,
        default_weights,
    })
}

fn smooth_normals(positions: &[Vec3], indices: &[u32]) -> Vec<Vec3> {
    let mut normals = vec![Vec3::ZERO; positions.len()];
    for t in indices.chunks_exact(3) {
        let [a, b, c] = [t[0], t[1], t[2]].map(|i| i as usize);
        let n = (positions[b] - positions[a]).cross(positions[c] - positions[a]);
        for i in [a, b, c] {
            normals[i] += n;
        }
    }
    normals.iter().map(|n| n.normalize_or(Vec3::Y)).collect()
}
