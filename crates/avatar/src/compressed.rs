//! Compressed glTF: `EXT_meshopt_compression` buffer views and `KHR_draco_mesh_compression`
//! primitives. The decoding itself is done by the official decoders (meshoptimizer's and
//! Draco's, in JavaScript and WebAssembly, `animator-web/www/compressed.js`); this module says
//! what they must decode and puts their output back, so that the loader then reads a plain
//! glTF:
//!
//! 1. [`decode_requests`] lists every compressed buffer view and primitive with its compressed
//!    bytes, in a *container*;
//! 2. the decoders answer with a container of decoded bytes;
//! 3. [`crate::Avatar::load_decoded`] rewrites the file to point at them and loads it.
//!
//! A container is `u32` (little endian) JSON length, the JSON `{"items": [...]}`, then the
//! bytes every item's `offset` / `length` (from the end of the JSON) names. Request items:
//! `{"kind": "meshopt", "view", "count", "stride", "mode", "filter", "offset", "length"}` and
//! `{"kind": "draco", "mesh", "primitive", "indices": count | null, "attributes": {"<semantic>":
//! {"id", "count", "components", "componentType", "normalized"}}, "offset", "length"}`. Answer
//! items: `{"kind": "meshopt", "view", "offset", "length"}` (`count × stride` bytes) and
//! `{"kind": "draco", "mesh", "primitive", "indices": {"offset", "length"} | null, "attributes":
//! {"<semantic>": {"offset", "length"}}}` (indices as `u32`, attributes in their accessor's
//! component type, tightly packed).

use std::collections::HashMap;

use serde_json::{Value, json};

use crate::LoadError;
use crate::budget::LoadOptions;
use crate::load::resolve_uri;
use crate::model::Avatar;

pub const MESHOPT: &str = "EXT_meshopt_compression";
pub const DRACO: &str = "KHR_draco_mesh_compression";

/// The resource name the decoded bytes are given in the rewritten file.
const DECODED_URI: &str = "kamen:decoded";
/// The resource name of a GLB's own binary chunk in the rewritten (JSON) file.
const GLB_URI: &str = "kamen:glb";
/// What a meshopt fallback buffer (declared, never stored) is replaced with.
const EMPTY_URI: &str = "kamen:empty";

fn broken(what: impl std::fmt::Display) -> LoadError {
    LoadError::Invalid(format!("compressed data: {what}"))
}

/// Writes a container.
pub fn write_container(items: Vec<Value>, blobs: &[&[u8]]) -> Vec<u8> {
    let json = json!({ "items": items }).to_string();
    let mut out = Vec::with_capacity(4 + json.len() + blobs.iter().map(|b| b.len()).sum::<usize>());
    out.extend((json.len() as u32).to_le_bytes());
    out.extend(json.as_bytes());
    for blob in blobs {
        out.extend(*blob);
    }
    out
}

/// Reads a container: its items and its bytes.
pub fn read_container(container: &[u8]) -> Result<(Vec<Value>, &[u8]), LoadError> {
    let length = container
        .get(..4)
        .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
        .ok_or_else(|| broken("the decoders' answer is empty"))?;
    let json = container
        .get(4..4 + length)
        .ok_or_else(|| broken("the decoders' answer is cut short"))?;
    let value: Value =
        serde_json::from_slice(json).map_err(|e| broken(format!("the decoders' answer: {e}")))?;
    let items = value["items"].as_array().cloned().unwrap_or_default();
    Ok((items, &container[4 + length..]))
}

/// The bytes an item names in a container's data.
fn blob<'a>(data: &'a [u8], item: &Value) -> Result<&'a [u8], LoadError> {
    let offset = item["offset"].as_u64().unwrap_or(u64::MAX) as usize;
    let length = item["length"].as_u64().unwrap_or(u64::MAX) as usize;
    offset
        .checked_add(length)
        .and_then(|end| data.get(offset..end))
        .ok_or_else(|| broken("an item's bytes lie outside the answer"))
}

/// A file's JSON and buffers (the GLB chunk or the named resources).
struct File {
    json: Value,
    glb_bin: Option<Vec<u8>>,
}

