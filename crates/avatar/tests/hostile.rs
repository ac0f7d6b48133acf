//! Hostile avatar files: deep hierarchies, shared sparse accessors, image bombs, and mutations of
//! the real avatars (bit flips, truncation, huge counts, reordered fields). Loading must never
//! panic, never allocate past its budget, and fail with one clear line.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::collections::HashMap;
use std::sync::Arc;

use glam::Mat4;
use kamen_avatar::{Avatar, LoadError, LoadOptions, Rig, Role, find_bone, head_bounds};
use proptest::prelude::*;
use serde_json::{Value, json};

/// Counts this thread's heap bytes, so a test can measure what one load allocates at its peak
/// (tests run on parallel threads; each measures its own).
struct CountingAllocator;

thread_local! {
    static LIVE: Cell<isize> = const { Cell::new(0) };
    static PEAK: Cell<isize> = const { Cell::new(0) };
}

fn track(delta: isize) {
    let _ = LIVE.try_with(|live| {
        let now = live.get() + delta;
        live.set(now);
        let _ = PEAK.try_with(|peak| peak.set(peak.get().max(now)));
    });
}

unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        track(layout.size() as isize);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        track(-(layout.size() as isize));
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        track(new_size as isize - layout.size() as isize);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

/// The result of `f` and the most bytes it had allocated at once.
fn peak_bytes<T>(f: impl FnOnce() -> T) -> (T, u64) {
    let start = LIVE.with(Cell::get);
    PEAK.with(|p| p.set(start));
    let out = f();
    let peak = PEAK.with(Cell::get) - start;
    (out, peak.max(0) as u64)
}

fn glb(json: &Value, bin: &[u8]) -> Vec<u8> {
    glb_text(serde_json::to_vec(json).unwrap(), bin)
}

fn glb_text(mut json_bytes: Vec<u8>, bin: &[u8]) -> Vec<u8> {
    while !json_bytes.len().is_multiple_of(4) {
        json_bytes.push(b' ');
    }
    let mut bin = bin.to_vec();
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let mut out = Vec::new();
    let total = 12 + 8 + json_bytes.len() + if bin.is_empty() { 0 } else { 8 + bin.len() };
    out.extend(b"glTF");
    out.extend(2u32.to_le_bytes());
    out.extend((total as u32).to_le_bytes());
    out.extend((json_bytes.len() as u32).to_le_bytes());
    out.extend(b"JSON");
    out.extend(json_bytes);
    if !bin.is_empty() {
        out.extend((bin.len() as u32).to_le_bytes());
        out.extend(b"BIN\0");
        out.extend(bin);
    }
    out
}

/// The JSON and binary chunks of a GLB, if it still has them.
fn try_unpack(bytes: &[u8]) -> Option<(Value, Vec<u8>)> {
    let glb = gltf::binary::Glb::from_slice(bytes).ok()?;
    let json = serde_json::from_slice(&glb.json).ok()?;
    Some((json, glb.bin.map(|b| b.into_owned()).unwrap_or_default()))
}

fn unpack(bytes: &[u8]) -> (Value, Vec<u8>) {
    try_unpack(bytes).expect("a GLB with valid JSON")
}

fn f32_bytes(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// A chain of `depth` nodes, the deepest named `Head`, and a triangle skinned to the last two.
fn deep_chain(depth: usize) -> Vec<u8> {
    let mut nodes: Vec<Value> = (0..depth)
        .map(|i| {
            let mut node = json!({"name": format!("bone{i}"), "translation": [0.0, 0.001, 0.0]});
            if i + 1 < depth {
                node["children"] = json!([i + 1]);
            }
            node
        })
        .collect();
    nodes[depth - 1]["name"] = json!("Head");
    nodes.push(json!({"name": "Body", "mesh": 0, "skin": 0}));
    let positions = [0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 0.1, 0.0];
    let joints: [u8; 12] = [0, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0];
    let weights = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0];
    let ibm: Vec<f32> = [Mat4::IDENTITY, Mat4::IDENTITY]
        .iter()
        .flat_map(|m| m.to_cols_array())
        .collect();
    let mut bin = f32_bytes(&positions);
    bin.extend(joints);
    bin.extend(f32_bytes(&weights));
    bin.extend(f32_bytes(&ibm));
    let doc = json!({
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0, depth]}],
        "nodes": nodes,
        "buffers": [{"byteLength": bin.len()}],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": 36},
            {"buffer": 0, "byteOffset": 36, "byteLength": 12},
            {"buffer": 0, "byteOffset": 48, "byteLength": 48},
            {"buffer": 0, "byteOffset": 96, "byteLength": 128}
        ],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3",
             "min": [0.0, 0.0, 0.0], "max": [0.1, 0.1, 0.0]},
            {"bufferView": 1, "componentType": 5121, "count": 3, "type": "VEC4"},
            {"bufferView": 2, "componentType": 5126, "count": 3, "type": "VEC4"},
            {"bufferView": 3, "componentType": 5126, "count": 2, "type": "MAT4"}
        ],
        "meshes": [{"primitives": [{"attributes":
            {"POSITION": 0, "JOINTS_0": 1, "WEIGHTS_0": 2}}]}],
        "skins": [{"joints": [depth - 2, depth - 1], "inverseBindMatrices": 3}]
    });
    glb(&doc, &bin)
}

