// kamen-animator against a plain three.js page (three 0.171 + GLTFLoader, bench/three/), the
// same avatar in the same headless Chromium, 1280×720, DPR 1, MSAA off, both moving the head and
// jaw every frame from the same face frames arriving through kamen-relay (the three.js page
// subscribes as the thesis's animator did), the three.js camera moved until the avatar covers as
// much of the screen as in kamen. Per avatar: frames/s of each (median of alternating rounds),
// their ratio, both coverages, and the CPU the renderer and GPU processes spent per frame
// (SwiftShader shades in the GPU process). Only the page being measured is open: each round
// opens it afresh and closes it (headless Chromium keeps every tab visible and drawing, and even
// frozen through CDP, a three.js page left open cut kamen's frame rate on SwiftShader to a
// third). Frames are paced by the display's 60 Hz, as a viewer's are (`--uncapped`: as fast as
// each page goes, no frame limit or vsync — another scheduling, which favours pages that queue
// frames ahead). Then the time from navigation to the first drawn frame of kamen.glb in each
// page (fresh pages, alternated), and kamen with 1, 2, 4 and 8 avatars (kamen.glb, the VALID
// avatars and the robot; every count once per round): frame time and coverage against one
// avatar's. Prints JSON lines; exits 1 when kamen
// is slower than three.js on any avatar, starts later, or 8 avatars take more than twice one
// avatar's frame time per covered pixel.
//
//   node bench/animator_vs_three.mjs [--seconds 5] [--rounds 3] [--only AVATAR]
//       [--sections avatars,first,many] [--uncapped]
// Needs scripts/build-web.sh and cargo build --release -p kamen-relay.

import { createReadStream, existsSync, readFileSync, readdirSync, statSync, writeFileSync } from 'node:fs';
import { createServer } from 'node:http';
import path from 'node:path';
import { parseArgs } from 'node:util';

import { lowPolyAvatar } from '../tests/browser/lowpoly-avatar.mjs';
import {
  AVATAR_DIRS, ROOT, checkBuilt, drive, freePort, gitRevision, launchBrowser, removeDir,
  sleep, startRelay, tempDir, waitHook,
} from '../tests/browser/lib.mjs';

const { values: opts } = parseArgs({
  options: {
    seconds: { type: 'string', default: '5' },
    rounds: { type: 'string', default: '3' },
    only: { type: 'string' },
    sections: { type: 'string', default: 'avatars,first,many' },
    uncapped: { type: 'boolean', default: false },
  },
});
const SECONDS = Number(opts.seconds);
const FIRST_FRAME_RUNS = 7;
const ROUNDS = Number(opts.rounds);
const VIEWPORT = { width: 1280, height: 720 };

const AVATARS = [
  'kamen.glb', 'lowpoly.glb', 'valid_white_m_1_casual.plain.glb', 'valid_asian_f_1_default.plain.glb',
  'valid_white_m_1_casual.glb', 'valid_asian_f_1_default.glb', 'robot_expressive.glb', 'cryptovoxels.vrm',
].filter((a) => !opts.only || a === opts.only);

checkBuilt();
const extra = tempDir('kamen-vs-three-');
writeFileSync(path.join(extra, 'lowpoly.glb'), await lowPolyAvatar());
const avatarDirs = [...AVATAR_DIRS, extra];

/** A static server for the three.js page, three, the meshopt decoder and the avatars. */
async function referenceServer() {
  const modules = path.join(ROOT, 'tests/node_modules');
  const mounts = [['/three/', path.join(modules, 'three')], ['/meshopt/', path.join(modules, 'meshoptimizer')],
    ['/page/', path.join(ROOT, 'bench/three')]];
  const types = { '.html': 'text/html', '.js': 'text/javascript', '.mjs': 'text/javascript',
    '.glb': 'model/gltf-binary', '.vrm': 'model/gltf-binary', '.gltf': 'model/gltf+json',
    '.bin': 'application/octet-stream', '.png': 'image/png', '.jpg': 'image/jpeg', '.webp': 'image/webp' };
  const resolve = (url) => {
    const p = decodeURIComponent(url.split('?')[0]);
    if (p.startsWith('/avatars/')) {
      const name = path.basename(p);
      return avatarDirs.map((d) => path.join(d, name)).find(existsSync);
    }
    for (const [prefix, dir] of mounts) {
      if (p.startsWith(prefix)) {
        const file = path.normalize(path.join(dir, p.slice(prefix.length)));
        if (file.startsWith(dir)) return file;
      }
    }
    return undefined;
  };
  const server = createServer((req, res) => {
    const file = resolve(req.url);
    if (!file || !existsSync(file) || !statSync(file).isFile()) {
      res.writeHead(404).end();
      return;
    }
    res.writeHead(200, { 'content-type': types[path.extname(file)] ?? 'application/octet-stream' });
    createReadStream(file).pipe(res);
  });
  const port = await freePort();
  await new Promise((r) => server.listen(port, '127.0.0.1', r));
  return { url: `http://127.0.0.1:${port}`, close: () => new Promise((r) => server.close(r)) };
}