fn read_file(bytes: &[u8]) -> Result<File, LoadError> {
    if bytes.starts_with(b"glTF") {
        let glb = gltf::binary::Glb::from_slice(bytes)
            .map_err(|e| LoadError::Invalid(format!("not a valid GLB file: {e}")))?;
        let json = serde_json::from_slice(&glb.json)
            .map_err(|e| LoadError::Invalid(format!("the glTF JSON does not parse: {e}")))?;
        Ok(File {
            json,
            glb_bin: glb.bin.map(|b| b.into_owned()),
        })
    } else {
        let json = serde_json::from_slice(bytes)
            .map_err(|e| LoadError::Invalid(format!("the glTF JSON does not parse: {e}")))?;
        Ok(File {
            json,
            glb_bin: None,
        })
    }
}

impl File {
    /// Buffer `index`'s bytes.
    fn buffer(
        &self,
        index: usize,
        resources: &HashMap<String, Vec<u8>>,
    ) -> Result<Vec<u8>, LoadError> {
        let buffer = &self.json["buffers"][index];
        match buffer["uri"].as_str() {
            Some(uri) => resolve_uri(uri, resources, &format!("buffer {index}")),
            None if index == 0 => self
                .glb_bin
                .clone()
                .ok_or_else(|| LoadError::Invalid("buffer refers to a missing GLB chunk".into())),
            None => Err(broken(format!("buffer {index} has no data"))),
        }
    }

    fn uses(&self, extension: &str) -> bool {
        ["extensionsUsed", "extensionsRequired"].iter().any(|key| {
            self.json[key]
                .as_array()
                .is_some_and(|a| a.iter().any(|e| e == extension))
        })
    }
}

fn number(value: &Value, what: &str) -> Result<usize, LoadError> {
    value
        .as_u64()
        .map(|v| v as usize)
        .ok_or_else(|| broken(format!("{what} is missing")))
}

/// Components of an accessor type.
fn components(kind: &str) -> Option<usize> {
    Some(match kind {
        "SCALAR" => 1,
        "VEC2" => 2,
        "VEC3" => 3,
        "VEC4" => 4,
        "MAT2" => 4,
        "MAT3" => 9,
        "MAT4" => 16,
        _ => return None,
    })
}

fn component_size(component_type: u64) -> Option<usize> {
    Some(match component_type {
        5120 | 5121 => 1,
        5122 | 5123 => 2,
        5125 | 5126 => 4,
        _ => return None,
    })
}