#[test]
fn a_chain_of_100_000_nodes_loads_frames_and_rigs() {
    let depth = 100_000;
    let avatar = Avatar::load(&deep_chain(depth), &HashMap::new()).unwrap();
    assert_eq!(avatar.nodes.len(), depth + 1);
    assert_eq!(avatar.node_order.len(), depth + 1);
    // Parents before children.
    let mut position = vec![0; avatar.nodes.len()];
    for (i, &n) in avatar.node_order.iter().enumerate() {
        position[n] = i;
    }
    assert!(
        avatar
            .nodes
            .iter()
            .enumerate()
            .all(|(n, node)| node.parent.is_none_or(|p| position[p] < position[n]))
    );
    let head = find_bone(&avatar, Role::Head);
    assert_eq!(head, Some(depth - 1));
    let (head_box, _) = head_bounds(&avatar, head, Mat4::IDENTITY).unwrap();
    // The head sits 0.001 m × 100 000 up the chain; its vertices follow it.
    assert!(
        (head_box.center().y - 100.0).abs() < 0.1,
        "{:?}",
        head_box.center()
    );
    Rig::new(&avatar, None).unwrap();
    let back = Avatar::from_bytes(&avatar.to_bytes()).unwrap();
    assert_eq!(back.node_order, avatar.node_order);
}

#[test]
fn cycles_and_non_root_scene_nodes_are_refused() {
    let (mut doc, bin) = unpack(&deep_chain(4));
    doc["nodes"][3]["children"] = json!([1]);
    let e = Avatar::load(&glb(&doc, &bin), &HashMap::new()).unwrap_err();
    assert!(e.to_string().contains("two parents"), "{e}");
    let (mut doc, bin) = unpack(&deep_chain(4));
    doc["nodes"][3]["children"] = json!([0]);
    doc["scenes"][0]["nodes"] = json!([4]);
    let e = Avatar::load(&glb(&doc, &bin), &HashMap::new()).unwrap_err();
    assert!(e.to_string().contains("cycle"), "{e}");
    let (mut doc, bin) = unpack(&deep_chain(4));
    doc["scenes"][0]["nodes"] = json!([0, 2]);
    let e = Avatar::load(&glb(&doc, &bin), &HashMap::new()).unwrap_err();
    assert!(e.to_string().contains("lists node 2"), "{e}");
}

/// `primitives` primitives sharing one accessor of `count` VEC3 with no data of its own (one
/// sparse substitution): a 2 KB file declaring gigabytes.
fn shared_sparse(primitives: usize, count: usize) -> Vec<u8> {
    let bin = [f32_bytes(&[0.0, 1.0, 0.0]), 0u32.to_le_bytes().to_vec()].concat();
    let doc = json!({
        "asset": {"version": "2.0"},
        "nodes": [{"mesh": 0}],
        "buffers": [{"byteLength": bin.len()}],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": 12},
            {"buffer": 0, "byteOffset": 12, "byteLength": 4}
        ],
        "accessors": [{"componentType": 5126, "count": count, "type": "VEC3",
            "min": [0.0, 0.0, 0.0], "max": [0.0, 1.0, 0.0],
            "sparse": {"count": 1,
                "indices": {"bufferView": 1, "componentType": 5125},
                "values": {"bufferView": 0}}}],
        "meshes": [{"primitives": vec![json!({"attributes": {"POSITION": 0}}); primitives]}]
    });
    glb(&doc, &bin)
}

