// Hostile avatars in the page: a 100 000-node chain, 24 primitives sharing a sparse accessor
// declaring gigabytes, a file of image bombs. While each loads (in the loader worker) and after,
// the page keeps answering and drawing, its memory stays within the budget, and a file that is too
// big is one clear line. And in a browser not held to the display's rate, the page keeps drawing
// (frames do not pile up in the GPU). Run: node tests/browser/hardening.mjs (after scripts/build-web.sh and
// cargo build --release -p kamen-relay).

import assert from 'node:assert/strict';
import { execFile } from 'node:child_process';
import { promisify } from 'node:util';
import { writeFileSync } from 'node:fs';
import path from 'node:path';
import { after, before, test } from 'node:test';

import { chain, imageBombs, sharedSparse } from './hostile-files.mjs';
import {
  checkBuilt, drive, hook, launchBrowser, removeDir, sleep, startRelay, tempDir, waitHook,
} from './lib.mjs';

let relay;
let browser;
let closeBrowser;
let profile;
let dir;

/** Resident memory of this browser's processes (renderer, GPU, workers), bytes. */
async function browserRss() {
  const { stdout } = await promisify(execFile)('ps', ['-eo', 'rss=,args=']);
  let kib = 0;
  for (const line of stdout.split('\n')) {
    if (line.includes(`--user-data-dir=${profile}`)) kib += Number(line.trim().split(/\s+/)[0]) || 0;
  }
  return kib * 1024;
}

before(async () => {
  checkBuilt();
  dir = tempDir('kamen-hostile-');
  writeFileSync(path.join(dir, 'chain.glb'), chain(100000));
  writeFileSync(path.join(dir, 'sparse.glb'), sharedSparse(24, 5592405));
  writeFileSync(path.join(dir, 'bombs.glb'), imageBombs(8, 30000));
  relay = await startRelay({ configsDir: dir, args: ['--avatars', dir] });
  ({ browser, close: closeBrowser, profile } = await launchBrowser());
});

after(async () => {
  await closeBrowser?.();
  await relay?.stop();
  if (dir) removeDir(dir);
});

/**
 * Runs `during` while Chromium traces the page's main thread. `during` marks the windows to
 * measure with `performance.mark('<name>-start')` / `('<name>-end')` in the page; for each,
 * the longest task the main thread ran, in thread CPU time (not counting preemption by other
 * processes on this shared machine) and in wall time.
 */
async function traceMainThread(page, names, during) {
  const cdp = await page.context().newCDPSession(page);
  const events = [];
  cdp.on('Tracing.dataCollected', ({ value }) => events.push(...value));
  const done = new Promise((resolve) => cdp.once('Tracing.tracingComplete', resolve));
  await cdp.send('Tracing.start', {
    categories: 'devtools.timeline,toplevel,blink.user_timing', transferMode: 'ReportEvents',
  });
  await during();
  await cdp.send('Tracing.end');
  await done;
  await cdp.detach();
  const mark = (name) => {
    const m = events.find((e) => e.name === name && e.cat.includes('blink.user_timing'));
    if (!m) throw new Error(`no trace mark ${name} among ${events.length} events`);
    return m;
  };
  // The page's main thread is the one its marks were made on.
  const main = mark(`${names[0]}-start`);
  const tasks = events.filter((e) => e.ph === 'X' && e.name === 'ThreadControllerImpl::RunTask'
    && e.pid === main.pid && e.tid === main.tid);
  if (tasks.length === 0) throw new Error(`no main-thread tasks among ${events.length} trace events`);
  return Object.fromEntries(names.map((name) => {
    const [from, to] = [mark(`${name}-start`).ts, mark(`${name}-end`).ts];
    const inside = tasks.filter((t) => t.ts + t.dur >= from && t.ts <= to);
    return [name, {
      tasks: inside.length,
      longestTaskCpuMs: Math.max(0, ...inside.map((t) => (t.tdur ?? t.dur) / 1000)),
      longestTaskWallMs: Math.max(0, ...inside.map((t) => t.dur / 1000)),
    }];
  }));
}

