// Shared by kamen's browser tests and the animator benchmark: a real kamen-relay, headless
// Chromium (playwright-core, software WebGL2), a publisher, pixel probes. Builds nothing: it
// expects scripts/build-web.sh and `cargo build --release -p kamen-relay` to have run.

import { spawn, execFileSync } from 'node:child_process';
import { existsSync, mkdtempSync, rmSync } from 'node:fs';
import { createServer } from 'node:net';
import { tmpdir } from 'node:os';
import path from 'node:path';
import { crc32, deflateSync } from 'node:zlib';
import { fileURLToPath } from 'node:url';

import { chromium } from 'playwright-core';

export const ROOT = path.resolve(path.dirname(fileURLToPath(import.meta.url)), '../..');
export const MEDIA = process.env.KAMEN_MEDIA_DIR
  ? path.resolve(process.env.KAMEN_MEDIA_DIR)
  : path.resolve(ROOT, '../shared/media');
export const SAMPLES = '/usr/share/assimp/models/glTF2';
export const AVATAR_DIRS = [
  path.join(ROOT, 'assets/avatars'),
  path.join(MEDIA, 'avatars'),
  path.join(SAMPLES, 'simple_skin'),
  path.join(SAMPLES, 'glTF-Sample-Models/AnimatedMorphCube-glTF'),
];
export const TOKEN = 'kamen-browser-test';

/** A release binary of the workspace: $CARGO_TARGET_DIR/release, else target/release. */
export function binary(name) {
  const dirs = [];
  if (process.env.CARGO_TARGET_DIR) dirs.push(path.resolve(ROOT, process.env.CARGO_TARGET_DIR));
  dirs.push(path.join(ROOT, 'target'));
  for (const dir of dirs) {
    const bin = path.join(dir, 'release', name);
    if (existsSync(bin)) return bin;
  }
  throw new Error(`${name} not found in ${dirs.join(', ')}: run cargo build --release -p ${name}`);
}

export function checkBuilt() {
  const wasm = path.join(ROOT, 'animator-web/dist/kamen_animator_bg.wasm');
  if (!existsSync(wasm)) throw new Error(`${wasm} missing: run scripts/build-web.sh`);
  for (const dir of AVATAR_DIRS) if (!existsSync(dir)) throw new Error(`${dir} missing`);
}

export async function freePort() {
  return new Promise((resolve, reject) => {
    const server = createServer();
    server.once('error', reject);
    server.listen(0, '127.0.0.1', () => {
      const { port } = server.address();
      server.close(() => resolve(port));
    });
  });
}

const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
export { sleep };

/**
 * Starts kamen-relay serving the animator, the test avatars and `configsDir`; `args` are more
 * options (e.g. `['--legacy']`).
 */
export async function startRelay({ port, configsDir, args: extra = [] }) {
  port ??= await freePort();
  const args = ['--port', String(port), '--token', TOKEN,
    '--web-root', path.join(ROOT, 'animator-web/dist'), '--configs', configsDir, ...extra];
  for (const dir of AVATAR_DIRS) args.push('--avatars', dir);
  const child = spawn(binary('kamen-relay'), args, { stdio: ['ignore', 'pipe', 'pipe'] });
  let log = '';
  child.stdout.on('data', (d) => { log += d; });
  child.stderr.on('data', (d) => { log += d; });
  const url = `http://127.0.0.1:${port}`;
  const deadline = Date.now() + 15000;
  for (;;) {
    if (child.exitCode !== null) throw new Error(`kamen-relay exited: ${log}`);
    try {
      const r = await fetch(`${url}/healthz`);
      if (r.ok) break;
    } catch { /* not up yet */ }
    if (Date.now() > deadline) {
      child.kill('SIGKILL');
      throw new Error(`kamen-relay did not start: ${log}`);
    }
    await sleep(100);
  }
  return {
    url, port, child, log: () => log,
    async stop(signal = 'SIGTERM') {
      if (child.exitCode !== null || child.signalCode !== null) return;
      const exited = new Promise((r) => child.once('exit', r));
      child.kill(signal);
      const timer = setTimeout(() => child.kill('SIGKILL'), 5000);
      await exited;
      clearTimeout(timer);
    },
  };
}

export function tempDir(prefix) {
  return mkdtempSync(path.join(tmpdir(), prefix));
}

