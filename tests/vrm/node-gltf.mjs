// three.js's GLTFLoader headless in Node, for the reference scripts: the few browser globals it
// touches, and images as 1×1 stand-ins (Node has no image decoder; the references compare
// geometry, transforms and material parameters, never pixels).
import { readFileSync } from 'node:fs';

import { GLTFLoader } from 'three/examples/jsm/loaders/GLTFLoader.js';

globalThis.self ??= globalThis;
globalThis.ProgressEvent ??= class ProgressEvent extends Event {
  constructor(type, init = {}) { super(type); Object.assign(this, init); }
};
globalThis.createImageBitmap = async () => ({ width: 1, height: 1, close() {} });

/** Parses the glTF / GLB / VRM at `path` with the given loader plugins (parser => plugin). */
export async function loadGltf(path, plugins) {
  const bytes = readFileSync(path);
  const loader = new GLTFLoader();
  for (const plugin of plugins) loader.register(plugin);
  return loader.parseAsync(bytes.buffer.slice(bytes.byteOffset, bytes.byteOffset + bytes.byteLength), '');
}
