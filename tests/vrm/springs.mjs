// three-vrm's spring bones as the reference for kamen-avatar's: loads a glTF/VRM with
// @pixiv/three-vrm's VRMSpringBoneLoaderPlugin (headless, in Node), drives one node through the
// given local rotations at a fixed step and writes every node's world position after each step
// (and the virtual tail of VRM 0.x chain ends), for kamen-avatar's tests to compare with.
//
//   node tests/vrm/springs.mjs MODEL MOTION.json OUT.json
//
// MOTION.json: { "dt": seconds, "node": index, "rotations": [[x, y, z, w], ...],
//                "facing_y": radians the scene is turned by (π for VRM 0.x, as kamen faces it) }
// OUT.json:    { "steps": [ { "nodes": [[x, y, z], ...], "tails": { "<node>": [x, y, z] } } ] }
import { readFileSync, writeFileSync } from 'node:fs';

import * as THREE from 'three';
import { VRMSpringBoneLoaderPlugin } from '@pixiv/three-vrm';

import { loadGltf } from './node-gltf.mjs';

const [model, motionFile, out] = process.argv.slice(2);
if (!out) {
  console.error('usage: node tests/vrm/springs.mjs MODEL MOTION.json OUT.json');
  process.exit(2);
}
const motion = JSON.parse(readFileSync(motionFile, 'utf8'));
const gltf = await loadGltf(model, [(parser) => new VRMSpringBoneLoaderPlugin(parser)]);
const manager = gltf.userData.vrmSpringBoneManager;
if (!manager) throw new Error(`${model}: three-vrm found no spring bones`);
const nodes = await gltf.parser.getDependencies('node');
const scene = gltf.scene;
scene.rotation.y = motion.facing_y ?? 0;
scene.updateMatrixWorld(true);
// The tails start where the rest pose (turned as kamen turns it) puts them.
manager.reset();

const driven = nodes[motion.node];
const position = (object) => new THREE.Vector3().setFromMatrixPosition(object.matrixWorld).toArray();
const steps = [];
for (const [x, y, z, w] of motion.rotations) {
  driven.quaternion.set(x, y, z, w);
  manager.update(motion.dt);
  scene.updateMatrixWorld(true);
  const tails = {};
  for (const joint of manager.joints) {
    if (joint.child) continue;
    const index = gltf.parser.associations.get(joint.bone).nodes;
    tails[index] = joint.bone.localToWorld(joint.initialLocalChildPosition.clone()).toArray();
  }
  steps.push({ nodes: nodes.map(position), tails });
}
writeFileSync(out, JSON.stringify({ joints: manager.joints.size, steps }));