/** utime + stime of every process of this browser, by Chromium process type, in ms. */
function cpuByType(profile) {
  const tick = 10; // USER_HZ = 100
  const out = {};
  for (const pid of readdirSync('/proc').filter((n) => /^\d+$/.test(n))) {
    let cmdline;
    let stat;
    try {
      cmdline = readFileSync(`/proc/${pid}/cmdline`, 'utf8');
      stat = readFileSync(`/proc/${pid}/stat`, 'utf8');
    } catch {
      continue;
    }
    if (!cmdline.includes(`--user-data-dir=${profile}`)) continue;
    const type = cmdline.match(/--type=([a-z-]+)/)?.[1] ?? 'browser';
    const fields = stat.slice(stat.lastIndexOf(')') + 2).split(' ');
    out[type] = (out[type] ?? 0) + (Number(fields[11]) + Number(fields[12])) * tick;
  }
  return out;
}

/** Fraction of the canvas's pixels the avatar covers (alpha > 0 on a transparent page). */
async function coverage(page, capture) {
  return page.evaluate(async (source) => {
    // eslint-disable-next-line no-new-func
    const frame = await new Function(`return ${source}`)()();
    let covered = 0;
    for (let i = 3; i < frame.data.length; i += 4) if (frame.data[i] > 0) covered += 1;
    return covered / (frame.data.length / 4);
  }, capture);
}

const KAMEN_CAPTURE = '() => window.kamenCapture()';
const THREE_CAPTURE = '() => window.bench.capture()';

/** Frames/s over SECONDS and the CPU each browser process type spent per frame. */
async function measure(page, frames, profile) {
  const cpu0 = cpuByType(profile);
  const f0 = await page.evaluate(frames);
  const t0 = Date.now();
  await sleep(SECONDS * 1000);
  const f1 = await page.evaluate(frames);
  const t1 = Date.now();
  const cpu1 = cpuByType(profile);
  const n = Math.max(1, f1 - f0);
  const perFrame = Object.fromEntries(Object.keys(cpu1).map((k) => [k, +(((cpu1[k] - (cpu0[k] ?? 0)) / n).toFixed(1))]));
  return { fps: (n * 1000) / (t1 - t0), cpuMsPerFrame: perFrame };
}

async function openKamen(browser, relay, avatars, channel) {
  const page = await browser.newPage({ viewport: VIEWPORT });
  // A VRM as plain glTF (`vrm=0`), as the three.js page draws it with GLTFLoader; what MToon,
  // outlines and springs add is bench/vrm_cost.mjs's measure.
  const plain = avatars.some((a) => a.endsWith('.vrm')) ? '&vrm=0' : '';
  await page.goto(`${relay.url}/?avatar=${avatars.map((a) => `/avatars/${a}`).join(',')}&gui=0&background=transparent&channel=${channel}${plain}`);
  await waitHook(page, () => window.kamen && window.kamen.ready && window.kamen.frames > 5, null, 180000);
  const k = await page.evaluate(() => window.kamen);
  const error = k.avatars.find((a) => a.error)?.error;
  // The loader workers build the levels of detail after the avatars arrive: measured once they
  // have, so that neither a worker's work nor the full triangles are in the figures.
  if (!error) await waitHook(page, (n) => window.kamen.levels >= n, avatars.length, 180000);
  return { page, error };
}

/** The three.js page; with `socket`, its pose comes from the face frames on that URL. */
async function openThree(browser, server, avatar, socket) {
  const page = await browser.newPage({ viewport: VIEWPORT });
  const ws = socket ? `&ws=${encodeURIComponent(socket)}` : '';
  await page.goto(`${server.url}/page/index.html?avatar=/avatars/${avatar}${ws}`);
  await page.waitForFunction(() => window.bench && (window.bench.error || window.bench.frames > 5), null, { timeout: 180000 });
  const error = await page.evaluate(() => window.bench.error);
  return { page, error };
}

/** Moves the three.js camera until its coverage is within 2 % of `target`; returns both. */
async function matchCoverage(page, target) {
  let lo = 0.05;
  let hi = 20;
  let best = { d: 1, c: 0 };
  for (let i = 0; i < 24; i += 1) {
    const d = Math.sqrt(lo * hi);
    await page.evaluate((x) => window.bench.setDistance(x), d);
    const c = await coverage(page, THREE_CAPTURE);
    best = { d, c };
    if (Math.abs(c - target) / target < 0.02) break;
    if (c > target) lo = d; else hi = d;
  }
  return { distance: best.d, covered: best.c };
}

