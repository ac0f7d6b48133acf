// A low-poly, many-material head like the thesis's own avatars (its oldman.gltf): 14 small
// skinned meshes, each with its own material and a small texture, on a Neck/Head/Jaw/eye
// skeleton. Built in code with gltf-transform for the animator benchmark and tests.

import { Document, NodeIO } from '@gltf-transform/core';

import { png } from './lib.mjs';

/** A PNG of `size`×`size` RGBA pixels from `pixel(x, y) → [r, g, b, a]`. */
function pixels(size, pixel) {
  const rgba = new Uint8Array(size * size * 4);
  for (let y = 0; y < size; y += 1) {
    for (let x = 0; x < size; x += 1) rgba.set(pixel(x, y), (y * size + x) * 4);
  }
  return png(size, size, rgba);
}

/** An ellipsoid (`segments` around, `rings` top to bottom) centred at `c` with radii `r`. */
function ellipsoid(c, r, segments, rings, { half = false } = {}) {
  const positions = [];
  const normals = [];
  const uvs = [];
  const indices = [];
  const last = half ? Math.ceil(rings / 2) : rings;
  for (let i = 0; i <= last; i += 1) {
    const theta = (i / rings) * Math.PI;
    for (let j = 0; j <= segments; j += 1) {
      const phi = (j / segments) * 2 * Math.PI;
      const n = [Math.sin(theta) * Math.sin(phi), Math.cos(theta), Math.sin(theta) * Math.cos(phi)];
      positions.push(c[0] + r[0] * n[0], c[1] + r[1] * n[1], c[2] + r[2] * n[2]);
      const len = Math.hypot(n[0] / r[0], n[1] / r[1], n[2] / r[2]) || 1;
      normals.push(n[0] / r[0] / len, n[1] / r[1] / len, n[2] / r[2] / len);
      uvs.push(j / segments, i / rings);
    }
  }
  for (let i = 0; i < last; i += 1) {
    for (let j = 0; j < segments; j += 1) {
      const a = i * (segments + 1) + j;
      const b = a + segments + 1;
      indices.push(a, b, a + 1, a + 1, b, b + 1);
    }
  }
  return { positions, normals, uvs, indices };
}

// [name, joint, centre, radii, segments, rings, half, colour]
const PARTS = [
  ['skull', 'Head', [0, 1.62, 0], [0.09, 0.11, 0.1], 16, 12, false, [226, 180, 150]],
  ['hair', 'Head', [0, 1.66, -0.005], [0.095, 0.1, 0.105], 16, 12, true, [120, 110, 100]],
  ['hat', 'Head', [0, 1.73, 0], [0.11, 0.035, 0.11], 16, 6, false, [60, 60, 70]],
  ['nose', 'Head', [0, 1.61, 0.1], [0.018, 0.03, 0.025], 8, 6, false, [215, 160, 130]],
  ['ear_l', 'Head', [0.092, 1.62, 0], [0.012, 0.03, 0.02], 8, 6, false, [220, 170, 140]],
  ['ear_r', 'Head', [-0.092, 1.62, 0], [0.012, 0.03, 0.02], 8, 6, false, [220, 170, 140]],
  ['brow_l', 'Head', [0.035, 1.665, 0.088], [0.025, 0.006, 0.01], 8, 4, false, [90, 80, 70]],
  ['brow_r', 'Head', [-0.035, 1.665, 0.088], [0.025, 0.006, 0.01], 8, 4, false, [90, 80, 70]],
  ['eye_l', 'LeftEye', [0.034, 1.635, 0.075], [0.016, 0.016, 0.016], 10, 8, false, [245, 245, 240]],
  ['eye_r', 'RightEye', [-0.034, 1.635, 0.075], [0.016, 0.016, 0.016], 10, 8, false, [245, 245, 240]],
  ['pupil_l', 'LeftEye', [0.034, 1.635, 0.09], [0.006, 0.006, 0.003], 8, 4, false, [30, 30, 40]],
  ['pupil_r', 'RightEye', [-0.034, 1.635, 0.09], [0.006, 0.006, 0.003], 8, 4, false, [30, 30, 40]],
  ['jaw', 'Jaw', [0, 1.545, 0.035], [0.07, 0.035, 0.06], 12, 8, false, [220, 175, 145]],
  ['beard', 'Jaw', [0, 1.53, 0.055], [0.065, 0.04, 0.04], 12, 8, false, [200, 200, 195]],
];

// Joint name → [parent, rest translation from the parent].
const JOINTS = {
  Neck: [null, [0, 1.45, 0]],
  Head: ['Neck', [0, 0.12, 0]],
  Jaw: ['Head', [0, -0.03, 0.02]],
  LeftEye: ['Head', [0.034, 0.065, 0.075]],
  RightEye: ['Head', [-0.034, 0.065, 0.075]],
};

/** The avatar as GLB bytes. */
export async function lowPolyAvatar() {
  const doc = new Document();
  const buffer = doc.createBuffer();
  const scene = doc.createScene('Scene');
  const nodes = {};
  const world = {};
  for (const [name, [parent, t]] of Object.entries(JOINTS)) {
    nodes[name] = doc.createNode(name).setTranslation(t);
    world[name] = parent ? world[parent].map((v, i) => v + t[i]) : t;
    if (parent) nodes[parent].addChild(nodes[name]); else scene.addChild(nodes[name]);
  }
  const jointNames = Object.keys(JOINTS);
  const skin = doc.createSkin('Skin');
  const ibm = [];
  for (const name of jointNames) {
    skin.addJoint(nodes[name]);
    const [x, y, z] = world[name];
    ibm.push(1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, -x, -y, -z, 1);
  }
  skin.setInverseBindMatrices(doc.createAccessor().setType('MAT4').setArray(new Float32Array(ibm)).setBuffer(buffer));
  for (const [i, [name, joint, c, r, segments, rings, half, colour]] of PARTS.entries()) {
    const g = ellipsoid(c, r, segments, rings, { half });
    const count = g.positions.length / 3;
    const accessor = (type, array) => doc.createAccessor().setType(type).setArray(array).setBuffer(buffer);
    const joints = new Uint8Array(count * 4);
    const weights = new Float32Array(count * 4);
    for (let v = 0; v < count; v += 1) {
      joints[v * 4] = jointNames.indexOf(joint);
      weights[v * 4] = 1;
    }
    const texture = doc.createTexture(`${name}.png`).setMimeType('image/png').setImage(pixels(64, (x, y) => {
      const stripe = ((x >> 3) + (y >> 3) + i) % 2 ? 1 : 0.85;
      return [colour[0] * stripe, colour[1] * stripe, colour[2] * stripe, 255].map(Math.round);
    }));
    const material = doc.createMaterial(name).setBaseColorTexture(texture).setRoughnessFactor(0.7).setMetallicFactor(0);
    const primitive = doc.createPrimitive()
      .setAttribute('POSITION', accessor('VEC3', new Float32Array(g.positions)))
      .setAttribute('NORMAL', accessor('VEC3', new Float32Array(g.normals)))
      .setAttribute('TEXCOORD_0', accessor('VEC2', new Float32Array(g.uvs)))
      .setAttribute('JOINTS_0', accessor('VEC4', joints))
      .setAttribute('WEIGHTS_0', accessor('VEC4', weights))
      .setIndices(accessor('SCALAR', new Uint16Array(g.indices)))
      .setMaterial(material);
    const mesh = doc.createMesh(name).addPrimitive(primitive);
    scene.addChild(doc.createNode(`${name}_mesh`).setMesh(mesh).setSkin(skin));
  }
  return new NodeIO().writeBinary(doc);
}
