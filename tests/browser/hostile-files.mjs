// Hostile avatar files for the hardening tests, built in code: a deep node chain, primitives
// sharing a sparse accessor with no data of its own, images whose headers declare huge sizes.

import { pngOf } from './lib.mjs';

/** A GLB of `json` and the binary chunk `bin`. */
export function glb(json, bin = Buffer.alloc(0)) {
  const pad = (b, fill) => Buffer.concat([b, Buffer.alloc((4 - (b.length % 4)) % 4, fill)]);
  const text = pad(Buffer.from(JSON.stringify(json)), 0x20);
  const data = pad(bin, 0);
  const chunk = (body, type) => {
    const head = Buffer.alloc(8);
    head.writeUInt32LE(body.length, 0);
    head.write(type, 4, 'latin1');
    return Buffer.concat([head, body]);
  };
  const chunks = [chunk(text, 'JSON'), ...(data.length ? [chunk(data, 'BIN\0')] : [])];
  const total = 12 + chunks.reduce((n, c) => n + c.length, 0);
  const header = Buffer.alloc(12);
  header.write('glTF', 0, 'latin1');
  header.writeUInt32LE(2, 4);
  header.writeUInt32LE(total, 8);
  return Buffer.concat([header, ...chunks]);
}

const f32 = (values) => Buffer.from(new Float32Array(values).buffer);

/** A chain of `depth` nodes, the deepest named Head, and a triangle skinned to the last two. */
export function chain(depth) {
  const nodes = Array.from({ length: depth }, (_, i) => ({
    name: i === depth - 1 ? 'Head' : `bone${i}`,
    translation: [0, 0.001, 0],
    ...(i + 1 < depth ? { children: [i + 1] } : {}),
  }));
  nodes.push({ name: 'Body', mesh: 0, skin: 0 });
  const identity = [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1];
  const bin = Buffer.concat([
    f32([0, 0, 0, 0.1, 0, 0, 0, 0.1, 0]),
    Buffer.from([0, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0]),
    f32([1, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0]),
    f32([...identity, ...identity]),
  ]);
  return glb({
    asset: { version: '2.0' },
    scene: 0,
    scenes: [{ nodes: [0, depth] }],
    nodes,
    materials: [{ pbrMetallicRoughness: { baseColorFactor: [0.9, 0.5, 0.3, 1] }, doubleSided: true }],
    buffers: [{ byteLength: bin.length }],
    bufferViews: [
      { buffer: 0, byteOffset: 0, byteLength: 36 },
      { buffer: 0, byteOffset: 36, byteLength: 12 },
      { buffer: 0, byteOffset: 48, byteLength: 48 },
      { buffer: 0, byteOffset: 96, byteLength: 128 },
    ],
    accessors: [
      { bufferView: 0, componentType: 5126, count: 3, type: 'VEC3', min: [0, 0, 0], max: [0.1, 0.1, 0] },
      { bufferView: 1, componentType: 5121, count: 3, type: 'VEC4' },
      { bufferView: 2, componentType: 5126, count: 3, type: 'VEC4' },
      { bufferView: 3, componentType: 5126, count: 2, type: 'MAT4' },
    ],
    meshes: [{ primitives: [{ attributes: { POSITION: 0, JOINTS_0: 1, WEIGHTS_0: 2 }, material: 0 }] }],
    skins: [{ joints: [depth - 2, depth - 1], inverseBindMatrices: 3 }],
  }, bin);
}

/** `primitives` primitives sharing one VEC3 accessor of `count` values with no data of its own. */
export function sharedSparse(primitives, count) {
  const index = Buffer.alloc(4);
  const bin = Buffer.concat([f32([0, 1, 0]), index]);
  return glb({
    asset: { version: '2.0' },
    nodes: [{ mesh: 0 }],
    buffers: [{ byteLength: bin.length }],
    bufferViews: [{ buffer: 0, byteOffset: 0, byteLength: 12 }, { buffer: 0, byteOffset: 12, byteLength: 4 }],
    accessors: [{
      componentType: 5126, count, type: 'VEC3', min: [0, 0, 0], max: [0, 1, 0],
      sparse: { count: 1, indices: { bufferView: 1, componentType: 5125 }, values: { bufferView: 0 } },
    }],
    meshes: [{ primitives: Array.from({ length: primitives }, () => ({ attributes: { POSITION: 0 } })) }],
  }, bin);
}

/** A PNG declaring `size`×`size` RGBA pixels, with an empty compressed stream. */
function pngBomb(size) {
  return pngOf(size, size, Buffer.from('789c030000000001', 'hex'));
}

export function imageBombs(count, size) {
  const png = pngBomb(size);
  const bin = Buffer.concat(Array.from({ length: count }, () => png));
  const range = Array.from({ length: count }, (_, i) => i);
  return glb({
    asset: { version: '2.0' },
    buffers: [{ byteLength: bin.length }],
    bufferViews: range.map((i) => ({ buffer: 0, byteOffset: i * png.length, byteLength: png.length })),
    images: range.map((i) => ({ bufferView: i, mimeType: 'image/png' })),
    textures: range.map((i) => ({ source: i })),
    materials: range.map((i) => ({ pbrMetallicRoughness: { baseColorTexture: { index: i } } })),
  }, bin);
}

