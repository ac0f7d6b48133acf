//! Meshes and primitives: vertex attributes, indices, skin attributes and sparse morph targets.
//!
//! Every accessor is decoded once per file and shared by the primitives that use it (VRoid and
//! UniVRM give all primitives of a mesh the same vertices); each primitive's own GPU copy is
//! still charged to the budget, since the renderer uploads one per primitive.

use std::collections::HashMap;
use std::sync::Arc;

use glam::Vec3;
use gltf::mesh::Mode;
use serde_json::Value;

use crate::LoadError;
use crate::accessor::{decode, read_f32, read_u32};
use crate::budget::Budget;
use crate::model::{Material, Mesh, MorphTarget, Primitive};

/// Bytes the renderer keeps per vertex of a primitive (positions, normals, UVs, joints and
/// weights as f32 vertex attributes) and per vertex of a morphed one (the blended copies).
const GPU_BYTES_PER_VERTEX: u64 = (3 + 3 + 2 + 4 + 4) * 4;
const MORPH_BYTES_PER_VERTEX: u64 = (3 + 3) * 4;

/// Indices after the range check: the largest one, to compare with each primitive's count.
struct Indices {
    triangles: Arc<[u32]>,
    max: Option<u32>,
}

/// Decoded arrays of one file, keyed by the accessors they come from.
pub(crate) struct MeshReader<'a> {
    buffers: &'a [Vec<u8>],
    budget: &'a mut Budget,
    positions: HashMap<usize, Arc<[Vec3]>>,
    normals: HashMap<usize, Arc<[Vec3]>>,
    smooth_normals: HashMap<(usize, Option<usize>), Arc<[Vec3]>>,
    uvs: HashMap<usize, Arc<[[f32; 2]]>>,
    joints: HashMap<usize, Arc<[[u16; 4]]>>,
    weights: HashMap<usize, Arc<[[f32; 4]]>>,
    indices: HashMap<usize, Indices>,
    /// Keyed by the delta accessors and the primitive's vertex count (checked on creation).
    targets: HashMap<(Option<usize>, Option<usize>, usize), Arc<MorphTarget>>,
}

/// The cached value for `key`, made by `make` the first time.
fn cached<K: std::hash::Hash + Eq, V: Clone>(
    cache: &mut HashMap<K, V>,
    key: K,
    make: impl FnOnce() -> Result<V, LoadError>,
) -> Result<V, LoadError> {
    if let Some(v) = cache.get(&key) {
        return Ok(v.clone());
    }
    let v = make()?;
    cache.insert(key, v.clone());
    Ok(v)
}

impl<'a> MeshReader<'a> {
    pub fn new(buffers: &'a [Vec<u8>], budget: &'a mut Budget) -> Self {
        MeshReader {
            buffers,
            budget,
            positions: HashMap::new(),
            normals: HashMap::new(),
            smooth_normals: HashMap::new(),
            uvs: HashMap::new(),
            joints: HashMap::new(),
            weights: HashMap::new(),
            indices: HashMap::new(),
            targets: HashMap::new(),
        }
    }

