//! Writes the avatar as binary glTF 2.0: one buffer, one skin shared by every mesh, morph
//! targets as sparse accessors (most targets move a small part of the face), embedded PNGs.

use std::collections::BTreeMap;

use glam::{Mat4, Vec3};
use gltf::json;
use json::accessor::{ComponentType, GenericComponentType, IndexComponentType, Type, sparse};
use json::buffer::Target as BufferTarget;
use json::validation::{Checked, USize64};
use json::{Index, mesh::Semantic};

use crate::expressions::{TARGET_COUNT, Target};
use crate::image::{encode_png, srgb_to_linear};
use crate::model::{Avatar, Joint, JointIndex, Material, Primitive, TextureKind};

/// Morph deltas shorter than this (metres) are stored as zero.
const MORPH_EPSILON: f32 = 2e-5;

struct Writer {
    root: json::Root,
    bin: Vec<u8>,
}

/// glTF aligns buffer views (and the GLB chunk) to 4 bytes.
fn pad_to_four(bin: &mut Vec<u8>) {
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
}

fn f32_bytes(values: impl IntoIterator<Item = f32>) -> Vec<u8> {
    values.into_iter().flat_map(f32::to_le_bytes).collect()
}

fn vec3_bounds(values: &[Vec3]) -> (json::Value, json::Value) {
    let min = values
        .iter()
        .copied()
        .fold(Vec3::splat(f32::MAX), Vec3::min);
    let max = values
        .iter()
        .copied()
        .fold(Vec3::splat(f32::MIN), Vec3::max);
    (
        json::Value::from(min.to_array().to_vec()),
        json::Value::from(max.to_array().to_vec()),
    )
}

impl Writer {
    fn view(&mut self, bytes: &[u8], target: Option<BufferTarget>) -> Index<json::buffer::View> {
        pad_to_four(&mut self.bin);
        let offset = self.bin.len();
        self.bin.extend_from_slice(bytes);
        self.root.push(json::buffer::View {
            buffer: Index::new(0),
            byte_length: USize64::from(bytes.len()),
            byte_offset: Some(USize64::from(offset)),
            byte_stride: None,
            name: None,
            target: target.map(Checked::Valid),
            extensions: None,
            extras: None,
        })
    }

    fn accessor(
        &mut self,
        bytes: &[u8],
        count: usize,
        component: ComponentType,
        type_: Type,
        bounds: Option<(json::Value, json::Value)>,
        target: Option<BufferTarget>,
    ) -> Index<json::Accessor> {
        let view = self.view(bytes, target);
        let (min, max) = bounds.map_or((None, None), |(a, b)| (Some(a), Some(b)));
        self.root.push(json::Accessor {
            buffer_view: Some(view),
            byte_offset: None,
            count: USize64::from(count),
            component_type: Checked::Valid(GenericComponentType(component)),
            extensions: None,
            extras: None,
            type_: Checked::Valid(type_),
            min,
            max,
            name: None,
            normalized: false,
            sparse: None,
        })
    }

    fn vec3s(&mut self, values: &[Vec3], bounds: bool) -> Index<json::Accessor> {
        let bytes = f32_bytes(values.iter().flat_map(|v| v.to_array()));
        let bounds = bounds.then(|| vec3_bounds(values));
        self.accessor(
            &bytes,
            values.len(),
            ComponentType::F32,
            Type::Vec3,
            bounds,
            Some(BufferTarget::ArrayBuffer),
        )
    }

