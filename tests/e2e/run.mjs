// End to end: a real GRID clip → kamen-tracker → kamen-relay → kamen-animator in headless
// Chromium, with the default avatar and with a VALID avatar. Asserts that the avatar's jaw follows
// the speaker's mouth, that its eyelids close at the labelled blinks and that every frame the
// tracker published reached the page; measures capture → page latency. Prints JSON lines.
//
// Run: node tests/e2e/run.mjs (after scripts/build-web.sh and
// cargo build --release -p kamen-relay -p kamen-tracker).

import assert from 'node:assert/strict';
import { spawn } from 'node:child_process';
import { readFileSync } from 'node:fs';
import path from 'node:path';
import { after, before, describe, test } from 'node:test';

import {
  MEDIA, ROOT, TOKEN, binary, checkBuilt, launchBrowser, openAnimator, removeDir, sleep,
  startRelay, tempDir,
} from '../browser/lib.mjs';

const CLIP = 'bbaf2n';
const CHANNEL = 'e2e';
const MIN_JAW_CORRELATION = 0.8;
const MIN_BLINK_F1 = 0.9;

const labels = JSON.parse(readFileSync(path.join(MEDIA, 'video/grid/labels.json'), 'utf8')).clips[CLIP];

let relay;
let browser;
let closeBrowser;
let work;

before(async () => {
  checkBuilt();
  binary('kamen-tracker');
  work = tempDir('kamen-e2e-');
  relay = await startRelay({ configsDir: path.join(ROOT, 'configs') });
  ({ browser, close: closeBrowser } = await launchBrowser());
});

after(async () => {
  await closeBrowser?.();
  await relay?.stop();
  if (work) removeDir(work);
});

/** Runs the tracker on the clip at its own pace, publishing to the relay; resolves its JSONL. */
function track(jsonl) {
  const args = [path.join(MEDIA, `video/grid/${CLIP}.mpg`), '--no-preview', '--relay',
    `ws://127.0.0.1:${relay.port}`, '--channel', CHANNEL, '--token', TOKEN, '--jsonl', jsonl,
    '--source-id', 'e2e', '--no-retry'];
  const child = spawn(binary('kamen-tracker'), args, { stdio: ['ignore', 'ignore', 'pipe'] });
  let stderr = '';
  child.stderr.on('data', (d) => { stderr += d; });
  return new Promise((resolve, reject) => {
    const timer = setTimeout(() => { child.kill('SIGKILL'); reject(new Error(`tracker hung: ${stderr}`)); }, 60000);
    child.once('exit', (code) => {
      clearTimeout(timer);
      if (code !== 0) reject(new Error(`kamen-tracker exited with ${code}: ${stderr}`));
      else resolve(readFileSync(jsonl, 'utf8').trim().split('\n').map((line) => JSON.parse(line)));
    });
  });
}

function pearson(xs, ys) {
  const n = xs.length;
  const mx = xs.reduce((a, b) => a + b, 0) / n;
  const my = ys.reduce((a, b) => a + b, 0) / n;
  let sxy = 0;
  let sxx = 0;
  let syy = 0;
  for (let i = 0; i < n; i += 1) {
    sxy += (xs[i] - mx) * (ys[i] - my);
    sxx += (xs[i] - mx) ** 2;
    syy += (ys[i] - my) ** 2;
  }
  return sxy / Math.sqrt(sxx * syy);
}

function percentile(values, p) {
  const sorted = [...values].sort((a, b) => a - b);
  return sorted[Math.min(sorted.length - 1, Math.floor((p / 100) * sorted.length))];
}

/** Rotation angle (radians) of a unit quaternion [x, y, z, w] away from identity. */
const angle = (q) => 2 * Math.acos(Math.min(1, Math.abs(q[3])));

/** The value standing for the jaw in a trace entry: a mouth-open morph, else the jaw bone. */
function jawValue(entry) {
  const morph = Object.keys(entry.morphs).find((n) => /jawOpen|MouthOpen/i.test(n));
  if (morph) return entry.morphs[morph];
  const bone = Object.keys(entry.bones).find((n) => /jaw/i.test(n));
  assert.ok(bone, `nothing drives the jaw: ${JSON.stringify(entry)}`);
  return angle(entry.bones[bone]);
}

/** Both eyelids' closure in a trace entry, 0 (open) .. 1 (closed), from the blink morphs. */
function eyelids(entry) {
  const names = Object.keys(entry.morphs);
  const left = names.find((n) => /eyeBlinkLeft|LeyeClose/i.test(n));
  const right = names.find((n) => /eyeBlinkRight|ReyeClose/i.test(n));
  assert.ok(left && right, `no blink morphs driven: ${names.join(', ')}`);
  return [entry.morphs[left], entry.morphs[right]];
}

