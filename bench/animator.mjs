// kamen-animator frame time with 1 and 8 avatars in headless Chromium (software WebGL2), while a
// publisher streams 25 fps frames that move the jaw, eyes and head (so morphs re-blend and
// joints re-upload every frame). Prints JSON lines; the 1-avatar run is the baseline of the
// ratios: 8 avatars, and 1 avatar with 4× MSAA forced on (the page's default turns it off on
// software renderers). Needs scripts/build-web.sh and cargo build --release -p kamen-relay.
//
//   node bench/animator.mjs [seconds per run, default 6]

import { statSync, readFileSync } from 'node:fs';
import path from 'node:path';
import { gzipSync } from 'node:zlib';

import {
  ROOT, checkBuilt, gitRevision, launchBrowser, removeDir, startRelay, tempDir,
} from '../tests/browser/lib.mjs';
import { timedRun } from './animator_run.mjs';

const seconds = Number(process.argv[2] ?? 6);
const AVATAR = 'valid_white_m_1_casual.plain.glb';

checkBuilt();
const wasm = path.join(ROOT, 'animator-web/dist/kamen_animator_bg.wasm');
console.log(JSON.stringify({
  bench: 'animator_wasm_size', rev: gitRevision(), bytes: statSync(wasm).size,
  gzip_bytes: gzipSync(readFileSync(wasm), { level: 9 }).length,
}));

const configs = tempDir('kamen-bench-configs-');
const relay = await startRelay({ configsDir: configs });
const { browser, close } = await launchBrowser();
const results = [];
try {
  const runs = [{ count: 1, query: '' }, { count: 8, query: '' }, { count: 1, query: '&antialias=1' }];
  for (const [run, { count, query }] of runs.entries()) {
    const list = Array(count).fill(`/avatars/${AVATAR}`).join(',');
    const { frameMs, updateMs, hook: k } = await timedRun(browser, relay, {
      query: `avatar=${list}&gui=0${query}`, channel: `bench${run}`, seconds,
      pose: (i) => {
        const s = Math.sin(i / 6);
        return {
          head: { yaw: 0.3 * s, pitch: 0.1 * s, roll: 0, x: 0, y: 0, z: 0 },
          eyes: { blink_l: i % 50 < 4 ? 1 : 0, blink_r: i % 50 < 4 ? 1 : 0, gaze_l: [s, 0], gaze_r: [s, 0] },
          mouth: { open: 0.5 + 0.5 * s, wide: 0, smile_l: 0, smile_r: 0, visemes: { a: 0.5, i: 0, u: 0, e: 0, o: 0 } },
        };
      },
    });
    const result = {
      bench: 'animator_frame', rev: gitRevision(), avatars: count, avatar: AVATAR,
      frame_ms: Number(frameMs.toFixed(2)), fps: Number((1000 / frameMs).toFixed(1)),
      update_ms: Number(updateMs.toFixed(3)), latency_ms: k.latency, renderer: k.renderer, antialias: k.antialias,
      seconds,
    };
    results.push(result);
    console.log(JSON.stringify(result));
  }
  const [one, eight, msaa] = results;
  const ratio = (a, b) => Number((a / b).toFixed(2));
  console.log(JSON.stringify({
    bench: 'animator_frame_ratio', baseline: '1 avatar', avatars: 8,
    frame_ms_ratio: ratio(eight.frame_ms, one.frame_ms),
    update_ms_ratio: ratio(eight.update_ms, one.update_ms),
  }));
  console.log(JSON.stringify({
    bench: 'animator_msaa_ratio', baseline: `1 avatar, antialias ${one.antialias}`, antialias: msaa.antialias,
    frame_ms_ratio: ratio(msaa.frame_ms, one.frame_ms),
  }));
} finally {
  await close();
  await relay.stop();
  removeDir(configs);
}