/** This process's own longest timer gap over `ms` (how much the machine stalls everything). */
function stallProbe() {
  let last = performance.now();
  let worst = 0;
  const timer = setInterval(() => {
    const now = performance.now();
    worst = Math.max(worst, now - last - 5);
    last = now;
  }, 5);
  return () => { clearInterval(timer); return worst; };
}

/**
 * Opens kamen.glb, then adds `file` beside it (`kamenAdd`, the panel's "add"), and measures
 * while `file` loads and for 2 s after: the page's main-thread tasks (traced), its frame rate,
 * and the browser's memory (sampled every 100 ms from when kamen.glb is shown).
 */
async function loadBeside(file, query = '') {
  const page = await browser.newPage({ viewport: { width: 480, height: 360 } });
  await page.addInitScript(() => {
    const frames = [];
    window.__frames = frames;
    const frame = () => { frames.push(performance.timeOrigin + performance.now()); requestAnimationFrame(frame); };
    requestAnimationFrame(frame);
  });
  let rssBefore = 0;
  let rssPeak = 0;
  let sampling = true;
  const sampler = (async () => {
    while (sampling) {
      rssPeak = Math.max(rssPeak, await browserRss());
      await new Promise((r) => setTimeout(r, 100));
    }
  })();
  const stalls = stallProbe();
  try {
    await page.goto(`${relay.url}/?avatar=/avatars/kamen.glb&gui=0&channel=hostile${query}`);
    await waitHook(page, () => window.kamen && window.kamen.ready && window.kamen.frames > 10, null, 60000);
    // From here on only the hostile file's loader grows.
    rssBefore = await browserRss();
    rssPeak = rssBefore;
    const mark = (name) => page.evaluate((n) => {
      performance.mark(n);
      return performance.timeOrigin + performance.now();
    }, name);
    const times = {};
    const tasks = await traceMainThread(page, ['during', 'after'], async () => {
      times.start = await page.evaluate((url) => {
        performance.mark('during-start');
        window.kamenAdd(url);
        return performance.timeOrigin + performance.now();
      }, `/avatars/${file}`);
      await waitHook(page, () => window.kamen.avatars.length === 2 && window.kamen.ready, null, 120000);
      times.loaded = await mark('during-end');
      await mark('after-start');
      await page.waitForTimeout(2000);
      times.end = await mark('after-end');
    });
    const k = await hook(page);
    const frames = await page.evaluate(() => window.__frames);
    const fps = ([from, to]) => (frames.filter((t) => t >= from && t <= to).length * 1000) / Math.max(1, to - from);
    return {
      k, tasks, loadMs: times.loaded - times.start,
      fps: { during: fps([times.start, times.loaded]), after: fps([times.loaded, times.end]) },
      rssGrowth: rssPeak - rssBefore, stallMs: stalls(),
    };
  } finally {
    sampling = false;
    await sampler;
    stalls();
    await page.close();
  }
}

function report(name, r) {
  console.log(JSON.stringify({
    bench: 'hostile_avatar_load', file: name, load_ms: Math.round(r.loadMs),
    longest_main_task_cpu_ms_during: +r.tasks.during.longestTaskCpuMs.toFixed(1),
    longest_main_task_wall_ms_during: +r.tasks.during.longestTaskWallMs.toFixed(1),
    longest_main_task_cpu_ms_after: +r.tasks.after.longestTaskCpuMs.toFixed(1),
    main_tasks_during: r.tasks.during.tasks,
    fps_during: +r.fps.during.toFixed(1), fps_after: +r.fps.after.toFixed(1),
    browser_rss_growth_mib: +(r.rssGrowth / 1048576).toFixed(1),
    stall_probe_worst_ms: Math.round(r.stallMs),
  }));
}