/** Navigation to the first drawn frame of kamen.glb, kamen vs three.js, fresh pages alternated. */
async function firstFrames(browser, relay, server) {
  // A browser's first WebGL page pays its start-up (the GPU process's SwiftShader and caches):
  // a blank page takes it, not whichever page is measured first (kamen, 1052 against 485 ms
  // for its next run, on --sections first alone).
  const warm = await browser.newPage({ viewport: VIEWPORT });
  await warm.setContent('<canvas></canvas>');
  await warm.evaluate(() => document.querySelector('canvas').getContext('webgl2').clear(0x4000));
  await warm.close();
  const runs = { kamen: [], three: [] };
  for (let i = 0; i < FIRST_FRAME_RUNS; i += 1) {
    for (const who of i % 2 ? ['three', 'kamen'] : ['kamen', 'three']) {
      const page = await browser.newPage({ viewport: VIEWPORT });
      if (who === 'kamen') {
        await page.goto(`${relay.url}/?gui=0&background=transparent&channel=first${i}`);
        await page.waitForFunction(() => window.kamen?.first_frame_ms != null, null, { timeout: 180000 });
        runs.kamen.push(await page.evaluate(() => window.kamen.first_frame_ms));
      } else {
        await page.goto(`${server.url}/page/index.html?avatar=/avatars/kamen.glb`);
        await page.waitForFunction(() => window.bench?.firstFrameMs != null || window.bench?.error, null, { timeout: 180000 });
        runs.three.push(await page.evaluate(() => window.bench.firstFrameMs));
      }
      await page.close();
    }
  }
  const kamenMs = median(runs.kamen);
  const threeMs = median(runs.three);
  emit({
    bench: 'animator_first_frame', avatar: 'kamen.glb', kamen_ms: +kamenMs.toFixed(0),
    three_ms: +threeMs.toFixed(0), ratio: +(kamenMs / threeMs).toFixed(2), floor: 1.0,
    kamen_runs_ms: runs.kamen.map(Math.round), three_runs_ms: runs.three.map(Math.round),
  });
  return kamenMs > threeMs;
}

/** kamen with 1, 2, 4 and 8 avatars: frame time and coverage against one avatar's. Each round
 * opens every count in turn, starting one further along each time, so that the machine's drift
 * over minutes and what the last page left the GPU process to do fall on all counts alike
 * (measured one count after the other, the ratio of 8 to 1 moved with the machine's load). */
async function manyAvatars(browser, relay) {
  const cast = ['kamen.glb', 'valid_white_m_1_casual.plain.glb', 'robot_expressive.glb',
    'valid_asian_f_1_default.plain.glb'];
  const counts = [1, 2, 4, 8];
  const turn = counts.length;
  const seen = new Map(counts.map((n) => [n, { fps: [] }]));
  for (let round = 0; round < ROUNDS; round += 1) {
    for (const n of [...counts.slice(round % turn), ...counts.slice(0, round % turn)]) {
      const avatars = Array.from({ length: n }, (_, i) => cast[i % cast.length]);
      const channel = `many${n}`;
      const kamen = await openKamen(browser, relay, avatars, channel);
      if (kamen.error) throw new Error(`kamen could not load ${avatars}: ${kamen.error}`);
      const stopDriving = await drive(browser, relay, channel, kamen.page);
      await sleep(1500);
      const s = seen.get(n);
      s.covered ??= await coverage(kamen.page, KAMEN_CAPTURE);
      const run = await measure(kamen.page, () => window.kamen.frames, profile);
      s.fps.push(run.fps);
      s.cpu = run.cpuMsPerFrame;
      ({ stageMs: s.stageMs, triangles: s.triangles } = await kamen.page.evaluate(() => ({
        stageMs: { ...window.kamen.stage_ms }, triangles: window.kamen.triangles,
      })));
      await stopDriving();
      await kamen.page.close();
    }
  }
  const one = seen.get(1);
  const oneMs = 1000 / median(one.fps);
  let failed = false;
  for (const n of counts) {
    const s = seen.get(n);
    const frameMs = 1000 / median(s.fps);
    const timeRatio = frameMs / oneMs;
    const coverageRatio = s.covered / one.covered;
    // Frame time per covered pixel against one avatar's: at most 2× for 8 avatars.
    const perPixel = timeRatio / Math.max(coverageRatio, 1e-6);
    if (n === 8) failed = perPixel > 2;
    emit({
      bench: 'animator_avatars', avatars: n, frame_ms: +frameMs.toFixed(1), coverage: +s.covered.toFixed(4),
      frame_time_vs_one: +timeRatio.toFixed(2), coverage_vs_one: +coverageRatio.toFixed(2),
      frame_time_per_coverage_vs_one: +perPixel.toFixed(2), floor_for_8: 2.0,
      fps_by_round: s.fps.map((f) => +f.toFixed(2)),
      cpu_ms_per_frame: s.cpu, kamen_stage_ms: s.stageMs,
      triangles_drawn: s.triangles[0], triangles_full: s.triangles[1],
    });
  }
  return failed;
}