    /// A morph target's position deltas as a sparse accessor over zeros.
    fn sparse_deltas(&mut self, deltas: &[Vec3]) -> Index<json::Accessor> {
        let mut indices: Vec<u16> = Vec::new();
        let mut values: Vec<Vec3> = Vec::new();
        for (i, d) in deltas.iter().enumerate() {
            if d.length() >= MORPH_EPSILON {
                indices.push(u16::try_from(i).expect("primitives stay under 65536 vertices"));
                values.push(*d);
            }
        }
        // glTF needs at least one sparse element: an explicit zero for an untouched primitive.
        if indices.is_empty() {
            indices.push(0);
            values.push(Vec3::ZERO);
        }
        let mut all = vec![Vec3::ZERO; deltas.len()];
        for (&i, &v) in indices.iter().zip(&values) {
            all[i as usize] = v;
        }
        let (min, max) = vec3_bounds(&all);
        let index_bytes: Vec<u8> = indices.iter().flat_map(|i| i.to_le_bytes()).collect();
        let index_view = self.view(&index_bytes, None);
        let value_view = self.view(&f32_bytes(values.iter().flat_map(|v| v.to_array())), None);
        self.root.push(json::Accessor {
            buffer_view: None,
            byte_offset: None,
            count: USize64::from(deltas.len()),
            component_type: Checked::Valid(GenericComponentType(ComponentType::F32)),
            extensions: None,
            extras: None,
            type_: Checked::Valid(Type::Vec3),
            min: Some(min),
            max: Some(max),
            name: None,
            normalized: false,
            sparse: Some(sparse::Sparse {
                count: USize64::from(indices.len()),
                indices: sparse::Indices {
                    buffer_view: index_view,
                    byte_offset: USize64(0),
                    component_type: Checked::Valid(IndexComponentType(ComponentType::U16)),
                    extensions: None,
                    extras: None,
                },
                values: sparse::Values {
                    buffer_view: value_view,
                    byte_offset: USize64(0),
                    extensions: None,
                    extras: None,
                },
                extensions: None,
                extras: None,
            }),
        })
    }

    fn primitive(
        &mut self,
        prim: &Primitive,
        materials: &BTreeMap<Material, Index<json::Material>>,
    ) -> json::mesh::Primitive {
        let mut attributes = BTreeMap::new();
        attributes.insert(
            Checked::Valid(Semantic::Positions),
            self.vec3s(&prim.positions, true),
        );
        let normals: Vec<Vec3> = prim.normals.iter().map(|n| n.normalize()).collect();
        attributes.insert(
            Checked::Valid(Semantic::Normals),
            self.vec3s(&normals, false),
        );
        if prim.material().info().texture.is_some() {
            let bytes = f32_bytes(prim.uvs.iter().flat_map(|v| v.to_array()));
            let uvs = self.accessor(
                &bytes,
                prim.uvs.len(),
                ComponentType::F32,
                Type::Vec2,
                None,
                Some(BufferTarget::ArrayBuffer),
            );
            attributes.insert(Checked::Valid(Semantic::TexCoords(0)), uvs);
        }
        let joints: Vec<u8> = prim
            .influences
            .iter()
            .flat_map(|inf| {
                inf.0
                    .map(|(j, _)| u8::try_from(j).expect("fewer than 256 joints"))
            })
            .collect();
        let joints = self.accessor(
            &joints,
            prim.vertex_count(),
            ComponentType::U8,
            Type::Vec4,
            None,
            Some(BufferTarget::ArrayBuffer),
        );
        attributes.insert(Checked::Valid(Semantic::Joints(0)), joints);
        let weights = f32_bytes(
            prim.influences
                .iter()
                .flat_map(|inf| normalized_weights(inf.0)),
        );
        let weights = self.accessor(
            &weights,
            prim.vertex_count(),
            ComponentType::F32,
            Type::Vec4,
            None,
            Some(BufferTarget::ArrayBuffer),
        );
        attributes.insert(Checked::Valid(Semantic::Weights(0)), weights);

        let index_bytes: Vec<u8> = prim
            .indices
            .iter()
            .flat_map(|&i| {
                u16::try_from(i)
                    .expect("primitives stay under 65536 vertices")
                    .to_le_bytes()
            })
            .collect();
        let indices = self.accessor(
            &index_bytes,
            prim.indices.len(),
            ComponentType::U16,
            Type::Scalar,
            None,
            Some(BufferTarget::ElementArrayBuffer),
        );
        let targets = (!prim.morphs.is_empty()).then(|| {
            (0..TARGET_COUNT)
                .map(|t| {
                    let deltas: Vec<Vec3> = prim.morphs.iter().map(|d| d[t]).collect();
                    json::mesh::MorphTarget {
                        positions: Some(self.sparse_deltas(&deltas)),
                        normals: None,
                        tangents: None,
                    }
                })
                .collect()
        });
        json::mesh::Primitive {
            attributes,
            extensions: None,
            extras: None,
            indices: Some(indices),
            material: Some(materials[&prim.material()]),
            mode: Checked::Valid(json::mesh::Mode::Triangles),
            targets,
        }
    }
}