    pub fn mesh(
        &mut self,
        mesh: &gltf::Mesh,
        json: &Value,
        materials: &[Material],
    ) -> Result<Mesh, LoadError> {
        let mut primitives = Vec::new();
        let mut target_count = 0;
        for primitive in mesh.primitives() {
            if primitive.mode() != Mode::Triangles {
                continue; // points and lines are not part of an avatar's skin
            }
            let p = self.primitive(mesh, &primitive, materials)?;
            target_count = target_count.max(p.targets.len());
            primitives.push(p);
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

    fn primitive(
        &mut self,
        mesh: &gltf::Mesh,
        primitive: &gltf::Primitive,
        materials: &[Material],
    ) -> Result<Primitive, LoadError> {
        let what = |a: &str| format!("mesh {} ({}): {a}", mesh.index(), mesh.name().unwrap_or(""));
        let position_accessor = primitive
            .get(&gltf::Semantic::Positions)
            .ok_or_else(|| LoadError::Invalid(what("a primitive has no POSITION")))?;
        let (buffers, budget) = (self.buffers, &mut *self.budget);
        let positions = cached(&mut self.positions, position_accessor.index(), || {
            Ok(read_f32::<3>(&position_accessor, buffers, budget)?
                .into_iter()
                .map(Vec3::from)
                .collect())
        })?;
        let n = positions.len();
        let index_accessor = primitive.indices();
        let indices = match &index_accessor {
            Some(a) => {
                let budget = &mut *self.budget;
                let (triangles, max) = cached_indices(&mut self.indices, a, buffers, budget)?;
                if max.is_some_and(|m| m as usize >= n) {
                    return Err(LoadError::Invalid(what("an index is out of range")));
                }
                triangles
            }
            None => {
                self.budget
                    .charge_array::<u32>(n, || what("implicit indices"))?;
                (0..(n / 3 * 3) as u32).collect()
            }
        };
        let normals = match primitive.get(&gltf::Semantic::Normals) {
            Some(a) => {
                let budget = &mut *self.budget;
                cached(&mut self.normals, a.index(), || {
                    Ok(decode(&a, buffers, budget, |v: [f64; 3]| {
                        Vec3::new(v[0] as f32, v[1] as f32, v[2] as f32).normalize_or_zero()
                    })?
                    .into())
                })?
            }
            None => {
                let key = (position_accessor.index(), index_accessor.map(|a| a.index()));
                let budget = &mut *self.budget;
                cached(&mut self.smooth_normals, key, || {
                    budget.charge_array::<Vec3>(n, || what("computed normals"))?;
                    Ok(smooth_normals(&positions, &indices).into())
                })?
            }
        };
        // The set the material's texture reads (TEXCOORD_0 unless it says otherwise).
        let uv_set = primitive
            .material()
            .index()
            .and_then(|m| materials.get(m))
            .map_or(0, |m| m.base_color_uv_set);
        let uvs = match primitive.get(&gltf::Semantic::TexCoords(uv_set)) {
            Some(a) => {
                let budget = &mut *self.budget;
                Some(cached(&mut self.uvs, a.index(), || {
                    Ok(read_f32::<2>(&a, buffers, budget)?.into())
                })?)
            }
            None => None,
        };
        let (joints, weights) = match (
            primitive.get(&gltf::Semantic::Joints(0)),
            primitive.get(&gltf::Semantic::Weights(0)),
        ) {
            (Some(j), Some(w)) => {
                let budget = &mut *self.budget;
                let joints = cached(&mut self.joints, j.index(), || {
                    Ok(decode(&j, buffers, budget, |v: [f64; 4]| {
                        v.map(|x| x.clamp(0.0, u16::MAX as f64) as u16)
                    })?
                    .into())
                })?;
                let budget = &mut *self.budget;
                let weights = cached(&mut self.weights, w.index(), || {
                    Ok(decode(&w, buffers, budget, |v: [f64; 4]| {
                        let w = v.map(|x| x as f32);
                        let sum: f32 = w.iter().sum();
                        if sum > 0.0 {
                            w.map(|x| x / sum)
                        } else {
                            [1.0, 0.0, 0.0, 0.0]
                        }
                    })?
                    .into())
                })?;
                (joints, weights)
            }
            _ => (Arc::from([]), Arc::from([])),
        };
        for (name, len) in [
            ("NORMAL", normals.len()),
            ("TEXCOORD", uvs.as_ref().map_or(n, |u| u.len())),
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
            let index = targets.len();
            let (dp, dn) = (target.positions(), target.normals());
            let key = (
                dp.as_ref().map(|a| a.index()),
                dn.as_ref().map(|a| a.index()),
                n,
            );
            let sparse = match self.targets.get(&key) {
                Some(t) => t.clone(),
                None => {
                    let t = Arc::new(self.morph_target(dp, dn, n, &|a| {
                        what(&format!("morph target {index} {a}"))
                    })?);
                    self.targets.insert(key, t.clone());
                    t
                }
            };
            targets.push(sparse);
        }
        let gpu_bytes = n as u64 * GPU_BYTES_PER_VERTEX
            + indices.len() as u64 * 4
            + if targets.is_empty() {
                0
            } else {
                n as u64 * MORPH_BYTES_PER_VERTEX
            };
        self.budget.charge(gpu_bytes, || {
            what(&format!(
                "a primitive's {n} vertices and {} indices on the GPU",
                indices.len()
            ))
        })?;
        Ok(Primitive {
            positions,
            normals,
            uvs,
            joints,
            weights,
            indices,
            material: primitive.material().index(),
            targets,
        })
    }

    /// A morph target as the vertices it moves; `n` is the primitive's vertex count.
    fn morph_target(
        &mut self,
        positions: Option<gltf::Accessor>,
        normals: Option<gltf::Accessor>,
        n: usize,
        what: &dyn Fn(&str) -> String,
    ) -> Result<MorphTarget, LoadError> {
        let mut dense = Vec::new();
        for (attribute, accessor) in [("POSITION", positions), ("NORMAL", normals)] {
            let deltas = accessor
                .map(|a| read_f32::<3>(&a, self.buffers, self.budget))
                .transpose()?;
            if let Some(len) = deltas.as_ref().map(Vec::len).filter(|&len| len != n) {
                return Err(LoadError::Invalid(what(&format!(
                    "{attribute} has {len} elements, POSITION has {n}"
                ))));
            }
            dense.push(deltas);
        }
        let (dpos, dnor) = (&dense[0], &dense[1]);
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
        // The dense deltas are gone; the sparse target stays.
        let dense_bytes: u64 = dense
            .iter()
            .flatten()
            .map(|d| (d.len() * std::mem::size_of::<[f32; 3]>()) as u64)
            .sum();
        self.budget.refund(dense_bytes);
        self.budget
            .charge_array::<(u32, Vec3, Vec3)>(sparse.vertices.len(), || what("(sparse)"))?;
        Ok(sparse)
    }
}

fn cached_indices(
    cache: &mut HashMap<usize, Indices>,
    accessor: &gltf::Accessor,
    buffers: &[Vec<u8>],
    budget: &mut Budget,
) -> Result<(Arc<[u32]>, Option<u32>), LoadError> {
    if let Some(entry) = cache.get(&accessor.index()) {
        return Ok((entry.triangles.clone(), entry.max));
    }
    let mut all = read_u32(accessor, buffers, budget)?;
    all.truncate(all.len() / 3 * 3);
    let max = all.iter().copied().max();
    let triangles: Arc<[u32]> = all.into();
    cache.insert(
        accessor.index(),
        Indices {
            triangles: triangles.clone(),
            max,
        },
    );
    Ok((triangles, max))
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