#[test]
fn a_shared_sparse_accessor_is_decoded_once_and_the_budget_stops_the_copies() {
    let file = shared_sparse(24, 5_592_405);
    assert!(file.len() < 4096, "{} bytes", file.len());
    let options = LoadOptions::default();
    let (result, peak) = peak_bytes(|| Avatar::load_with(&file, &HashMap::new(), &options));
    let e = result.unwrap_err();
    assert!(matches!(e, LoadError::TooBig(_)), "{e}");
    let text = e.to_string();
    assert!(
        text.contains("5592405 vertices") && text.contains("512 MiB") && !text.contains('\n'),
        "{text}"
    );
    assert!(peak <= options.budget_bytes, "peak {peak} bytes");

    // Within budget, the primitives share the decoded arrays.
    let avatar = Avatar::load(&shared_sparse(3, 1000), &HashMap::new()).unwrap();
    let p = &avatar.meshes[0].primitives;
    assert!(Arc::ptr_eq(&p[0].positions, &p[2].positions));
    assert!(Arc::ptr_eq(&p[0].normals, &p[1].normals));
    assert_eq!(p[1].positions[0].y, 1.0);
}

/// A PNG whose header declares `width × height` pixels, with an empty compressed stream.
fn png_header(width: u32, height: u32) -> Vec<u8> {
    fn crc32(bytes: &[u8]) -> u32 {
        let mut crc = !0u32;
        for &b in bytes {
            crc ^= b as u32;
            for _ in 0..8 {
                crc = if crc & 1 != 0 {
                    (crc >> 1) ^ 0xEDB8_8320
                } else {
                    crc >> 1
                };
            }
        }
        !crc
    }
    let chunk = |kind: &[u8], data: &[u8]| {
        let body = [kind, data].concat();
        [
            (data.len() as u32).to_be_bytes().to_vec(),
            body.clone(),
            crc32(&body).to_be_bytes().to_vec(),
        ]
        .concat()
    };
    let ihdr = [
        width.to_be_bytes().as_slice(),
        &height.to_be_bytes(),
        &[8, 6, 0, 0, 0],
    ]
    .concat();
    [
        b"\x89PNG\r\n\x1a\n".to_vec(),
        chunk(b"IHDR", &ihdr),
        chunk(b"IDAT", &[0x78, 0x9c, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01]),
        chunk(b"IEND", &[]),
    ]
    .concat()
}

#[test]
fn image_bombs_are_refused_from_their_header() {
    let png = png_header(30_000, 30_000);
    let images = 8;
    let bin: Vec<u8> = (0..images).flat_map(|_| png.clone()).collect();
    let views: Vec<Value> = (0..images)
        .map(|i| json!({"buffer": 0, "byteOffset": i * png.len(), "byteLength": png.len()}))
        .collect();
    let doc = json!({
        "asset": {"version": "2.0"},
        "buffers": [{"byteLength": bin.len()}],
        "bufferViews": views,
        "images": (0..images).map(|i| json!({"bufferView": i, "mimeType": "image/png"}))
            .collect::<Vec<_>>(),
        "textures": (0..images).map(|i| json!({"source": i})).collect::<Vec<_>>(),
        "materials": (0..images)
            .map(|i| json!({"pbrMetallicRoughness": {"baseColorTexture": {"index": i}}}))
            .collect::<Vec<_>>(),
    });
    let (result, peak) = peak_bytes(|| Avatar::load(&glb(&doc, &bin), &HashMap::new()));
    let text = result.unwrap_err().to_string();
    assert!(
        text.contains("image 0 (30000×30000 pixels") && text.contains("budget"),
        "{text}"
    );
    assert!(peak < 16 << 20, "peak {peak} bytes");
}

