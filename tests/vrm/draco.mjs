// Writes a Draco-compressed copy of a glTF file with glTF-Transform's draco() and the official
// encoder from draco3dgltf (for the tests of kamen's Draco decoding):
//
//   node tests/vrm/draco.mjs IN.glb OUT.glb
//
// prints {"primitives": N, "compressed": M}: how many primitives there are and how many Draco holds.
import { createRequire } from 'node:module';

import { NodeIO } from '@gltf-transform/core';
import { ALL_EXTENSIONS } from '@gltf-transform/extensions';
import { draco } from '@gltf-transform/functions';

const require = createRequire(import.meta.url);
const draco3d = require('draco3dgltf');
const [input, output] = process.argv.slice(2);
const io = new NodeIO().registerExtensions(ALL_EXTENSIONS).registerDependencies({
  'draco3d.encoder': await draco3d.createEncoderModule(),
  'draco3d.decoder': await draco3d.createDecoderModule(),
});
const document = await io.read(input);
await document.transform(draco());
await io.write(output, document);
const compressed = await io.read(output);
const primitives = compressed.getRoot().listMeshes().flatMap((m) => m.listPrimitives());
const json = (await io.writeJSON(compressed)).json;
const count = (json.meshes ?? []).flatMap((m) => m.primitives).filter((p) => p.extensions?.KHR_draco_mesh_compression).length;
console.log(JSON.stringify({ primitives: primitives.length, compressed: count }));