const median = (xs) => [...xs].sort((a, b) => a - b)[Math.floor(xs.length / 2)];
const emit = (o) => console.log(JSON.stringify({ rev: gitRevision(), paced: opts.uncapped ? 'uncapped' : 'display', ...o }));

const server = await referenceServer();
// The three.js page, on the reference server's origin, subscribes to the relay too.
const relay = await startRelay({
  configsDir: tempDir('kamen-vs-three-configs-'), args: ['--avatars', extra, '--allow-origin', server.url],
});
const { browser, close, profile } = await launchBrowser({ uncapped: opts.uncapped });
let failed = false;
try {
  const sections = opts.sections.split(',');
  for (const [index, avatar] of (sections.includes('avatars') ? AVATARS : []).entries()) {
    const channel = `vs${index}`;
    // kamen frames the avatar; the three.js camera is moved once to the same coverage, then
    // every round opens the page it measures (driven, in kamen's case) and closes it after.
    const openDrivenKamen = async () => {
      const kamen = await openKamen(browser, relay, [avatar], channel);
      if (kamen.error) return { ...kamen, close: () => kamen.page.close() };
      const stopDriving = await drive(browser, relay, channel, kamen.page);
      await sleep(1500);
      return { ...kamen, close: async () => { await stopDriving(); await kamen.page.close(); } };
    };
    const first = await openDrivenKamen();
    if (first.error) {
      emit({ bench: 'animator_vs_three', avatar, skipped: first.error });
      await first.close();
      continue;
    }
    const kamenCoverage = await coverage(first.page, KAMEN_CAPTURE);
    await first.close();
    const reference = await openThree(browser, server, avatar);
    if (reference.error) throw new Error(`three.js could not load ${avatar}: ${reference.error}`);
    const { distance, covered: threeCoverage } = await matchCoverage(reference.page, kamenCoverage);
    await reference.page.close();
    const runs = { kamen: [], three: [] };
    let stats;
    for (let round = 0; round < ROUNDS; round += 1) {
      const order = round % 2 ? ['three', 'kamen'] : ['kamen', 'three'];
      for (const who of order) {
        let opened;
        if (who === 'kamen') {
          opened = await openDrivenKamen();
          if (opened.error) throw new Error(`kamen could not load ${avatar}: ${opened.error}`);
        } else {
          // Driven by the same frames through the same relay, as kamen is.
          opened = await openThree(browser, server, avatar, `${relay.url.replace('http', 'ws')}/ws/sub/${channel}`);
          await opened.page.evaluate((d) => window.bench.setDistance(d), distance);
          const stopDriving = await drive(browser, relay, channel, opened.page);
          opened.close = async () => { await stopDriving(); await opened.page.close(); };
          await sleep(1500);
        }
        const frames = who === 'kamen' ? () => window.kamen.frames : () => window.bench.frames;
        runs[who].push(await measure(opened.page, frames, profile));
        if (who === 'three' && !(await opened.page.evaluate(() => window.bench.received))) {
          throw new Error('the three.js page received no face frames from the relay');
        }
        if (who === 'kamen') stats = await opened.page.evaluate(() => ({ ...window.kamen.stage_ms }));
        await opened.close();
      }
    }
    const kamenFps = median(runs.kamen.map((r) => r.fps));
    const threeFps = median(runs.three.map((r) => r.fps));
    const ratio = kamenFps / threeFps;
    failed ||= ratio < 1.0;
    emit({
      bench: 'animator_vs_three', avatar, kamen_fps: +kamenFps.toFixed(2), three_fps: +threeFps.toFixed(2),
      ratio: +ratio.toFixed(2), floor: 1.0, kamen_coverage: +kamenCoverage.toFixed(4),
      three_coverage: +threeCoverage.toFixed(4),
      kamen_cpu_ms_per_frame: runs.kamen[runs.kamen.length - 1].cpuMsPerFrame,
      three_cpu_ms_per_frame: runs.three[runs.three.length - 1].cpuMsPerFrame,
      kamen_stage_ms: stats, rounds: ROUNDS, seconds: SECONDS,
    });
  }
  if (sections.includes('first')) failed = (await firstFrames(browser, relay, server)) || failed;
  if (sections.includes('many')) failed = (await manyAvatars(browser, relay)) || failed;
} finally {
  await close();
  await server.close();
  await relay.stop();
  removeDir(extra);
}
if (failed) {
  console.error('a floor was missed: kamen slower than three.js on an avatar, a later first frame, or 8 avatars over 2× per covered pixel');
  process.exit(1);
}
