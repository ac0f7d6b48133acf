// three-vrm's expressions and lookAt as the reference for kamen-avatar's: loads a VRM with
// @pixiv/three-vrm's VRMLoaderPlugin (headless, in Node), and for each case sets expression
// weights and the lookAt's yaw and pitch, updates, and writes what three-vrm applied: morph
// target influences per mesh and primitive, material colours and texture transforms, eye bones.
//
//   node tests/vrm/expressions.mjs MODEL CASES.json OUT.json
//
// CASES.json: [ { "weights": { "<expression>": w, ... }, "yaw": degrees, "pitch": degrees,
//                "rotations": { "<node>": [x, y, z, w] } } ]   (node rotations are optional)
import { readFileSync, writeFileSync } from 'node:fs';

import { VRMLoaderPlugin } from '@pixiv/three-vrm';

import { loadGltf } from './node-gltf.mjs';

const [model, casesFile, out] = process.argv.slice(2);
if (!out) {
  console.error('usage: node tests/vrm/expressions.mjs MODEL CASES.json OUT.json');
  process.exit(2);
}
const cases = JSON.parse(readFileSync(casesFile, 'utf8'));
const gltf = await loadGltf(model, [(parser) => new VRMLoaderPlugin(parser)]);
const vrm = gltf.userData.vrm;
if (!vrm) throw new Error(`${model}: three-vrm did not load it as a VRM`);
const associations = gltf.parser.associations;
const nodes = await gltf.parser.getDependencies('node');

const meshes = [];
const materials = new Map();
vrm.scene.traverse((object) => {
  const a = associations.get(object);
  if (object.isMesh && a && a.meshes !== undefined) meshes.push({ object, mesh: a.meshes, primitive: a.primitives ?? 0 });
  for (const m of [object.material].flat()) {
    const index = m && associations.get(m)?.materials;
    if (index !== undefined && !materials.has(index) && !m.isOutline) materials.set(index, m);
  }
});
const color = (c) => (c ? [c.r, c.g, c.b] : null);
const rest = nodes.map((n) => n.quaternion.clone());
const results = cases.map(({ weights, yaw, pitch, rotations = {} }) => {
  nodes.forEach((n, i) => n.quaternion.copy(rest[i]));
  for (const [node, [x, y, z, w]] of Object.entries(rotations)) nodes[node].quaternion.set(x, y, z, w);
  vrm.expressionManager.resetValues();
  for (const [name, w] of Object.entries(weights)) vrm.expressionManager.setValue(name, w);
  vrm.lookAt.autoUpdate = false;
  vrm.lookAt.yaw = yaw;
  vrm.lookAt.pitch = pitch;
  vrm.update(0);
  const eye = (bone) => vrm.humanoid.getRawBoneNode(bone)?.quaternion.toArray() ?? null;
  return {
    morphs: meshes.map(({ object, mesh, primitive }) => ({ mesh, primitive, influences: [...(object.morphTargetInfluences ?? [])] })),
    materials: [...materials].map(([index, m]) => ({
      index,
      color: [...color(m.color), m.opacity],
      emissive: color(m.emissive),
      shade: color(m.shadeColorFactor),
      matcap: color(m.matcapFactor),
      rim: color(m.parametricRimColorFactor),
      outline: color(m.outlineColorFactor),
      map: m.map ? { offset: m.map.offset.toArray(), repeat: m.map.repeat.toArray() } : null,
    })),
    eyes: { left: eye('leftEye'), right: eye('rightEye') },
    locals: nodes.map((n) => n.quaternion.toArray()),
  };
});
// Every material's MToon parameters as three-vrm set them up (VRM 0.x ones converted).
const renderOrders = new Map();
const outlined = new Set();
vrm.scene.traverse((object) => {
  const a = associations.get(object);
  if (!object.isMesh || !a) return;
  const [surface, ...others] = [object.material].flat();
  const index = associations.get(surface)?.materials;
  if (index === undefined) return;
  renderOrders.set(index, object.renderOrder);
  // The outline is a copy of the surface material drawn second (inverted hull).
  if (others.some((m) => m.isOutline)) outlined.add(index);
});
const mtoon = [...materials].filter(([, m]) => m.isMToonMaterial).map(([index, m]) => ({
  index,
  renderOrder: renderOrders.get(index),
  outline: outlined.has(index),
  transparent: m.transparent,
  depthWrite: m.depthWrite,
  alphaTest: m.alphaTest,
  side: m.side,
  normalScale: m.normalMap ? m.normalScale.x : null,
  textures: Object.fromEntries(['map', 'shadeMultiplyTexture', 'shadingShiftTexture', 'matcapTexture', 'rimMultiplyTexture',
    'normalMap', 'emissiveMap', 'outlineWidthMultiplyTexture', 'uvAnimationMaskTexture'].map((k) => [k, m[k] != null])),
  ...Object.fromEntries(['shadingShiftFactor', 'shadingShiftTextureScale', 'shadingToonyFactor', 'giEqualizationFactor',
    'rimLightingMixFactor', 'parametricRimFresnelPowerFactor', 'parametricRimLiftFactor', 'outlineWidthMode',
    'outlineWidthFactor', 'outlineLightingMixFactor', 'uvAnimationScrollXSpeedFactor', 'uvAnimationScrollYSpeedFactor',
    'uvAnimationRotationSpeedFactor'].map((k) => [k, m[k]])),
}));
writeFileSync(out, JSON.stringify({ cases: results, mtoon }));
