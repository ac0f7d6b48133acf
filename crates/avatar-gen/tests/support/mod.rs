//! Reads the committed avatar back with the `gltf` crate, as a viewer would: vertices, skin,
//! morph targets and a straightforward CPU linear-blend skinning.

#![allow(dead_code)]

use std::collections::BTreeMap;
use std::path::PathBuf;

use glam::{Mat4, Quat, Vec3};

pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

pub fn avatar_path() -> PathBuf {
    repo_root()
        .join("assets")
        .join(kamen_avatar_gen::AVATAR_FILE)
}

pub fn vrm_path() -> PathBuf {
    repo_root().join("assets").join(kamen_avatar_gen::VRM_FILE)
}

pub struct Primitive {
    pub mesh: String,
    pub material: String,
    pub positions: Vec<Vec3>,
    pub normals: Vec<Vec3>,
    pub joints: Vec<[u16; 4]>,
    pub weights: Vec<[f32; 4]>,
    /// Per target (in `Model::target_names` order), per vertex.
    pub targets: Vec<Vec<Vec3>>,
}

pub struct Model {
    pub primitives: Vec<Primitive>,
    pub target_names: Vec<String>,
    /// Skin joint order: node names.
    pub joint_names: Vec<String>,
    pub inverse_binds: Vec<Mat4>,
    nodes: Vec<NodeInfo>,
}

struct NodeInfo {
    name: String,
    parent: Option<usize>,
    translation: Vec3,
    rotation: Quat,
    scale: Vec3,
}

pub fn load() -> Model {
    let path = avatar_path();
    let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    let gltf = gltf::Gltf::from_slice(&bytes).expect("the avatar parses as glTF");
    let blob = gltf.blob.clone().expect("GLB binary chunk");
    let doc = &gltf.document;

    let mut nodes: Vec<NodeInfo> = doc
        .nodes()
        .map(|n| {
            let (t, r, s) = n.transform().decomposed();
            NodeInfo {
                name: n.name().unwrap_or_default().to_string(),
                parent: None,
                translation: Vec3::from(t),
                rotation: Quat::from_array(r),
                scale: Vec3::from(s),
            }
        })
        .collect();
    for n in doc.nodes() {
        for c in n.children() {
            nodes[c.index()].parent = Some(n.index());
        }
    }

    let skin = doc.skins().next().expect("one skin");
    let joint_names = skin
        .joints()
        .map(|j| j.name().unwrap_or_default().to_string())
        .collect();
    let inverse_binds = skin
        .reader(|_| Some(&blob))
        .read_inverse_bind_matrices()
        .expect("inverse bind matrices")
        .map(|m| Mat4::from_cols_array_2d(&m))
        .collect();

    let mut target_names = Vec::new();
    let mut primitives = Vec::new();
    for node in doc.nodes() {
        let Some(mesh) = node.mesh() else { continue };
        assert!(
            node.skin().is_some(),
            "mesh node {:?} is skinned",
            node.name()
        );
        if let Some(extras) = mesh.extras() {
            let v: serde_json::Value = serde_json::from_str(extras.get()).expect("extras JSON");
            target_names = v["targetNames"]
                .as_array()
                .expect("targetNames")
                .iter()
                .map(|n| n.as_str().expect("name").to_string())
                .collect();
        }
        for prim in mesh.primitives() {
            let reader = prim.reader(|_| Some(&blob));
            let positions: Vec<Vec3> = reader
                .read_positions()
                .expect("positions")
                .map(Vec3::from)
                .collect();
            let normals = reader
                .read_normals()
                .expect("normals")
                .map(Vec3::from)
                .collect();
            let joints = reader.read_joints(0).expect("joints").into_u16().collect();
            let weights = reader
                .read_weights(0)
                .expect("weights")
                .into_f32()
                .collect();
            let targets = reader
                .read_morph_targets()
                .map(|(p, _, _)| p.expect("position deltas").map(Vec3::from).collect())
                .collect();
            primitives.push(Primitive {
                mesh: mesh.name().unwrap_or_default().to_string(),
                material: prim.material().name().unwrap_or_default().to_string(),
                positions,
                normals,
                joints,
                weights,
                targets,
            });
        }
    }
    Model {
        primitives,
        target_names,
        joint_names,
        inverse_binds,
        nodes,
    }
}

impl Model {
    fn world(&self, node: usize, posed: &BTreeMap<usize, Quat>) -> Mat4 {
        let n = &self.nodes[node];
        let rotation = n.rotation * posed.get(&node).copied().unwrap_or(Quat::IDENTITY);
        let local = Mat4::from_scale_rotation_translation(n.scale, rotation, n.translation);
        match n.parent {
            Some(p) => self.world(p, posed) * local,
            None => local,
        }
    }

    fn node_index(&self, name: &str) -> usize {
        self.nodes
            .iter()
            .position(|n| n.name == name)
            .unwrap_or_else(|| panic!("no node named {name}"))
    }

    /// World position of a node at rest.
    pub fn node_position(&self, name: &str) -> Vec3 {
        self.world(self.node_index(name), &BTreeMap::new())
            .transform_point3(Vec3::ZERO)
    }

    /// Every primitive's vertices skinned with `rotation` applied to the joint `joint` (local,
    /// after its rest rotation).
    pub fn skinned(&self, joint: &str, rotation: Quat) -> Vec<Vec<Vec3>> {
        let mut posed = BTreeMap::new();
        posed.insert(self.node_index(joint), rotation);
        let matrices: Vec<Mat4> = self
            .joint_names
            .iter()
            .zip(&self.inverse_binds)
            .map(|(name, ibm)| self.world(self.node_index(name), &posed) * *ibm)
            .collect();
        self.primitives
            .iter()
            .map(|prim| {
                prim.positions
                    .iter()
                    .zip(prim.joints.iter().zip(&prim.weights))
                    .map(|(&p, (j, w))| {
                        (0..4)
                            .map(|k| matrices[j[k] as usize].transform_point3(p) * w[k])
                            .sum()
                    })
                    .collect()
            })
            .collect()
    }

    pub fn target_index(&self, name: &str) -> usize {
        self.target_names
            .iter()
            .position(|n| n == name)
            .unwrap_or_else(|| panic!("no morph target {name}"))
    }

    pub fn primitives_of(&self, material: &str) -> impl Iterator<Item = &Primitive> {
        self.primitives
            .iter()
            .filter(move |p| p.material == material)
    }
}