/// What the decoders must decode for this file, as a container; `None` when nothing in it is
/// compressed. Fails before any decoding when the decoded data would exceed the file's budget.
pub fn decode_requests(
    bytes: &[u8],
    resources: &HashMap<String, Vec<u8>>,
    options: &LoadOptions,
) -> Result<Option<Vec<u8>>, LoadError> {
    let file = read_file(bytes)?;
    if !file.uses(MESHOPT) && !file.uses(DRACO) {
        return Ok(None);
    }
    let mut buffers: HashMap<usize, Vec<u8>> = HashMap::new();
    let mut items = Vec::new();
    let mut sources: Vec<Vec<u8>> = Vec::new();
    let mut offset = 0;
    let mut decoded_total: u64 = 0;
    let mut add = |item: Value,
                   source: Vec<u8>,
                   decoded: u64,
                   items: &mut Vec<Value>|
     -> Result<(), LoadError> {
        decoded_total = decoded_total.saturating_add(decoded);
        if decoded_total > options.budget_bytes {
            return Err(LoadError::TooBig(format!(
                "its compressed data decodes to more than its memory budget of {} MiB",
                options.budget_bytes >> 20
            )));
        }
        let mut item = item;
        item["offset"] = json!(offset);
        item["length"] = json!(source.len());
        offset += source.len();
        items.push(item);
        sources.push(source);
        Ok(())
    };
    let mut source_of =
        |buffer: usize, at: usize, length: usize, what: &str| -> Result<Vec<u8>, LoadError> {
            let data = match buffers.entry(buffer) {
                std::collections::hash_map::Entry::Occupied(e) => e.into_mut(),
                std::collections::hash_map::Entry::Vacant(e) => {
                    e.insert(file.buffer(buffer, resources)?)
                }
            };
            at.checked_add(length)
                .and_then(|end| data.get(at..end))
                .map(<[u8]>::to_vec)
                .ok_or_else(|| broken(format!("{what} lies outside buffer {buffer}")))
        };
    for (v, view) in file.json["bufferViews"]
        .as_array()
        .into_iter()
        .flatten()
        .enumerate()
    {
        let Some(ext) = view["extensions"].get(MESHOPT) else {
            continue;
        };
        let what = format!("buffer view {v}'s {MESHOPT} data");
        let count = number(&ext["count"], &format!("{what}: count"))?;
        let stride = number(&ext["byteStride"], &format!("{what}: byteStride"))?;
        let mode = ext["mode"].as_str().unwrap_or("");
        if !["ATTRIBUTES", "TRIANGLES", "INDICES"].contains(&mode) {
            return Err(broken(format!("{what} has an unknown mode {mode:?}")));
        }
        let filter = ext["filter"].as_str().unwrap_or("NONE");
        if !["NONE", "OCTAHEDRAL", "QUATERNION", "EXPONENTIAL", "COLOR"].contains(&filter) {
            return Err(broken(format!("{what} has an unknown filter {filter:?}")));
        }
        let source = source_of(
            number(&ext["buffer"], &format!("{what}: buffer"))?,
            ext["byteOffset"].as_u64().unwrap_or(0) as usize,
            number(&ext["byteLength"], &format!("{what}: byteLength"))?,
            &what,
        )?;
        let decoded = (count as u64).saturating_mul(stride as u64);
        add(
            json!({"kind": "meshopt", "view": v, "count": count, "stride": stride, "mode": mode, "filter": filter}),
            source,
            decoded,
            &mut items,
        )?;
    }
    let accessors = file.json["accessors"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    for (m, mesh) in file.json["meshes"]
        .as_array()
        .into_iter()
        .flatten()
        .enumerate()
    {
        for (p, primitive) in mesh["primitives"]
            .as_array()
            .into_iter()
            .flatten()
            .enumerate()
        {
            let Some(ext) = primitive["extensions"].get(DRACO) else {
                continue;
            };
            let what = format!("mesh {m} primitive {p}'s {DRACO} data");
            let view_index = number(&ext["bufferView"], &format!("{what}: bufferView"))?;
            let view = &file.json["bufferViews"][view_index];
            let source = source_of(
                number(&view["buffer"], &format!("{what}: buffer"))?,
                view["byteOffset"].as_u64().unwrap_or(0) as usize,
                number(&view["byteLength"], &format!("{what}: byteLength"))?,
                &what,
            )?;
            let mut attributes = serde_json::Map::new();
            let mut decoded: u64 = 0;
            for (semantic, id) in ext["attributes"].as_object().into_iter().flatten() {
                let accessor = primitive["attributes"][semantic]
                    .as_u64()
                    .and_then(|a| accessors.get(a as usize))
                    .ok_or_else(|| broken(format!("{what}: {semantic} has no accessor")))?;
                let count = number(&accessor["count"], &format!("{what}: {semantic} count"))?;
                let n = accessor["type"].as_str().and_then(components);
                let component_type = accessor["componentType"].as_u64().unwrap_or(0);
                let (Some(n), Some(size)) = (n, component_size(component_type)) else {
                    return Err(broken(format!("{what}: {semantic} has an unknown type")));
                };
                decoded = decoded.saturating_add((count * n * size) as u64);
                attributes.insert(
                    semantic.clone(),
                    json!({"id": id, "count": count, "components": n, "componentType": component_type,
                           "normalized": accessor["normalized"].as_bool().unwrap_or(false)}),
                );
            }
            let indices = match primitive["indices"].as_u64() {
                Some(a) => {
                    let count = accessors
                        .get(a as usize)
                        .and_then(|a| a["count"].as_u64())
                        .ok_or_else(|| broken(format!("{what}: its indices have no accessor")))?;
                    decoded = decoded.saturating_add(count.saturating_mul(4));
                    json!(count)
                }
                None => Value::Null,
            };
            add(
                json!({"kind": "draco", "mesh": m, "primitive": p, "indices": indices, "attributes": attributes}),
                source,
                decoded,
                &mut items,
            )?;
        }
    }
    let blobs: Vec<&[u8]> = sources.iter().map(Vec::as_slice).collect();
    Ok(Some(write_container(items, &blobs)))
}

impl Avatar {
    /// Loads a compressed file with the decoders' answer to its [`decode_requests`].
    pub fn load_decoded(
        bytes: &[u8],
        resources: &HashMap<String, Vec<u8>>,
        decoded: &[u8],
        options: &LoadOptions,
    ) -> Result<Avatar, LoadError> {
        let (json, resources) = rewrite(bytes, resources, decoded)?;
        Avatar::load_with(&json, &resources, options)
    }
}

/// External files by the URI a glTF names them with.
type Resources = HashMap<String, Vec<u8>>;

/// The file as plain glTF JSON reading the decoded bytes, and the resources that JSON names.
fn rewrite(
    bytes: &[u8],
    resources: &HashMap<String, Vec<u8>>,
    decoded: &[u8],
) -> Result<(Vec<u8>, Resources), LoadError> {
    let File { mut json, glb_bin } = read_file(bytes)?;
    let (items, data) = read_container(decoded)?;
    let mut resources = resources.clone();
    if let Some(bin) = glb_bin {
        if let Some(first) = json["buffers"].get_mut(0)
            && first.get("uri").is_none()
        {
            first["uri"] = json!(GLB_URI);
        }
        resources.insert(GLB_URI.into(), bin);
    }
    let buffers = json["buffers"].as_array().map_or(0, Vec::len);
    let mut out: Vec<u8> = Vec::new();
    let mut new_views: Vec<Value> = Vec::new();
    let view_count = json["bufferViews"].as_array().map_or(0, Vec::len);
    // Appends decoded bytes to the new buffer (4-byte aligned); returns their offset.
    let mut append = |bytes: &[u8]| {
        while !out.len().is_multiple_of(4) {
            out.push(0);
        }
        let at = out.len();
        out.extend(bytes);
        at
    };
    let mut meshopt_seen = vec![false; view_count];
    let mut draco_done = 0;
    for item in &items {
        match item["kind"].as_str() {
            Some("meshopt") => {
                let bytes = blob(data, item)?;
                let v = number(&item["view"], "a decoded view's index")?;
                let view = json["bufferViews"]
                    .get_mut(v)
                    .filter(|view| view["extensions"].get(MESHOPT).is_some())
                    .ok_or_else(|| {
                        broken(format!(
                            "the decoders answered for buffer view {v}, which is not compressed"
                        ))
                    })?;
                let ext = view["extensions"][MESHOPT].clone();
                let expected =
                    ext["count"].as_u64().unwrap_or(0) * ext["byteStride"].as_u64().unwrap_or(0);
                if bytes.len() as u64 != expected {
                    return Err(broken(format!(
                        "buffer view {v} decoded to {} bytes, {expected} expected",
                        bytes.len()
                    )));
                }
                let at = append(bytes);
                view["buffer"] = json!(buffers);
                view["byteOffset"] = json!(at);
                view["byteLength"] = json!(bytes.len());
                if ext["mode"] == "ATTRIBUTES" {
                    view["byteStride"] = ext["byteStride"].clone();
                }
                remove_extension(view, MESHOPT);
                meshopt_seen[v] = true;
            }
            Some("draco") => {
                let m = number(&item["mesh"], "a decoded primitive's mesh")?;
                let p = number(&item["primitive"], "a decoded primitive's index")?;
                let primitive = json["meshes"][m]["primitives"]
                    .get(p)
                    .filter(|primitive| primitive["extensions"].get(DRACO).is_some())
                    .cloned()
                    .ok_or_else(|| broken(format!("the decoders answered for mesh {m} primitive {p}, which is not compressed")))?;
                let mut targets: Vec<(usize, &[u8], usize)> = Vec::new();
                if let Some(indices) = primitive["indices"].as_u64() {
                    let decoded = item["indices"]
                        .as_object()
                        .map(|i| blob(data, &Value::Object(i.clone())))
                        .transpose()?
                        .ok_or_else(|| {
                            broken(format!("mesh {m} primitive {p}: no decoded indices"))
                        })?;
                    targets.push((indices as usize, decoded, 5125));
                }
                for semantic in primitive["extensions"][DRACO]["attributes"]
                    .as_object()
                    .into_iter()
                    .flatten()
                    .map(|(s, _)| s)
                {
                    let accessor = primitive["attributes"][semantic]
                        .as_u64()
                        .unwrap_or(u64::MAX) as usize;
                    let decoded = item["attributes"][semantic]
                        .as_object()
                        .map(|a| blob(data, &Value::Object(a.clone())))
                        .transpose()?
                        .ok_or_else(|| {
                            broken(format!("mesh {m} primitive {p}: no decoded {semantic}"))
                        })?;
                    targets.push((accessor, decoded, 0));
                }
                for (accessor, decoded, component_type) in targets {
                    let a = json["accessors"].get_mut(accessor).ok_or_else(|| {
                        broken(format!("mesh {m} primitive {p} names a missing accessor"))
                    })?;
                    let count = a["count"].as_u64().unwrap_or(0) as usize;
                    if component_type != 0 {
                        a["componentType"] = json!(component_type);
                    }
                    let n = a["type"].as_str().and_then(components).unwrap_or(0);
                    let size = a["componentType"]
                        .as_u64()
                        .and_then(component_size)
                        .unwrap_or(0);
                    if decoded.len() != count * n * size {
                        return Err(broken(format!(
                            "mesh {m} primitive {p}: accessor {accessor} decoded to {} bytes, {} expected",
                            decoded.len(),
                            count * n * size
                        )));
                    }
                    let at = append(decoded);
                    new_views.push(
                        json!({"buffer": buffers, "byteOffset": at, "byteLength": decoded.len()}),
                    );
                    a["bufferView"] = json!(view_count + new_views.len() - 1);
                    a["byteOffset"] = json!(0);
                    if let Some(o) = a.as_object_mut() {
                        o.remove("sparse");
                    }
                }
                let primitive = &mut json["meshes"][m]["primitives"][p];
                remove_extension(primitive, DRACO);
                draco_done += 1;
            }
            _ => return Err(broken("the decoders' answer has an item of unknown kind")),
        }
    }
    // Everything compressed must have been answered.
    for (v, view) in json["bufferViews"]
        .as_array()
        .into_iter()
        .flatten()
        .enumerate()
    {
        if view["extensions"].get(MESHOPT).is_some()
            && !meshopt_seen.get(v).copied().unwrap_or(false)
        {
            return Err(broken(format!("buffer view {v} was not decoded")));
        }
    }
    let draco_total = json["meshes"]
        .as_array()
        .into_iter()
        .flatten()
        .flat_map(|m| m["primitives"].as_array().into_iter().flatten())
        .filter(|p| p["extensions"].get(DRACO).is_some())
        .count();
    if draco_total > 0 {
        return Err(broken(format!(
            "{draco_total} Draco primitive(s) were not decoded ({draco_done} were)"
        )));
    }
    if let Some(views) = json["bufferViews"].as_array_mut() {
        views.extend(new_views);
    }
    // meshopt's fallback buffers hold nothing now read.
    for buffer in json["buffers"].as_array_mut().into_iter().flatten() {
        if buffer["extensions"][MESHOPT]["fallback"] == true {
            *buffer = json!({"byteLength": 1, "uri": EMPTY_URI});
        }
    }
    resources.insert(EMPTY_URI.into(), vec![0]);
    let length = out.len().max(1);
    out.resize(length, 0);
    if let Some(list) = json["buffers"].as_array_mut() {
        list.push(json!({"byteLength": length, "uri": DECODED_URI}));
    } else {
        json["buffers"] = json!([{"byteLength": length, "uri": DECODED_URI}]);
    }
    resources.insert(DECODED_URI.into(), out);
    for key in ["extensionsUsed", "extensionsRequired"] {
        if let Some(list) = json[key].as_array_mut() {
            list.retain(|e| e != MESHOPT && e != DRACO);
        }
    }
    Ok((json.to_string().into_bytes(), resources))
}

fn remove_extension(value: &mut Value, name: &str) {
    if let Some(extensions) = value.get_mut("extensions").and_then(Value::as_object_mut) {
        extensions.remove(name);
        if extensions.is_empty() {
            value.as_object_mut().map(|o| o.remove("extensions"));
        }
    }
}