async function run(name, query) {
  // A small canvas: software WebGL renders on the CPU, and slow frames delay message events.
  const page = await openAnimator(browser, relay, `${query}&channel=${CHANNEL}&gui=0&background=%23202830`,
    { viewport: { width: 480, height: 360 } });
  // Start the per-frame trace, and sample what each rendered frame applied.
  await page.evaluate(() => {
    window.kamenTrace();
    window.__applied = [];
    const sample = () => {
      const last = window.kamen.last_applied;
      const prev = window.__applied[window.__applied.length - 1];
      if (last && (!prev || prev.seq !== last.seq)) {
        const { morphs, bones } = window.kamen.avatars[0];
        window.__applied.push({ ...last, morphs, bones });
      }
      requestAnimationFrame(sample);
    };
    requestAnimationFrame(sample);
  });
  const records = await track(path.join(work, `${name}.jsonl`));
  const published = records.map((r) => r.params.seq);
  let trace = [];
  for (let i = 0; i < 100 && trace.length < published.length; i += 1) {
    trace = trace.concat(await page.evaluate(() => window.kamenTrace()));
    await sleep(100);
  }
  const applied = await page.evaluate(() => window.__applied);
  const fps = await page.evaluate(() => window.kamen.fps);
  await page.close();

  // Nothing dropped between tracker and page: every published frame, once, in order.
  const received = trace.filter((e) => e.avatar === 0).map((e) => e.seq);
  assert.deepEqual(received, published, 'the page received exactly the frames the tracker published');
  assert.equal(records.length, labels.frames, 'the tracker saw every frame of the clip');
  assert.ok(records.every((r) => r.face), 'a face on every frame');

  const bySeq = new Map(trace.map((e) => [e.seq, e]));
  const jaw = records.map((r) => jawValue(bySeq.get(r.params.seq)));
  const mouthOpen = records.map((r) => r.params.mouth.open);
  const jawCorrelation = pearson(jaw, mouthOpen);
  // What was on screen: the rendered (interpolated) jaw against the newest frame it reached.
  const openBySeq = new Map(records.map((r) => [r.params.seq, r.params.mouth.open]));
  const shown = applied.filter((a) => openBySeq.has(a.seq));
  const renderedCorrelation = pearson(shown.map(jawValue), shown.map((a) => openBySeq.get(a.seq)));

  const closed = new Set(labels.eyes_closed_frames);
  let tp = 0;
  let fp = 0;
  let fn = 0;
  for (const r of records) {
    const [l, rr] = eyelids(bySeq.get(r.params.seq));
    const shut = l > 0.5 && rr > 0.5;
    if (shut && closed.has(r.frame)) tp += 1;
    else if (shut) fp += 1;
    else if (closed.has(r.frame)) fn += 1;
  }
  const blinkF1 = (2 * tp) / (2 * tp + fp + fn);

  const receiveMs = trace.map((e) => (e.received_us - e.t_us) / 1000);
  const appliedMs = applied.map((a) => (a.applied_us - a.t_us) / 1000);
  assert.ok(shown.length >= 10, `only ${shown.length} rendered frames sampled`);
  console.log(JSON.stringify({
    e2e: name, clip: CLIP, frames: records.length, received: received.length,
    jaw_correlation: +jawCorrelation.toFixed(3), rendered_jaw_correlation: +renderedCorrelation.toFixed(3),
    blink_f1: +blinkF1.toFixed(3),
    latency_received_ms: { p50: +percentile(receiveMs, 50).toFixed(1), p99: +percentile(receiveMs, 99).toFixed(1) },
    latency_applied_ms: { p50: +percentile(appliedMs, 50).toFixed(1), p99: +percentile(appliedMs, 99).toFixed(1), frames: appliedMs.length },
    page_fps: +fps.toFixed(1),
  }));
  assert.ok(jawCorrelation >= MIN_JAW_CORRELATION, `${name}: jaw correlation ${jawCorrelation.toFixed(3)} < ${MIN_JAW_CORRELATION}`);
  assert.ok(renderedCorrelation >= MIN_JAW_CORRELATION, `${name}: rendered jaw correlation ${renderedCorrelation.toFixed(3)} < ${MIN_JAW_CORRELATION}`);
  assert.ok(blinkF1 >= MIN_BLINK_F1, `${name}: blink F1 ${blinkF1.toFixed(3)} (tp ${tp}, fp ${fp}, fn ${fn}) < ${MIN_BLINK_F1}`);
}

describe(`GRID ${CLIP} → tracker → relay → animator`, () => {
  test('default avatar (kamen.glb with configs/kamen.json)', () => run('kamen', 'avatar=/avatars/kamen.glb&config=/configs/kamen.json'));
  test('VALID avatar, mapped by name', () => run('valid', 'avatar=/avatars/valid_white_m_1_casual.plain.glb'));
});
