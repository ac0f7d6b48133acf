// Decodes compressed glTF data with the official decoders — meshoptimizer's for
// EXT_meshopt_compression, Draco's (draco3dgltf) for KHR_draco_mesh_compression — for
// kamen-avatar: it takes the container of requests kamen-avatar's `decode_requests` writes and
// answers with a container of decoded bytes (the format is described in
// crates/avatar/src/compressed.rs). The same module runs in the page's loader worker and, in
// the tests, in Node; the caller hands it the decoders, loaded the way its environment loads
// them.
//
//   const answer = await decodeCompressed(requests, { meshopt: MeshoptDecoder, draco: () => createDracoModule() });

const utf8 = new TextDecoder();
const encoder = new TextEncoder();

function readContainer(bytes) {
  const view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  const length = view.getUint32(0, true);
  const { items } = JSON.parse(utf8.decode(bytes.subarray(4, 4 + length)));
  const data = bytes.subarray(4 + length);
  return { items, blob: (item) => data.subarray(item.offset, item.offset + item.length) };
}

function writeContainer(items, blobs) {
  let offset = 0;
  const placed = items.map((item) => item);
  const json = encoder.encode(JSON.stringify({ items: placed }));
  const total = blobs.reduce((n, b) => n + b.byteLength, 0);
  const out = new Uint8Array(4 + json.byteLength + total);
  new DataView(out.buffer).setUint32(0, json.byteLength, true);
  out.set(json, 4);
  offset = 4 + json.byteLength;
  for (const b of blobs) {
    out.set(b, offset);
    offset += b.byteLength;
  }
  return out;
}

const TYPED = {
  5120: Int8Array, 5121: Uint8Array, 5122: Int16Array, 5123: Uint16Array, 5125: Uint32Array, 5126: Float32Array,
};

function dracoDataType(draco, componentType) {
  return {
    5120: draco.DT_INT8, 5121: draco.DT_UINT8, 5122: draco.DT_INT16, 5123: draco.DT_UINT16,
    5125: draco.DT_UINT32, 5126: draco.DT_FLOAT32,
  }[componentType];
}

/** One Draco primitive: its indices (Uint32) and the requested attributes in their accessors' types. */
function decodeDraco(draco, item, source) {
  const decoder = new draco.Decoder();
  const mesh = new draco.Mesh();
  try {
    if (decoder.GetEncodedGeometryType(source) !== draco.TRIANGULAR_MESH) {
      throw new Error('not a triangle mesh');
    }
    const status = decoder.DecodeArrayToMesh(source, source.byteLength, mesh);
    if (!status.ok() || mesh.ptr === 0) throw new Error(status.error_msg());
    const points = mesh.num_points();
    const read = (length, fill, Typed) => {
      const bytes = length * Typed.BYTES_PER_ELEMENT;
      const ptr = draco._malloc(bytes);
      try {
        fill(bytes, ptr);
        return new Uint8Array(draco.HEAPU8.buffer, ptr, bytes).slice();
      } finally {
        draco._free(ptr);
      }
    };
    const answer = { kind: 'draco', mesh: item.mesh, primitive: item.primitive, indices: null, attributes: {} };
    const blobs = [];
    if (item.indices !== null) {
      const count = mesh.num_faces() * 3;
      if (count !== item.indices) throw new Error(`${count} indices, the file says ${item.indices}`);
      blobs.push(['indices', read(count, (bytes, ptr) => decoder.GetTrianglesUInt32Array(mesh, bytes, ptr), Uint32Array)]);
    }
    for (const [semantic, a] of Object.entries(item.attributes)) {
      const attribute = decoder.GetAttributeByUniqueId(mesh, a.id);
      if (!attribute || attribute.ptr === 0) throw new Error(`no attribute ${a.id} (${semantic})`);
      if (attribute.num_components() !== a.components || points !== a.count) {
        throw new Error(`${semantic}: ${points} × ${attribute.num_components()} values, the file says ${a.count} × ${a.components}`);
      }
      const Typed = TYPED[a.componentType];
      const type = dracoDataType(draco, a.componentType);
      blobs.push([semantic, read(points * a.components,
        (bytes, ptr) => decoder.GetAttributeDataArrayForAllPoints(mesh, attribute, type, bytes, ptr), Typed)]);
    }
    return { answer, blobs };
  } finally {
    draco.destroy(mesh);
    draco.destroy(decoder);
  }
}

/**
 * Decodes every request of `requests` (a Uint8Array container); returns the answer container.
 * `decoders.meshopt` is meshoptimizer's MeshoptDecoder; `decoders.draco()` resolves to an
 * initialised Draco decoder module (loaded only when a file needs it). Throws an Error naming
 * what could not be decoded.
 */
export async function decodeCompressed(requests, decoders) {
  const { items, blob } = readContainer(requests);
  const answers = [];
  const blobs = [];
  let offset = 0;
  const place = (bytes) => {
    const at = offset;
    offset += bytes.byteLength;
    blobs.push(bytes);
    return { offset: at, length: bytes.byteLength };
  };
  let draco = null;
  for (const item of items) {
    const source = blob(item);
    if (item.kind === 'meshopt') {
      await decoders.meshopt.ready;
      const target = new Uint8Array(item.count * item.stride);
      try {
        decoders.meshopt.decodeGltfBuffer(target, item.count, item.stride, source, item.mode, item.filter);
      } catch (e) {
        throw new Error(`cannot decode buffer view ${item.view}'s EXT_meshopt_compression data (${e.message})`);
      }
      answers.push({ kind: 'meshopt', view: item.view, ...place(target) });
    } else if (item.kind === 'draco') {
      draco ??= await decoders.draco();
      let decoded;
      try {
        decoded = decodeDraco(draco, item, source);
      } catch (e) {
        throw new Error(`cannot decode mesh ${item.mesh} primitive ${item.primitive}'s KHR_draco_mesh_compression data (${e.message ?? e})`);
      }
      const { answer } = decoded;
      for (const [name, bytes] of decoded.blobs) {
        if (name === 'indices') answer.indices = place(bytes);
        else answer.attributes[name] = place(bytes);
      }
      answers.push(answer);
    } else {
      throw new Error(`unknown compressed data kind ${item.kind}`);
    }
  }
  return writeContainer(answers, blobs);
}
