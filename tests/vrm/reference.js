// three-vrm (MToon, outlines, skinning, morph targets) drawing the frame kamen-animator drew:
// the same camera, viewport, lights, node rotations (springs and constraints included), morph
// weights, expression weights (for material binds) and placement, taken from kamen's
// `kamenPose()` snapshot. Nothing is simulated here.
import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { VRMLoaderPlugin } from '@pixiv/three-vrm';

const canvas = document.getElementById('reference');
const renderer = new THREE.WebGLRenderer({ canvas, antialias: false, alpha: true, preserveDrawingBuffer: true });
renderer.setClearColor(0x000000, 0);
renderer.setPixelRatio(1);
const scene = new THREE.Scene();
const camera = new THREE.PerspectiveCamera();
camera.matrixAutoUpdate = false;
let vrm = null;
let gltf = null;
let nodes = [];

window.reference = {
  async load(url) {
    const loader = new GLTFLoader();
    loader.register((parser) => new VRMLoaderPlugin(parser));
    gltf = await loader.loadAsync(url);
    vrm = gltf.userData.vrm;
    nodes = await gltf.parser.getDependencies('node');
    scene.add(vrm.scene);
    vrm.scene.matrixAutoUpdate = false;
    return { nodes: nodes.length, materials: vrm.materials?.length ?? 0 };
  },

  /** Draws kamen's snapshot `state` (its avatar `index`), with or without MToon's outlines. */
  draw(state, index = 0, { outlines = true } = {}) {
    const [width, height] = state.camera.viewport;
    renderer.setSize(width, height, false);
    camera.matrix.fromArray(state.camera.view).invert();
    camera.matrixWorld.copy(camera.matrix);
    camera.matrixWorldInverse.fromArray(state.camera.view);
    camera.projectionMatrix.fromArray(state.camera.projection);
    camera.projectionMatrixInverse.copy(camera.projectionMatrix).invert();

    for (const light of scene.children.filter((c) => c.isLight || c.userData.lightTarget)) scene.remove(light);
    const color = (c) => new THREE.Color().setRGB(c[0], c[1], c[2], THREE.LinearSRGBColorSpace);
    scene.add(new THREE.AmbientLight(color(state.lights.ambient), 1));
    for (const { towards, color: c } of state.lights.directional) {
      const light = new THREE.DirectionalLight(color(c), 1);
      light.position.set(towards[0], towards[1], towards[2]);
      light.target.position.set(0, 0, 0);
      light.target.userData.lightTarget = true;
      scene.add(light, light.target);
    }

    const avatar = state.avatars[index];
    // kamen's expression weights (after their overrides) for three-vrm's material colour and
    // texture transform binds; the morph weights are then kamen's own, below.
    for (const [name, weight] of Object.entries(avatar.expressions ?? {})) vrm.expressionManager?.setValue(name, weight);
    vrm.expressionManager?.update();
    vrm.scene.matrix.fromArray(avatar.placement);
    // three-vrm's spring joints keep matrixAutoUpdate off (its simulation writes their
    // matrices): every node's matrix is rebuilt here from the rotation.
    avatar.rotations.forEach((q, i) => {
      nodes[i].quaternion.fromArray(q);
      nodes[i].updateMatrix();
    });
    const json = gltf.parser.json;
    vrm.scene.traverse((object) => {
      const a = gltf.parser.associations.get(object);
      if (!object.isMesh || a?.meshes === undefined) return;
      if (object.morphTargetInfluences) {
        const weights = avatar.weights[a.meshes];
        object.morphTargetInfluences.forEach((_, t) => { object.morphTargetInfluences[t] = weights[t] ?? 0; });
      }
      // kamen's UV animation offsets, on the primitive's material and its outline.
      const index = json.meshes[a.meshes].primitives[a.primitives ?? 0]?.material;
      const uv = avatar.uv_animation?.[index];
      for (const material of [object.material].flat()) {
        if (uv && material.isMToonMaterial) {
          [material.uvAnimationScrollXOffset, material.uvAnimationScrollYOffset, material.uvAnimationRotationPhase] = uv;
        }
      }
    });
    // MToon's uniforms (texture transforms, opacity) are uploaded by its update.
    for (const material of vrm.materials ?? []) {
      material.update?.(0);
      if (material.isOutline) material.visible = outlines;
    }
    renderer.render(scene, camera);
  },
};
window.referenceReady = true;