/// Weights as stored: normalised so their f32 sum is 1 to within rounding.
fn normalized_weights(influences: [(JointIndex, f32); 4]) -> [f32; 4] {
    let sum: f32 = influences.iter().map(|(_, w)| w).sum();
    let mut w = influences.map(|(_, w)| w / sum);
    let rest: f32 = w[1..].iter().sum();
    w[0] = 1.0 - rest;
    w
}

fn extras(value: serde_json::Value) -> json::Extras {
    Some(json::extras::RawValue::from_string(value.to_string()).expect("valid JSON"))
}

/// The avatar's glTF JSON and binary buffer. Node order: the skeleton's joints, then one node
/// per mesh (`avatar.meshes` order); materials in `Material::ALL` order; textures in
/// `avatar.textures` order.
pub fn to_gltf(avatar: &Avatar) -> (Vec<u8>, Vec<u8>) {
    let mut w = Writer {
        root: json::Root {
            asset: json::Asset {
                copyright: Some("kamen contributors; MIT OR Apache-2.0".into()),
                extensions: None,
                extras: None,
                generator: Some("kamen-avatar-gen".into()),
                min_version: None,
                version: "2.0".into(),
            },
            ..Default::default()
        },
        bin: Vec::new(),
    };

    // Textures and materials.
    let sampler = w.root.push(json::texture::Sampler {
        mag_filter: Some(Checked::Valid(json::texture::MagFilter::Linear)),
        min_filter: Some(Checked::Valid(json::texture::MinFilter::LinearMipmapLinear)),
        wrap_s: Checked::Valid(json::texture::WrappingMode::ClampToEdge),
        wrap_t: Checked::Valid(json::texture::WrappingMode::ClampToEdge),
        ..Default::default()
    });
    let mut textures: BTreeMap<TextureKind, Index<json::Texture>> = BTreeMap::new();
    for texture in &avatar.textures {
        let png = encode_png(texture.width, texture.height, &texture.rgb);
        let view = w.view(&png, None);
        let image = w.root.push(json::Image {
            buffer_view: Some(view),
            mime_type: Some(json::image::MimeType("image/png".into())),
            name: Some(texture.name().into()),
            uri: None,
            extensions: None,
            extras: None,
        });
        let index = w.root.push(json::Texture {
            name: Some(texture.name().into()),
            sampler: Some(sampler),
            source: image,
            extensions: None,
            extras: None,
        });
        textures.insert(texture.kind, index);
    }
    let mut materials = BTreeMap::new();
    for material in Material::ALL {
        let info = material.info();
        let colour = info.srgb.map(|c| srgb_to_linear(c as f32 / 255.0));
        let index = w.root.push(json::Material {
            name: Some(info.name.into()),
            pbr_metallic_roughness: json::material::PbrMetallicRoughness {
                base_color_factor: json::material::PbrBaseColorFactor([
                    colour[0], colour[1], colour[2], 1.0,
                ]),
                base_color_texture: info.texture.map(|kind| json::texture::Info {
                    index: textures[&kind],
                    tex_coord: 0,
                    extensions: None,
                    extras: None,
                }),
                metallic_factor: json::material::StrengthFactor(0.0),
                roughness_factor: json::material::StrengthFactor(info.roughness),
                ..Default::default()
            },
            ..Default::default()
        });
        materials.insert(material, index);
    }

    // Skeleton: joint nodes first, in the skeleton's order (the body joints in `Joint::ALL`
    // order, then the strands), each translated from its parent by a round number of
    // hundredths of a millimetre (readable in the file); the inverse bind matrices undo exactly
    // those translations.
    let joints = &avatar.skeleton.joints;
    let local = |j: usize| {
        let parent = joints[j]
            .parent
            .map_or(Vec3::ZERO, |p| joints[p as usize].position);
        ((joints[j].position - parent) * 1e5).round() / 1e5
    };
    let mut bind_positions = vec![Vec3::ZERO; joints.len()];
    for j in 0..joints.len() {
        let parent = joints[j]
            .parent
            .map_or(Vec3::ZERO, |p| bind_positions[p as usize]);
        bind_positions[j] = parent + local(j);
    }
    let joint_nodes: Vec<Index<json::Node>> = (0..joints.len())
        .map(|j| {
            let children: Vec<Index<json::Node>> = (0..joints.len())
                .filter(|&c| joints[c].parent == Some(j as JointIndex))
                .map(|c| Index::new(c as u32))
                .collect();
            w.root.push(json::Node {
                name: Some(joints[j].name.clone()),
                translation: Some(local(j).to_array()),
                children: (!children.is_empty()).then_some(children),
                ..Default::default()
            })
        })
        .collect();
    let inverse_binds: Vec<f32> = bind_positions
        .iter()
        .flat_map(|&p| Mat4::from_translation(-p).to_cols_array())
        .collect();
    let ibm = w.accessor(
        &f32_bytes(inverse_binds),
        joints.len(),
        ComponentType::F32,
        Type::Mat4,
        None,
        None,
    );
    let skin = w.root.push(json::Skin {
        extensions: None,
        extras: None,
        inverse_bind_matrices: Some(ibm),
        joints: joint_nodes.clone(),
        name: Some("Armature".into()),
        skeleton: Some(joint_nodes[Joint::Hips.index()]),
    });

    let mut scene_nodes = vec![joint_nodes[Joint::Hips.index()]];
    let target_names: Vec<&str> = Target::ALL.iter().map(|t| t.name()).collect();
    for mesh in &avatar.meshes {
        let primitives = mesh
            .primitives
            .iter()
            .map(|p| w.primitive(p, &materials))
            .collect();
        let mesh_index = w.root.push(json::Mesh {
            extensions: None,
            extras: mesh
                .morphed
                .then(|| extras(serde_json::json!({ "targetNames": target_names })))
                .flatten(),
            name: Some(mesh.name.into()),
            primitives,
            weights: mesh.morphed.then(|| vec![0.0; TARGET_COUNT]),
        });
        scene_nodes.push(w.root.push(json::Node {
            name: Some(mesh.name.into()),
            mesh: Some(mesh_index),
            skin: Some(skin),
            ..Default::default()
        }));
    }
    let scene = w.root.push(json::Scene {
        extensions: None,
        extras: None,
        name: Some("kamen".into()),
        nodes: scene_nodes,
    });
    w.root.scene = Some(scene);
    pad_to_four(&mut w.bin);
    w.root.push(json::Buffer {
        byte_length: USize64::from(w.bin.len()),
        name: None,
        uri: None,
        extensions: None,
        extras: None,
    });

    (w.root.to_vec().expect("glTF JSON serialises"), w.bin)
}

/// A GLB container of a glTF JSON document and its binary chunk.
pub fn glb(json: Vec<u8>, bin: Vec<u8>) -> Vec<u8> {
    gltf::binary::Glb {
        header: gltf::binary::Header {
            magic: *b"glTF",
            version: 2,
            length: 0,
        },
        json: json.into(),
        bin: Some(bin.into()),
    }
    .to_vec()
    .expect("GLB to memory")
}

pub fn to_glb(avatar: &Avatar) -> Vec<u8> {
    let (json, bin) = to_gltf(avatar);
    glb(json, bin)
}