#[test]
fn a_real_avatar_over_a_small_budget_says_what_did_not_fit() {
    let bytes =
        std::fs::read(kamen_testdata::workspace_root().join("assets/avatars/kamen.glb")).unwrap();
    let small = LoadOptions {
        budget_bytes: 1 << 20,
    };
    let text = Avatar::load_with(&bytes, &HashMap::new(), &small)
        .unwrap_err()
        .to_string();
    assert!(
        text.starts_with("too big to load: ") && text.contains("1.0 MiB"),
        "{text}"
    );
    let avatar = Avatar::load(&bytes, &HashMap::new()).unwrap();
    // What the page's loader worker sends reads back identically.
    let sent = avatar.to_bytes();
    let back = Avatar::from_bytes(&sent).unwrap();
    assert_eq!(back.to_bytes(), sent);
    for (mesh, sent_mesh) in back.meshes.iter().zip(&avatar.meshes) {
        for (p, q) in mesh.primitives.iter().zip(&sent_mesh.primitives) {
            assert_eq!(p.positions, q.positions);
            assert_eq!(p.normals, q.normals);
            assert_eq!(p.uvs, q.uvs);
            assert_eq!(
                (&p.joints, &p.weights, &p.indices),
                (&q.joints, &q.weights, &q.indices)
            );
            assert_eq!(p.targets, q.targets);
        }
    }
    assert!(Avatar::from_bytes(&sent[..sent.len() / 2]).is_err());
}

/// The files the mutations start from: kamen.glb and every shared avatar.
fn seeds() -> Vec<(String, Vec<u8>)> {
    let mut files = vec![(
        "kamen.glb".to_string(),
        std::fs::read(kamen_testdata::workspace_root().join("assets/avatars/kamen.glb")).unwrap(),
    )];
    for name in [
        "robot_expressive.glb",
        "cryptovoxels.vrm",
        "valid_white_m_1_casual.plain.glb",
        "valid_asian_f_1_default.glb",
    ] {
        let path = kamen_testdata::avatar_path(name);
        files.push((
            name.to_string(),
            std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display())),
        ));
    }
    files
}

/// One way to damage a file.
#[derive(Debug, Clone)]
enum Mutation {
    /// Flip bit `bit` of the byte at `at` (a fraction of the file).
    FlipBit { at: f64, bit: u8 },
    /// Keep only the first `keep` fraction of the file.
    Truncate { keep: f64 },
    /// Set the `which`-th number of the JSON to an extreme value.
    HugeNumber { which: usize, value: i64 },
    /// Reverse the key order of the `which`-th JSON object.
    ReorderFields { which: usize },
}

fn mutation() -> impl Strategy<Value = Mutation> {
    let extreme = prop_oneof![
        Just(0i64),
        Just(-1),
        Just(1 << 31),
        Just(u32::MAX as i64),
        Just(1 << 40),
        Just(i64::MAX),
        1i64..100_000_000,
    ];
    prop_oneof![
        (0.0..1.0f64, 0u8..8).prop_map(|(at, bit)| Mutation::FlipBit { at, bit }),
        (0.0..1.0f64).prop_map(|keep| Mutation::Truncate { keep }),
        (any::<usize>(), extreme).prop_map(|(which, value)| Mutation::HugeNumber { which, value }),
        any::<usize>().prop_map(|which| Mutation::ReorderFields { which }),
    ]
}

/// Calls `edit` on every number and object of `value`, in document order.
fn visit(value: &mut Value, edit: &mut dyn FnMut(&mut Value)) {
    if value.is_object() || value.is_number() {
        edit(value);
    }
    match value {
        Value::Array(items) => items.iter_mut().for_each(|v| visit(v, edit)),
        Value::Object(map) => map.values_mut().for_each(|v| visit(v, edit)),
        _ => {}
    }
}

/// `value` as JSON text with the keys of its `target`-th object (in document order) reversed
/// (serde_json's maps keep keys sorted, so the order is written by hand).
fn write_reordered(value: &Value, target: usize, seen: &mut usize, out: &mut String) {
    match value {
        Value::Object(map) => {
            let reverse = *seen == target;
            *seen += 1;
            let mut entries: Vec<_> = map.iter().collect();
            if reverse {
                entries.reverse();
            }
            out.push('{');
            for (i, (k, v)) in entries.into_iter().enumerate() {
                if i > 0 {
                    out.push(',');
                }
                out.push_str(&serde_json::to_string(k).unwrap());
                out.push(':');
                write_reordered(v, target, seen, out);
            }
            out.push('}');
        }
        Value::Array(items) => {
            out.push('[');
            for (i, v) in items.iter().enumerate() {
                if i > 0 {
                    out.push(',');
                }
                write_reordered(v, target, seen, out);
            }
            out.push(']');
        }
        leaf => out.push_str(&leaf.to_string()),
    }
}

