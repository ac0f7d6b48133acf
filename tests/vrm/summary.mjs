// Loads a VRM with @pixiv/three-vrm (headless, in Node) and prints what three-vrm made of it, as
// one JSON line: humanoid bones, expressions, lookAt, spring joints and colliders, MToon
// materials and outlines, meta name. Exits 1 when three-vrm does not load it as a VRM.
//
//   node tests/vrm/summary.mjs MODEL.vrm
import { VRMLoaderPlugin } from '@pixiv/three-vrm';

import { loadGltf } from './node-gltf.mjs';

const gltf = await loadGltf(process.argv[2], [(parser) => new VRMLoaderPlugin(parser)]);
const vrm = gltf.userData.vrm;
if (!vrm) {
  console.error(`${process.argv[2]}: three-vrm does not load it as a VRM`);
  process.exit(1);
}
let mtoon = 0;
let outlines = 0;
vrm.scene.traverse((object) => {
  const materials = [object.material].flat().filter(Boolean);
  mtoon += materials.filter((m) => m.isMToonMaterial && !m.isOutline).length;
  outlines += materials.filter((m) => m.isOutline).length;
});
const expressions = vrm.expressionManager.expressions;
console.log(JSON.stringify({
  name: vrm.meta.name,
  metaVersion: vrm.meta.metaVersion,
  humanBones: Object.keys(vrm.humanoid.humanBones).length,
  presets: Object.keys(vrm.expressionManager.presetExpressionMap).length,
  custom: Object.keys(vrm.expressionManager.customExpressionMap),
  morphBinds: expressions.reduce((n, e) => n + e.binds.length, 0),
  lookAt: vrm.lookAt?.applier?.constructor?.type ?? null,
  springJoints: vrm.springBoneManager?.joints.size ?? 0,
  colliders: vrm.springBoneManager?.colliders.length ?? 0,
  mtoonPrimitives: mtoon,
  outlinedPrimitives: outlines,
}));
