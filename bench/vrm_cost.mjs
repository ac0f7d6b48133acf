// What VRM drawing costs in kamen-animator: kamen.vrm drawn as VRM (MToon with outlines, spring
// bones, expression binds, lookAt) against the same file with `?vrm=0` (glTF PBR, no springs), in
// the same headless Chromium run, alternating the two (A B A B) while a publisher streams 25 fps
// frames that turn and nod the head (so the springs swing) and open the mouth. Also the page's
// wasm size and, separately, the compressed-glTF decoders it loads only for such files.
// Prints JSON lines. Needs scripts/build-web.sh and cargo build --release -p kamen-relay.
//
//   node bench/vrm_cost.mjs [seconds per run, default 6]

import { readdirSync, readFileSync, statSync } from 'node:fs';
import path from 'node:path';
import { gzipSync } from 'node:zlib';

import {
  ROOT, checkBuilt, gitRevision, launchBrowser, removeDir, startRelay, tempDir,
} from '../tests/browser/lib.mjs';
import { timedRun } from './animator_run.mjs';

const seconds = Number(process.argv[2] ?? 6);
const AVATAR = 'kamen.vrm';

checkBuilt();
const dist = path.join(ROOT, 'animator-web/dist');
const size = (files) => ({
  bytes: files.reduce((n, f) => n + statSync(f).size, 0),
  gzip_bytes: files.reduce((n, f) => n + gzipSync(readFileSync(f), { level: 9 }).length, 0),
});
const vendor = readdirSync(path.join(dist, 'vendor')).map((f) => path.join(dist, 'vendor', f));
console.log(JSON.stringify({
  bench: 'vrm_wasm_size', rev: gitRevision(), wasm: size([path.join(dist, 'kamen_animator_bg.wasm')]),
  decoders: size(vendor), decoder_files: vendor.map((f) => path.basename(f)),
}));

const configs = tempDir('kamen-bench-configs-');
const relay = await startRelay({ configsDir: configs });
const { browser, close } = await launchBrowser();
const runs = { vrm: [], plain: [] };
try {
  const order = ['vrm', 'plain', 'vrm', 'plain'];
  for (const [run, kind] of order.entries()) {
    const { frames, frameMs, updateMs, hook: k } = await timedRun(browser, relay, {
      query: `avatar=/avatars/${AVATAR}&gui=0${kind === 'vrm' ? '' : '&vrm=0'}`,
      channel: `vrm-cost${run}`, seconds,
      pose: (i) => {
        const s = Math.sin(i / 6);
        const c = Math.cos(i / 9);
        return {
          head: { yaw: 0.4 * s, pitch: 0.2 * c, roll: 0, x: 0, y: 0, z: 0 },
          eyes: { blink_l: i % 50 < 4 ? 1 : 0, blink_r: i % 50 < 4 ? 1 : 0, gaze_l: [s, 0], gaze_r: [s, 0] },
          mouth: { open: 0.5 + 0.5 * s, wide: 0, smile_l: 0, smile_r: 0, visemes: { a: 0.5, i: 0, u: 0, e: 0, o: 0 } },
        };
      },
    });
    const result = {
      bench: 'vrm_frame', rev: gitRevision(), avatar: AVATAR, drawn_as: kind === 'vrm' ? 'VRM (MToon, springs)' : 'glTF PBR (?vrm=0)',
      frame_ms: Number(frameMs.toFixed(2)),
      update_ms: Number(updateMs.toFixed(3)),
      frames, renderer: k.renderer, format: k.format, seconds,
    };
    runs[kind].push(result);
    console.log(JSON.stringify(result));
  }
  const mean = (list, key) => list.reduce((a, r) => a + r[key], 0) / list.length;
  const ratio = (key) => Number((mean(runs.vrm, key) / mean(runs.plain, key)).toFixed(2));
  console.log(JSON.stringify({
    bench: 'vrm_frame_ratio', baseline: `${AVATAR} with ?vrm=0`, runs: order.length,
    vrm_frame_ms: Number(mean(runs.vrm, 'frame_ms').toFixed(2)), plain_frame_ms: Number(mean(runs.plain, 'frame_ms').toFixed(2)),
    frame_ms_ratio: ratio('frame_ms'),
    vrm_update_ms: Number(mean(runs.vrm, 'update_ms').toFixed(3)), plain_update_ms: Number(mean(runs.plain, 'update_ms').toFixed(3)),
    update_ms_ratio: ratio('update_ms'),
  }));
} finally {
  await close();
  await relay.stop();
  removeDir(configs);
}
