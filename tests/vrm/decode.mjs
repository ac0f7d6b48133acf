// The page's compressed-glTF decoding (animator-web/www/compressed.js) in Node, with the same
// official decoders from npm, for kamen-avatar's native tests:
//
//   node tests/vrm/decode.mjs REQUESTS ANSWER
//
// reads a container of requests (crates/avatar/src/compressed.rs) and writes the answer; a
// decoding failure is one line on stderr and exit status 1.
import { readFileSync, writeFileSync } from 'node:fs';
import { createRequire } from 'node:module';

import { MeshoptDecoder } from 'meshoptimizer/decoder';

import { decodeCompressed } from '../../animator-web/www/compressed.js';

const require = createRequire(import.meta.url);
const [requests, answer] = process.argv.slice(2);
try {
  const out = await decodeCompressed(new Uint8Array(readFileSync(requests)), {
    meshopt: MeshoptDecoder,
    draco: () => require('draco3dgltf').createDecoderModule({}),
  });
  writeFileSync(answer, out);
} catch (e) {
  console.error(e.message);
  process.exit(1);
}