export function removeDir(dir) {
  rmSync(dir, { recursive: true, force: true });
}

/**
 * Headless Chromium with software WebGL2, on a fresh profile. Always close it: `close()` ends
 * the browser process and removes the profile. `uncapped`: frames as fast as the page makes
 * them, not at the display's 60 Hz (for benchmarks: at the cap, a fast page and a slow one
 * both show 60).
 */
export async function launchBrowser({ phone = false, uncapped = false } = {}) {
  const profile = tempDir('kamen-chromium-');
  // A phone: a 390 × 844 page at 3 device pixels per CSS pixel, driven by touch.
  const device = phone
    ? { viewport: { width: 390, height: 844 }, deviceScaleFactor: 3, isMobile: true, hasTouch: true }
    : { viewport: { width: 960, height: 600 } };
  const context = await chromium.launchPersistentContext(profile, {
    executablePath: '/usr/bin/chromium',
    headless: true,
    timeout: 30000,
    ...device,
    // No --disable-gpu: it turns compositing to software, which reads every WebGL frame back
    // on the page's main thread (70–180 ms a frame here, so the page never answers within
    // 100 ms). With it on, SwiftShader renders in the GPU process as a real GPU would.
    args: ['--headless', '--no-sandbox', '--enable-unsafe-swiftshader',
      '--use-angle=swiftshader', '--disable-quic', '--no-first-run',
      '--disable-background-networking', '--disable-component-update', '--disable-sync',
      '--disable-background-timer-throttling', '--disable-renderer-backgrounding',
      '--disable-backgrounding-occluded-windows',
      ...(uncapped ? ['--disable-frame-rate-limit', '--disable-gpu-vsync'] : [])],
  });
  const browser = {
    async newPage({ viewport } = {}) {
      const page = await context.newPage();
      if (viewport) await page.setViewportSize(viewport);
      return page;
    },
  };
  const close = async () => {
    await context.close().catch(() => {});
    removeDir(profile);
  };
  return { browser, close, profile };
}

/** Opens the animator with the given query; returns the page once every avatar settled. */
export async function openAnimator(browser, relay, query, { viewport, timeout = 60000 } = {}) {
  const page = await browser.newPage({ viewport });
  const logs = [];
  page.on('console', (m) => logs.push(`${m.type()}: ${m.text()}`));
  page.on('pageerror', (e) => logs.push(`pageerror: ${e.message}`));
  page.logs = logs;
  await page.goto(`${relay.url}/?${query}`);
  try {
    await page.waitForFunction(() => window.kamen && window.kamen.ready && window.kamen.frames > 3,
      null, { timeout, polling: 100 });
  } catch (e) {
    throw new Error(`animator did not get ready (${query}): ${e.message}\n${logs.join('\n')}`);
  }
  return page;
}

export const hook = (page) => page.evaluate(() => JSON.parse(JSON.stringify(window.kamen)));

/** Waits until `predicate(window.kamen)` (a function's source evaluated in the page) holds. */
export async function waitHook(page, predicate, arg, timeout = 20000) {
  try {
    await page.waitForFunction(predicate, arg, { timeout, polling: 50 });
  } catch (e) {
    const k = await hook(page);
    throw new Error(`timed out waiting for ${predicate}: ${JSON.stringify(k).slice(0, 1500)}`);
  }
}

/**
 * A publisher on `channel`, from a page of the relay's origin (browser WebSocket). `front` is
 * the animator page, brought back to the front: hidden pages get ~1 animation frame a second.
 */
export async function publisher(browser, relay, channel, front) {
  const page = await socketPage(browser, relay, `/ws/pub/${channel}?token=${TOKEN}`, front);
  let seq = 0;
  return {
    page,
    /** Sends one kamen FaceFrame made of `groups` (head, eyes, mouth, brows, shapes, legacy). */
    async send(groups) {
      seq += 1;
      const frame = { v: 1, seq, t_us: Date.now() * 1000, source: 'browser-test', face: true, ...groups };
      await page.evaluate((text) => window.pub.send(text), JSON.stringify(frame));
      return frame;
    },
    /** Streams the same pose at (at most) 25 fps for `ms`; returns the first and last seq. */
    async stream(groups, ms = 400) {
      const end = Date.now() + ms;
      const first = (await this.send(groups)).seq;
      let last = first;
      while (Date.now() < end) {
        await sleep(40);
        last = (await this.send(groups)).seq;
      }
      return { first, last };
    },
    close: () => page.close().catch(() => {}),
  };
}