/** The page answered within 100 ms during and after the load, and kept drawing. */
function assertResponsive(r) {
  for (const when of ['during', 'after']) {
    const cpu = r.tasks[when].longestTaskCpuMs;
    assert.ok(cpu < 100, `a main-thread task took ${cpu.toFixed(0)} ms of CPU ${when} the load`);
  }
  assert.ok(r.fps.after > 5, `${r.fps.after} frames/s after the load`);
}

test('a 100 000-node chain loads while the page keeps answering and drawing', async () => {
  const r = await loadBeside('chain.glb');
  report('chain.glb', r);
  assert.deepEqual(r.k.errors, []);
  assert.equal(r.k.avatars[1].loaded, true);
  assertResponsive(r);
});

test('24 primitives on one sparse accessor: refused within the budget, the page unharmed', async () => {
  const budgetMib = 128;
  const r = await loadBeside('sparse.glb', `&budget=${budgetMib}`);
  report('sparse.glb', r);
  const error = r.k.avatars[1].error ?? '';
  assert.match(error, /^\/avatars\/sparse\.glb: too big to load: .*128 MiB/, error);
  assert.ok(!error.includes('\n'), error);
  assert.equal(r.k.avatars[0].loaded, true);
  assertResponsive(r);
  // The loader's memory is its budget plus the page's own working set, and goes when it ends.
  assert.ok(r.rssGrowth < (budgetMib + 96) * 1048576, `browser grew by ${r.rssGrowth / 1048576} MiB`);
});

test('a file of image bombs is refused from the images\' headers', async () => {
  const r = await loadBeside('bombs.glb');
  report('bombs.glb', r);
  const error = r.k.avatars[1].error ?? '';
  assert.match(error, /too big to load: image 0 \(30000×30000 pixels/, error);
  assertResponsive(r);
  assert.ok(r.rssGrowth < 96 * 1048576, `browser grew by ${r.rssGrowth / 1048576} MiB`);
});

test('without a frame limit the page keeps drawing: frames do not pile up in the GPU', async () => {
  // Without its frame gate kamen.glb went from 300 frames/s to under 1 within seconds here (every
  // morph upload into a buffer that queued frames still read), and the page died.
  const uncapped = await launchBrowser({ uncapped: true });
  try {
    const page = await uncapped.browser.newPage({ viewport: { width: 1280, height: 720 } });
    await page.goto(`${relay.url}/?avatar=/avatars/kamen.glb&gui=0&background=transparent&channel=unthrottled`);
    await waitHook(page, () => window.kamen && window.kamen.ready && window.kamen.frames > 5, null, 60000);
    await waitHook(page, () => window.kamen.levels >= 1, null, 60000);
    const stopDriving = await drive(uncapped.browser, relay, 'unthrottled', page);
    const rates = [];
    const gated0 = await page.evaluate(() => window.kamen.gated);
    for (let i = 0; i < 8; i += 1) {
      const f0 = await page.evaluate(() => window.kamen.frames);
      const t0 = Date.now();
      await sleep(1000);
      const f1 = await page.evaluate(() => window.kamen.frames);
      rates.push(((f1 - f0) * 1000) / (Date.now() - t0));
    }
    const k = await hook(page);
    const gated = k.gated - gated0;
    console.log(JSON.stringify({ unthrottled: 'kamen.glb', frames_per_s: rates.map((r) => +r.toFixed(1)), gated }));
    assert.deepEqual(k.errors, []);
    // And it is the gate that holds them back: animation frames come faster than the GPU draws.
    assert.ok(gated > 0, 'no animation frame was held back by the frame gate');
    // Piling up shows as seconds of hundreds of frames the GPU has not drawn (190–320 against
    // its 6–15 here without the gate), then as the collapse (0.1–0.7 frames a second).
    const median = [...rates].sort((a, b) => a - b)[rates.length >> 1];
    const seen = rates.map((r) => r.toFixed(1)).join(' ');
    assert.ok(Math.min(...rates) >= 1, `frames per second, second by second: ${seen}`);
    assert.ok(Math.max(...rates) <= 3 * median + 5, `frames per second, second by second: ${seen}`);
    await stopDriving();
  } finally {
    await uncapped.close();
  }
});
