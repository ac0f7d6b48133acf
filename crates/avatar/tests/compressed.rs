//! Compressed glTF through the page's own decoding (animator-web/www/compressed.js with the
//! official meshoptimizer and Draco decoders, run in Node by tests/vrm/decode.mjs): the original
//! VALID files (EXT_meshopt_compression + KHR_mesh_quantization) load as their `.plain` twins,
//! a Draco copy of kamen.glb made here with glTF-Transform loads as its source, and broken
//! compressed data is one clear error.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use glam::{Mat4, Vec3};
use kamen_avatar::compressed::{decode_requests, read_container, write_container};
use kamen_avatar::skeleton::{Pose, skin_positions, world_matrices};
use kamen_avatar::{Avatar, LoadOptions};

struct Scratch(PathBuf);

impl Scratch {
    fn new(test: &str) -> Scratch {
        let dir =
            std::env::temp_dir().join(format!("kamen-compressed-{}-{test}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        Scratch(dir)
    }

    fn path(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn node_script(script: &str, args: &[&Path]) -> std::process::Output {
    let root = kamen_testdata::workspace_root();
    assert!(
        root.join("tests/node_modules/meshoptimizer").exists(),
        "tests/node_modules lacks the decoders: run `scripts/setup.sh --test` (or `cd tests && npm ci`)"
    );
    Command::new("node")
        .arg(root.join(script))
        .args(args)
        .current_dir(root.join("tests"))
        .output()
        .expect("running node (Node.js runs the page's decoders in the tests)")
}

/// Decodes `bytes` the way the page does: requests, the decoders, the decoded load.
fn load_compressed(bytes: &[u8], scratch: &Scratch) -> Result<Avatar, String> {
    let options = LoadOptions::default();
    let requests = decode_requests(bytes, &HashMap::new(), &options)
        .map_err(|e| e.to_string())?
        .expect("the file is compressed");
    let (request_file, answer_file) = (scratch.path("requests.bin"), scratch.path("answer.bin"));
    std::fs::write(&request_file, &requests).unwrap();
    let out = node_script("tests/vrm/decode.mjs", &[&request_file, &answer_file]);
    if !out.status.success() {
        return Err(String::from_utf8_lossy(&out.stderr).trim().to_string());
    }
    let answer = std::fs::read(&answer_file).unwrap();
    Avatar::load_decoded(bytes, &HashMap::new(), &answer, &options).map_err(|e| e.to_string())
}

/// Every vertex of every primitive in the rest pose, world space, per primitive.
fn rest_vertices(avatar: &Avatar) -> Vec<Vec<Vec3>> {
    let pose = Pose::rest(avatar);
    let world = world_matrices(avatar, &pose.rotations, Mat4::IDENTITY);
    let mut out = Vec::new();
    for n in avatar.mesh_nodes() {
        let mesh = &avatar.meshes[avatar.nodes[n].mesh.unwrap()];
        for (p, prim) in mesh.primitives.iter().enumerate() {
            out.push(skin_positions(avatar, n, p, &prim.positions, &world));
        }
    }
    out
}

#[test]
fn original_valid_files_decode_to_their_plain_twins() {
    for name in ["valid_white_m_1_casual", "valid_asian_f_1_default"] {
        let scratch = Scratch::new(name);
        let original = std::fs::read(kamen_testdata::avatar_path(&format!("{name}.glb"))).unwrap();
        let plain =
            std::fs::read(kamen_testdata::avatar_path(&format!("{name}.plain.glb"))).unwrap();
        let decoded =
            load_compressed(&original, &scratch).unwrap_or_else(|e| panic!("{name}: {e}"));
        let twin = Avatar::load(&plain, &HashMap::new()).unwrap();
        assert_eq!(decoded.meshes.len(), twin.meshes.len(), "{name}: meshes");
        assert_eq!(decoded.images.len(), twin.images.len(), "{name}: images");
        for (a, b) in decoded.meshes.iter().zip(&twin.meshes) {
            assert_eq!(a.target_names, b.target_names, "{name}: {} targets", a.name);
            assert_eq!(a.primitives.len(), b.primitives.len(), "{name}: {}", a.name);
            for (pa, pb) in a.primitives.iter().zip(&b.primitives) {
                assert_eq!(pa.indices, pb.indices, "{name}: {} indices", a.name);
                assert_eq!(pa.joints, pb.joints, "{name}: {} joints", a.name);
                let moved = |p: &kamen_avatar::model::Primitive| -> usize {
                    p.targets.iter().map(|t| t.vertices.len()).sum()
                };
                assert!(
                    moved(pa).abs_diff(moved(pb)) * 100 <= moved(pb).max(1),
                    "{name}: {} morphed vertices {} vs {}",
                    a.name,
                    moved(pa),
                    moved(pb)
                );
                let uv_error = pa
                    .uvs
                    .iter()
                    .flat_map(|u| u.iter())
                    .zip(pb.uvs.iter().flat_map(|u| u.iter()))
                    .map(|(x, y)| (x[0] - y[0]).abs().max((x[1] - y[1]).abs()))
                    .fold(0.0, f32::max);
                assert!(
                    uv_error < 1e-3,
                    "{name}: {} texture coordinates differ by {uv_error}",
                    a.name
                );
            }
        }
        // Quantized positions, dequantized: the same rest shape to within the quantization step.
        let (va, vb) = (rest_vertices(&decoded), rest_vertices(&twin));
        let worst = va
            .iter()
            .flatten()
            .zip(vb.iter().flatten())
            .map(|(a, b)| (*a - *b).length())
            .fold(0.0, f32::max);
        println!(
            "{name}: decoded vertices within {:.3} mm of the plain twin's",
            worst * 1e3
        );
        assert!(worst < 5e-4, "{name}: vertices {:.3} mm apart", worst * 1e3);
        // …and the same animation (the mapped head morphs and bones).
        assert_eq!(
            kamen_avatar::Rig::new(&decoded, None).unwrap().summary,
            kamen_avatar::Rig::new(&twin, None).unwrap().summary
        );
    }
}

/// The nearest of `points` to `p`, through a grid of `cell`-sized buckets.
struct Grid {
    cell: f32,
    buckets: HashMap<(i32, i32, i32), Vec<Vec3>>,
}

impl Grid {
    fn new(points: &[Vec3], cell: f32) -> Grid {
        let mut buckets: HashMap<_, Vec<Vec3>> = HashMap::new();
        for p in points {
            buckets.entry(Self::key(*p, cell)).or_default().push(*p);
        }
        Grid { cell, buckets }
    }

    fn key(p: Vec3, cell: f32) -> (i32, i32, i32) {
        let k = (p / cell).floor();
        (k.x as i32, k.y as i32, k.z as i32)
    }

    fn nearest(&self, p: Vec3) -> f32 {
        let (x, y, z) = Self::key(p, self.cell);
        let mut best = f32::MAX;
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    for q in self
                        .buckets
                        .get(&(x + dx, y + dy, z + dz))
                        .into_iter()
                        .flatten()
                    {
                        best = best.min((*q - p).length());
                    }
                }
            }
        }
        best
    }
}

fn area(positions: &[Vec3], indices: &[u32]) -> f32 {
    indices
        .chunks_exact(3)
        .map(|t| {
            let [a, b, c] = [t[0], t[1], t[2]].map(|i| positions[i as usize]);
            (b - a).cross(c - a).length() * 0.5
        })
        .sum()
}

#[test]
fn a_draco_copy_made_with_gltf_transform_decodes_to_its_source() {
    let scratch = Scratch::new("draco");
    let source_path = kamen_testdata::workspace_root().join("assets/avatars/kamen.glb");
    let draco_path = scratch.path("kamen_draco.glb");
    let out = node_script("tests/vrm/draco.mjs", &[&source_path, &draco_path]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let counts: serde_json::Value =
        serde_json::from_slice(out.stdout.split(|&b| b == b'\n').next().unwrap()).unwrap();
    assert!(counts["compressed"].as_u64().unwrap() >= 10, "{counts}");
    let bytes = std::fs::read(&draco_path).unwrap();
    assert!(matches!(
        Avatar::load(&bytes, &HashMap::new()),
        Err(kamen_avatar::LoadError::UnsupportedExtensions(_))
    ));
    let decoded = load_compressed(&bytes, &scratch).unwrap();
    let source = Avatar::load(&std::fs::read(&source_path).unwrap(), &HashMap::new()).unwrap();
    let (dv, sv) = (rest_vertices(&decoded), rest_vertices(&source));
    assert_eq!(dv.len(), sv.len());
    let mut worst = 0.0_f32;
    let mut p = 0;
    for (mesh_d, mesh_s) in decoded.meshes.iter().zip(&source.meshes) {
        assert_eq!(mesh_d.target_names, mesh_s.target_names);
        for (pd, ps) in mesh_d.primitives.iter().zip(&mesh_s.primitives) {
            assert_eq!(
                pd.indices.len(),
                ps.indices.len(),
                "{}: triangles",
                mesh_d.name
            );
            // Edgebreaker may split vertices along its seams (not where morph targets hold the
            // order): every vertex of each side lies on one of the other's.
            if !ps.targets.is_empty() {
                assert_eq!(
                    pd.positions.len(),
                    ps.positions.len(),
                    "{}: vertices",
                    mesh_d.name
                );
            }
            let (to_source, to_decoded) = (Grid::new(&sv[p], 0.002), Grid::new(&dv[p], 0.002));
            for v in &dv[p] {
                worst = worst.max(to_source.nearest(*v));
            }
            for v in &sv[p] {
                worst = worst.max(to_decoded.nearest(*v));
            }
            let (ad, as_) = (
                area(&pd.positions, &pd.indices),
                area(&ps.positions, &ps.indices),
            );
            assert!(
                (ad - as_).abs() <= 0.01 * as_,
                "{}: area {ad} vs {as_}",
                mesh_d.name
            );
            // Morph targets still move the vertices they moved (Draco may reorder vertices).
            let moved = |p: &kamen_avatar::model::Primitive| -> usize {
                p.targets.iter().map(|t| t.vertices.len()).sum()
            };
            assert_eq!(moved(pd), moved(ps), "{}: morphed vertices", mesh_d.name);
            p += 1;
        }
    }
    println!(
        "Draco copy: every vertex within {:.3} mm of one of the other side's",
        worst * 1e3
    );
    assert!(worst < 1e-3, "{:.3} mm", worst * 1e3);
}

#[test]
fn corrupt_compressed_data_is_one_clear_error() {
    let scratch = Scratch::new("corrupt");
    let original =
        std::fs::read(kamen_testdata::avatar_path("valid_white_m_1_casual.glb")).unwrap();
    let options = LoadOptions::default();
    let requests = decode_requests(&original, &HashMap::new(), &options)
        .unwrap()
        .unwrap();
    // Garble the compressed bytes of every request (their headers stay): the decoder refuses.
    let (items, data) = read_container(&requests).unwrap();
    let mut garbled = data.to_vec();
    for (i, b) in garbled.iter_mut().enumerate() {
        *b = b.wrapping_mul(31).wrapping_add(i as u8);
    }
    let blobs: Vec<&[u8]> = items
        .iter()
        .map(|item| {
            let at = item["offset"].as_u64().unwrap() as usize;
            &garbled[at..at + item["length"].as_u64().unwrap() as usize]
        })
        .collect();
    let request_file = scratch.path("garbled.bin");
    std::fs::write(&request_file, write_container(items.clone(), &blobs)).unwrap();
    let start = std::time::Instant::now();
    let out = node_script(
        "tests/vrm/decode.mjs",
        &[&request_file, &scratch.path("never.bin")],
    );
    assert!(!out.status.success());
    let message = String::from_utf8_lossy(&out.stderr).trim().to_string();
    assert_eq!(message.lines().count(), 1, "one line: {message}");
    assert!(
        message.starts_with("cannot decode buffer view")
            && message.contains("EXT_meshopt_compression"),
        "{message}"
    );
    assert!(start.elapsed().as_secs() < 20, "no hang");

    // An answer that does not fit the file is refused by the loader, naming the view.
    let short = write_container(
        vec![
            serde_json::json!({"kind": "meshopt", "view": items[0]["view"], "offset": 0, "length": 4}),
        ],
        &[&[0, 0, 0, 0]],
    );
    let error = Avatar::load_decoded(&original, &HashMap::new(), &short, &options).unwrap_err();
    assert!(error.to_string().contains("decoded to 4 bytes"), "{error}");
    // Nothing compressed: no requests.
    let plain = std::fs::read(kamen_testdata::avatar_path(
        "valid_white_m_1_casual.plain.glb",
    ))
    .unwrap();
    assert!(
        decode_requests(&plain, &HashMap::new(), &options)
            .unwrap()
            .is_none()
    );
    // A budget too small for the decoded data: refused before decoding.
    let tiny = LoadOptions {
        budget_bytes: 1 << 20,
    };
    assert!(matches!(
        decode_requests(&original, &HashMap::new(), &tiny),
        Err(kamen_avatar::LoadError::TooBig(_))
    ));
}