/// The damaged file; `None` when the mutation needs JSON the file no longer has.
fn mutate(file: &[u8], mutation: &Mutation) -> Option<Vec<u8>> {
    Some(match *mutation {
        Mutation::FlipBit { at, bit } => {
            let mut out = file.to_vec();
            let i = ((at * file.len() as f64) as usize).min(file.len().checked_sub(1)?);
            out[i] ^= 1 << bit;
            out
        }
        Mutation::Truncate { keep } => file[..(keep * file.len() as f64) as usize].to_vec(),
        Mutation::HugeNumber { which, value } => {
            let (mut doc, bin) = try_unpack(file)?;
            let mut numbers = 0usize;
            visit(&mut doc, &mut |v| numbers += v.is_number() as usize);
            let target = which % numbers.max(1);
            let mut seen = 0usize;
            visit(&mut doc, &mut |v| {
                if v.is_number() {
                    if seen == target {
                        *v = json!(value);
                    }
                    seen += 1;
                }
            });
            glb(&doc, &bin)
        }
        Mutation::ReorderFields { which } => {
            let (mut doc, bin) = try_unpack(file)?;
            let mut objects = 0usize;
            visit(&mut doc, &mut |v| objects += v.is_object() as usize);
            let mut text = String::new();
            write_reordered(&doc, which % objects.max(1), &mut 0, &mut text);
            glb_text(text.into_bytes(), &bin)
        }
    })
}

/// Budget of the mutation runs: small enough that a damaged count hits it.
const FUZZ_BUDGET: u64 = 256 << 20;

proptest! {
    // Bounded in CI; PROPTEST_CASES raises it for a longer hunt.
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn damaged_avatars_fail_cleanly_within_the_budget(
        seed in 0usize..5,
        mutations in prop::collection::vec(mutation(), 1..4),
    ) {
        let seeds = seeds_cached();
        let (name, file) = &seeds[seed % seeds.len()];
        let mut damaged = file.clone();
        for m in &mutations {
            if let Some(d) = mutate(&damaged, m) {
                damaged = d;
            }
        }
        let options = LoadOptions { budget_bytes: FUZZ_BUDGET };
        let (result, peak) = peak_bytes(|| {
            std::panic::catch_unwind(|| Avatar::load_with(&damaged, &HashMap::new(), &options))
        });
        let result = result.map_err(|_| format!("{name} {mutations:?}: the loader panicked"));
        prop_assert!(result.is_ok(), "{}", result.err().unwrap_or_default());
        // The file's own copies (JSON trees, buffers) come on top of the budget.
        let slack = 8 * damaged.len() as u64 + (16 << 20);
        prop_assert!(peak <= FUZZ_BUDGET + slack, "{name} {mutations:?}: peak {peak} bytes");
        if let Err(e) = result.unwrap() {
            let text = e.to_string();
            prop_assert!(!text.is_empty() && !text.contains('\n'), "{name}: {text:?}");
        }
    }
}

fn seeds_cached() -> &'static [(String, Vec<u8>)] {
    static SEEDS: std::sync::OnceLock<Vec<(String, Vec<u8>)>> = std::sync::OnceLock::new();
    SEEDS.get_or_init(seeds)
}

#[test]
fn the_real_avatars_load_within_the_default_budget() {
    for (name, file) in seeds_cached() {
        let (result, peak) = peak_bytes(|| Avatar::load(file, &HashMap::new()));
        match result {
            Ok(_) => assert!(peak < kamen_avatar::DEFAULT_BUDGET_BYTES, "{name}: {peak}"),
            // The meshopt original is refused by name (it has a .plain twin).
            Err(LoadError::UnsupportedExtensions(e)) => {
                assert!(e.iter().any(|e| e == "EXT_meshopt_compression"), "{name}")
            }
            Err(e) => panic!("{name}: {e}"),
        }
        println!(
            "{name}: peak {:.1} MiB while loading",
            peak as f64 / 1048576.0
        );
    }
}