/**
 * A publisher on `channel` moving the head and the jaw every 16 ms (for the benchmark and the
 * unthrottled-browser test); returns a function that stops it. The frames are
 * made and sent by the publisher's own page on its timer: a round trip from Node per frame
 * (page.evaluate) cost the machine more CPU than kamen's page spends on a frame, and the
 * three.js page pays nothing like it.
 */
export async function drive(browser, relay, channel, page) {
  const pub = await publisher(browser, relay, channel, page);
  await pub.page.evaluate(() => {
    let seq = 0;
    window.driving = setInterval(() => {
      const s = Math.sin(Date.now() / 240);
      seq += 1;
      window.pub.send(JSON.stringify({
        v: 1, seq, t_us: Date.now() * 1000, source: 'bench', face: true,
        head: { yaw: 0.3 * s, pitch: 0.1 * s, roll: 0, x: 0, y: 0, z: 0 },
        mouth: { open: 0.5 + 0.5 * s, wide: 0, smile_l: 0, smile_r: 0, visemes: { a: 0, i: 0, u: 0, e: 0, o: 0 } },
      }));
    }, 16);
  });
  return async () => {
    await pub.page.evaluate(() => clearInterval(window.driving));
    await pub.close();
  };
}

/** A page of the relay's origin holding `window.pub`, a browser WebSocket open on `path`. */
async function socketPage(browser, relay, path, front) {
  const page = await browser.newPage();
  await page.goto(`${relay.url}/api/avatars`);
  await page.evaluate(async ({ url }) => {
    window.pub = new WebSocket(url);
    await new Promise((ok, fail) => {
      window.pub.onopen = ok;
      window.pub.onerror = () => fail(new Error(`publisher could not connect to ${url}`));
    });
  }, { url: `${relay.url.replace('http', 'ws')}${path}` });
  await front?.bringToFront();
  return page;
}

/**
 * A client of `kamen-relay --legacy`'s `/` sending what the thesis's tracker sent: its ten
 * values as one flat JSON object, in its key order, formatted as Python's `json.dumps`.
 */
export async function thesisPublisher(browser, relay, front) {
  const page = await socketPage(browser, relay, '/', front);
  const KEYS = ['gap', 'rot', 'nod', 'turn', 'blinkR', 'blinkL', 'eye_R_H', 'eye_L_H', 'eye_R_V', 'eye_L_V'];
  const dumps = (values) => `{${KEYS.map((k) => {
    if (typeof values[k] !== 'number') throw new Error(`thesis message without ${k}`);
    return `"${k}": ${Number.isInteger(values[k]) ? values[k].toFixed(1) : values[k]}`;
  }).join(', ')}}`;
  return {
    page,
    /** Sends one message; returns its text. */
    async send(values) {
      const text = dumps(values);
      await page.evaluate((t) => window.pub.send(t), text);
      return text;
    },
    /** Sends the same values at (at most) 25 messages a second for `ms`. */
    async stream(values, ms = 400) {
      const end = Date.now() + ms;
      await this.send(values);
      while (Date.now() < end) {
        await sleep(40);
        await this.send(values);
      }
    },
    close: () => page.close().catch(() => {}),
  };
}

/**
 * Copies the canvas region (CSS px) of the next drawn frame into the page's
 * `window.__snaps[name]` (the canvas does not keep its pixels: kamenCapture reads them right
 * after drawing).
 */
export async function snapshot(page, name, rect) {
  return page.evaluate(async ({ name, rect }) => {
    const frame = await window.kamenCapture();
    const canvas = document.getElementById('kamen-canvas');
    const ratio = frame.width / canvas.clientWidth;
    const [x, y, w, h] = rect ?? [0, 0, canvas.clientWidth, canvas.clientHeight];
    const clamp = (v, hi) => Math.max(0, Math.min(hi, Math.round(v)));
    const x0 = clamp(x * ratio, frame.width - 1);
    const y0 = clamp(y * ratio, frame.height - 1);
    const x1 = Math.max(x0 + 1, clamp((x + w) * ratio, frame.width));
    const y1 = Math.max(y0 + 1, clamp((y + h) * ratio, frame.height));
    const data = new Uint8ClampedArray((x1 - x0) * (y1 - y0) * 4);
    for (let row = y0; row < y1; row += 1) {
      const from = (row * frame.width + x0) * 4;
      data.set(frame.data.subarray(from, from + (x1 - x0) * 4), (row - y0) * (x1 - x0) * 4);
    }
    window.__snaps = window.__snaps || {};
    window.__snaps[name] = data;
    let drawn = 0;
    for (let i = 3; i < data.length; i += 4) if (data[i] > 0) drawn += 1;
    return { pixels: data.length / 4, drawn, fraction: drawn / (data.length / 4) };
  }, { name, rect });
}

