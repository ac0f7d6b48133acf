// Loads ?avatar= with GLTFLoader, frames its head, and every frame turns the head and opens the
// jaw (bone or morph) as kamen-animator does from the bench's face frames: from the kamen face
// frames arriving on the socket ?ws= (a relay subscription, as the thesis's animator took its
// tracker's values), else from the clock. `window.bench`
// reports the frame count, the time of the first drawn frame of the avatar, and lets the bench
// set the camera distance (to match kamen's screen coverage).
import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { MeshoptDecoder } from '/meshopt/meshopt_decoder.mjs';

const params = new URLSearchParams(location.search);
const bench = { frames: 0, firstFrameMs: null, ready: false, error: null, distance: 1, received: 0 };
window.bench = bench;
// capture(): the next drawn frame's pixels, read right after drawing (as kamenCapture does).
const captures = [];
bench.capture = () => new Promise((resolve) => captures.push(resolve));

const renderer = new THREE.WebGLRenderer({ antialias: false, alpha: true });
renderer.setPixelRatio(1);
renderer.setSize(innerWidth, innerHeight);
renderer.setClearColor(0x000000, 0);
document.body.appendChild(renderer.domElement);

const scene = new THREE.Scene();
scene.add(new THREE.AmbientLight(0xffffff, 0.35));
const front = new THREE.DirectionalLight(0xffffff, 2.0);
front.position.set(0.4, 0.4, 1.0);
scene.add(front);
const back = new THREE.DirectionalLight(0xdce6ff, 0.8);
back.position.set(-0.4, 0.3, -1.0);
scene.add(back);
const camera = new THREE.PerspectiveCamera(35, innerWidth / innerHeight, 0.01, 100);

const pose = { yaw: 0, pitch: 0, open: 0 };
const clockPose = (now) => {
  const s = Math.sin(now / 240);
  Object.assign(pose, { yaw: 0.3 * s, pitch: 0.1 * s, open: 0.5 + 0.5 * s });
};
const socketUrl = params.get('ws');
if (socketUrl) {
  new WebSocket(socketUrl).onmessage = (event) => {
    const frame = JSON.parse(event.data);
    if (frame.head) Object.assign(pose, { yaw: frame.head.yaw, pitch: frame.head.pitch });
    if (frame.head || frame.mouth) bench.received += 1;
    if (frame.mouth) pose.open = frame.mouth.open;
  };
}

/** kamen-avatar's bone name normalization (crates/avatar/src/mapping.rs). */
function normalize(name) {
  let s = (name.split(/[:|]/).pop() ?? name).replace(/[^A-Za-z0-9]/g, '').toLowerCase();
  for (const prefix of ['mixamorig', 'bip001', 'bip01', 'jbipc', 'ccbase', 'def']) {
    if (s.length > prefix.length && s.startsWith(prefix)) s = s.slice(prefix.length);
  }
  return s;
}

try {
  const gltf = await new GLTFLoader().setMeshoptDecoder(MeshoptDecoder).loadAsync(params.get('avatar'));
  const root = gltf.scene;
  // VRM 0.x faces −Z; kamen turns it to the camera.
  if (gltf.parser.json.extensions?.VRM) root.rotation.y = Math.PI;
  scene.add(root);
  root.updateMatrixWorld(true);
  const bones = {};
  root.traverse((o) => {
    const n = normalize(o.name);
    if (['head', 'neck', 'jaw'].includes(n) && !bones[n]) bones[n] = o;
  });
  const rest = Object.fromEntries(Object.entries(bones).map(([k, b]) => [k, b.quaternion.clone()]));
  const mouth = [];
  root.traverse((o) => {
    if (!o.morphTargetDictionary) return;
    for (const [name, index] of Object.entries(o.morphTargetDictionary)) {
      if (/^(jawopen|mouthopen(_h)?|aa|a|fcl_mth_a)$/i.test(name.split('.').pop())) mouth.push([o, index]);
    }
  });
  const box = new THREE.Box3().setFromObject(root);
  const size = box.getSize(new THREE.Vector3());
  const head = bones.head
    ? bones.head.getWorldPosition(new THREE.Vector3())
    : new THREE.Vector3((box.min.x + box.max.x) / 2, box.max.y - size.y * 0.1, (box.min.z + box.max.z) / 2);
  bench.setDistance = (d) => {
    bench.distance = d;
    camera.position.set(head.x, head.y, head.z + d);
    camera.lookAt(head);
  };
  bench.setDistance(Math.max(size.y, 0.3));
  const turn = new THREE.Quaternion();
  const axis = { y: new THREE.Vector3(0, 1, 0), x: new THREE.Vector3(1, 0, 0) };
  const frame = (now) => {
    if (!socketUrl) clockPose(now);
    for (const [name, share] of [['neck', 0.35], ['head', bones.neck ? 0.65 : 1]]) {
      const bone = bones[name];
      if (!bone) continue;
      turn.setFromAxisAngle(axis.y, pose.yaw * share).multiply(new THREE.Quaternion().setFromAxisAngle(axis.x, pose.pitch * share));
      bone.quaternion.copy(rest[name]).multiply(turn);
    }
    if (bones.jaw && mouth.length === 0) {
      bones.jaw.quaternion.copy(rest.jaw).multiply(new THREE.Quaternion().setFromAxisAngle(axis.x, 0.3 * pose.open));
    }
    for (const [mesh, index] of mouth) mesh.morphTargetInfluences[index] = pose.open;
    renderer.render(scene, camera);
    if (captures.length) {
      const gl = renderer.getContext();
      const { width, height } = gl.canvas;
      const data = new Uint8Array(width * height * 4);
      gl.readPixels(0, 0, width, height, gl.RGBA, gl.UNSIGNED_BYTE, data);
      for (const resolve of captures.splice(0)) resolve({ width, height, data });
    }
    bench.frames += 1;
    if (bench.firstFrameMs === null) bench.firstFrameMs = performance.now();
    requestAnimationFrame(frame);
  };
  requestAnimationFrame(frame);
  bench.ready = true;
} catch (e) {
  bench.error = String(e?.message ?? e);
}