/** The whole canvas as drawn, `{ width, height, data }` with RGBA rows, read through kamenCapture. */
export async function canvasPixels(page) {
  const frame = await page.evaluate(async () => {
    const { width, height, data } = await window.kamenCapture();
    let bytes = '';
    for (let i = 0; i < data.length; i += 0x8000) bytes += String.fromCharCode(...data.subarray(i, i + 0x8000));
    return { width, height, data: btoa(bytes) };
  });
  return { ...frame, data: Buffer.from(frame.data, 'base64') };
}

/** Pixels of two equally sized frames that differ by more than 24 in any channel. */
export function differingPixels(a, b) {
  if (a.width !== b.width || a.height !== b.height) throw new Error('frames differ in size');
  let n = 0;
  for (let i = 0; i < a.data.length; i += 4) {
    for (let c = 0; c < 4; c += 1) {
      if (Math.abs(a.data[i + c] - b.data[i + c]) > 24) { n += 1; break; }
    }
  }
  return n;
}

/** Fraction of pixels that changed by more than 24 (any channel) between two snapshots. */
export async function changed(page, a, b) {
  return page.evaluate(({ a, b }) => {
    const p = window.__snaps[a];
    const q = window.__snaps[b];
    if (!p || !q || p.length !== q.length) throw new Error(`snapshots ${a}/${b} differ in size`);
    let n = 0;
    for (let i = 0; i < p.length; i += 4) {
      if (Math.abs(p[i] - q[i]) > 24 || Math.abs(p[i + 1] - q[i + 1]) > 24
        || Math.abs(p[i + 2] - q[i + 2]) > 24 || Math.abs(p[i + 3] - q[i + 3]) > 24) n += 1;
    }
    return n / (p.length / 4);
  }, { a, b });
}

/** Waits for a couple of rendered frames after a state change. */
export async function settle(page, frames = 3) {
  const start = await page.evaluate(() => window.kamen.frames);
  await page.waitForFunction((s) => window.kamen.frames >= s, start + frames, { timeout: 20000, polling: 30 });
}

/** The angle (radians) between two quaternions [x, y, z, w]. */
export function angleBetween(a, b) {
  const dot = Math.abs(a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]);
  return 2 * Math.acos(Math.min(1, dot));
}

export function gitRevision() {
  try {
    return execFileSync('git', ['-C', ROOT, 'rev-parse', '--short', 'HEAD']).toString().trim();
  } catch {
    return 'unknown';
  }
}

/** PNG bytes of a `width`×`height` 8-bit RGBA image whose compressed rows are `idat`. */
export function pngOf(width, height, idat) {
  const chunk = (type, data) => {
    const body = Buffer.concat([Buffer.from(type, 'ascii'), data]);
    const out = Buffer.alloc(body.length + 8);
    out.writeUInt32BE(data.length, 0);
    body.copy(out, 4);
    out.writeUInt32BE(crc32(body), body.length + 4);
    return out;
  };
  const header = Buffer.alloc(13);
  header.writeUInt32BE(width, 0);
  header.writeUInt32BE(height, 4);
  header.set([8, 6, 0, 0, 0], 8); // 8 bits, RGBA
  return Buffer.concat([Buffer.from([137, 80, 78, 71, 13, 10, 26, 10]), chunk('IHDR', header),
    chunk('IDAT', idat), chunk('IEND', Buffer.alloc(0))]);
}

/** An RGBA image as PNG bytes. */
export function png(width, height, rgba) {
  const rows = [];
  for (let y = 0; y < height; y += 1) {
    rows.push(Buffer.from([0]), Buffer.from(rgba.subarray(y * width * 4, (y + 1) * width * 4)));
  }
  return pngOf(width, height, deflateSync(Buffer.concat(rows)));
}

