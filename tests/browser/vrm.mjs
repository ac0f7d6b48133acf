// VRM in kamen-animator against three-vrm in the same headless Chromium: kamen.vrm drawn by
// kamen (MToon, outlines, springs, expressions) and by @pixiv/three-vrm from the same snapshot
// (camera, viewport, lights, every node's rotation, every morph weight) — the mean colour
// difference over the avatar's pixels per case, the images kept in docs/screenshots/; and
// compressed glTF through the page's own decoding (the original VALID files against their
// .plain twins, a Draco copy of kamen.glb against the source, a corrupt file's one-line error).
//
//   node tests/browser/vrm.mjs   (after scripts/build-web.sh and cargo build --release -p kamen-relay)

import assert from 'node:assert/strict';
import { execFileSync } from 'node:child_process';
import { copyFileSync, readFileSync, writeFileSync } from 'node:fs';
import path from 'node:path';
import { after, before, describe, test } from 'node:test';

import {
  MEDIA, ROOT, checkBuilt, hook, launchBrowser, openAnimator, png, publisher, removeDir, settle,
  startRelay, tempDir, waitHook,
} from './lib.mjs';

const SHOTS = path.join(ROOT, 'docs/screenshots');
const MODULES = path.join(ROOT, 'tests/node_modules');
const REFERENCE = path.join(ROOT, 'tests/vrm');
/** Parity floor: mean absolute colour difference over the avatar's pixels, in 0..255 units. */
const PARITY_FLOOR = 8;
const TWIN_FLOOR = 1;

let relay;
let browser;
let closeBrowser;
let scratch;

before(async () => {
  checkBuilt();
  scratch = tempDir('kamen-vrm-');
  // A Draco copy of kamen.glb (glTF-Transform's draco() with draco3dgltf's encoder) and a
  // corrupt copy of a meshopt file, served beside the shared avatars.
  execFileSync('node', [path.join(REFERENCE, 'draco.mjs'), path.join(ROOT, 'assets/avatars/kamen.glb'),
    path.join(scratch, 'kamen_draco.glb')], { cwd: path.join(ROOT, 'tests') });
  writeFileSync(path.join(scratch, 'corrupt_meshopt.glb'), corruptMeshopt(
    readFileSync(path.join(MEDIA, 'avatars/valid_white_m_1_casual.glb'))));
  copyFileSync(path.join(ROOT, 'assets/avatars/kamen.glb'), path.join(scratch, 'kamen_source.glb'));
  writeFileSync(path.join(scratch, 'kamen_features.vrm'), featuresVrm(readFileSync(path.join(ROOT, 'assets/avatars/kamen.vrm'))));
  relay = await startRelay({ configsDir: path.join(ROOT, 'configs'), args: ['--avatars', scratch] });
  ({ browser, close: closeBrowser } = await launchBrowser());
});

after(async () => {
  await closeBrowser?.();
  await relay?.stop();
  if (scratch) removeDir(scratch);
});

/** A meshopt GLB with the compressed bytes of its first compressed view garbled. */
function corruptMeshopt(glb) {
  const out = Buffer.from(glb);
  const jsonLength = out.readUInt32LE(12);
  const json = JSON.parse(out.subarray(20, 20 + jsonLength).toString());
  const binStart = 20 + jsonLength + 8;
  const view = json.bufferViews.find((v) => v.extensions?.EXT_meshopt_compression);
  const ext = view.extensions.EXT_meshopt_compression;
  for (let i = 1; i < ext.byteLength; i += 1) {
    out[binStart + (ext.byteOffset ?? 0) + i] = (i * 131) & 0xff;
  }
  return out;
}

/** Reads a canvas's RGBA pixels in the page (un-premultiplied, as a 2-D copy gives them). */
const READ_CANVAS = `(id) => {
  const canvas = document.getElementById(id);
  const copy = document.createElement('canvas');
  copy.width = canvas.width;
  copy.height = canvas.height;
  const g = copy.getContext('2d');
  g.drawImage(canvas, 0, 0);
  const bytes = g.getImageData(0, 0, canvas.width, canvas.height).data;
  let text = '';
  for (let i = 0; i < bytes.length; i += 0x8000) text += String.fromCharCode(...bytes.subarray(i, i + 0x8000));
  return { width: canvas.width, height: canvas.height, data: btoa(text) };
}`;

function image({ width, height, data }) {
  return { width, height, rgba: Buffer.from(data, 'base64') };
}

/** A canvas's RGBA pixels (`canvasId`: the reference page's, which keeps them) with its size. */
async function pixels(page, canvasId) {
  return image(await page.evaluate(`(${READ_CANVAS})(${JSON.stringify(canvasId)})`));
}

/**
 * kamen's next drawn frame (kamenCapture: its canvas keeps no pixels), un-premultiplied as a
 * 2-D copy of a canvas gives them, so it compares with the reference page's pixels.
 */
const READ_KAMEN = `async () => {
  const frame = await window.kamenCapture();
  const bytes = new Uint8Array(frame.data);
  for (let i = 0; i < bytes.length; i += 4) {
    const a = bytes[i + 3];
    if (a > 0 && a < 255) {
      for (let c = 0; c < 3; c += 1) bytes[i + c] = Math.min(255, Math.round((bytes[i + c] * 255) / a));
    }
  }
  let text = '';
  for (let i = 0; i < bytes.length; i += 0x8000) text += String.fromCharCode(...bytes.subarray(i, i + 0x8000));
  return { width: frame.width, height: frame.height, data: btoa(text), state: window.kamenPose() };
}`;

/** kamen's drawn frame and its snapshot, from the same animation frame. */
async function kamenFrame(page) {
  await page.evaluate(() => window.kamenPose());
  await settle(page, 2);
  // The capture resolves right after the frame is drawn, before another can run.
  const canvas = await page.evaluate(`(${READ_KAMEN})()`);
  const { state } = canvas;
  return { state, image: image(canvas) };
}

/**
 * Mean absolute difference (0..255, over RGB) between two images over the pixels either
 * covers (alpha > 0), with the covered counts and a difference image.
 */
function difference(a, b) {
  assert.equal(a.width, b.width);
  assert.equal(a.height, b.height);
  let sum = 0;
  let covered = 0;
  let onlyA = 0;
  let onlyB = 0;
  const diff = Buffer.alloc(a.rgba.length);
  for (let i = 0; i < a.rgba.length; i += 4) {
    const [ca, cb] = [a.rgba[i + 3] > 0, b.rgba[i + 3] > 0];
    if (!ca && !cb) continue;
    covered += 1;
    onlyA += ca && !cb;
    onlyB += cb && !ca;
    let d = 0;
    for (let c = 0; c < 3; c += 1) {
      const x = ca ? a.rgba[i + c] : 0;
      const y = cb ? b.rgba[i + c] : 0;
      d += Math.abs(x - y);
    }
    sum += d / 3;
    const v = Math.min(255, (d / 3) * 4);
    diff.set([v, v, v, 255], i);
  }
  return { mean: covered ? sum / covered : 0, covered, onlyA, onlyB, diff };
}

/** The `[x, y, w, h]` region of an image, enlarged `zoom` times (nearest neighbour), on white. */
function crop(image, [x, y, w, h], zoom = 2) {
  [x, y, w, h] = [x, y, w, h].map(Math.round);
  const out = Buffer.alloc(w * zoom * h * zoom * 4);
  for (let j = 0; j < h * zoom; j += 1) {
    for (let i = 0; i < w * zoom; i += 1) {
      const sx = Math.min(image.width - 1, Math.max(0, x + Math.floor(i / zoom)));
      const sy = Math.min(image.height - 1, Math.max(0, y + Math.floor(j / zoom)));
      const from = (sy * image.width + sx) * 4;
      const a = image.rgba[from + 3] / 255;
      const to = (j * w * zoom + i) * 4;
      for (let c = 0; c < 3; c += 1) out[to + c] = Math.round(image.rgba[from + c] * a + 255 * (1 - a));
      out[to + 3] = 255;
    }
  }
  return { width: w * zoom, height: h * zoom, rgba: out };
}

/** Whether pixel `p` of two images is covered alike and within 24/255 per channel. */
function same(a, b, p) {
  const i = p * 4;
  return (a.rgba[i + 3] > 0) === (b.rgba[i + 3] > 0) && [0, 1, 2].every((c) => Math.abs(a.rgba[i + c] - b.rgba[i + c]) <= 24);
}

/** Pixels where `image` differs from `bare` (the same frame without outlines) by over 24/255. */
function outlinePixels(image, bare) {
  const hits = new Set();
  for (let i = 0; i < image.rgba.length; i += 4) {
    const [a, b] = [image.rgba[i + 3] > 0, bare.rgba[i + 3] > 0];
    const d = Math.max(...[0, 1, 2].map((c) => Math.abs((a ? image.rgba[i + c] : 0) - (b ? bare.rgba[i + c] : 0))));
    if (a !== b || d > 24) hits.add(i / 4);
  }
  return hits;
}

async function referencePage(viewport) {
  const page = await browser.newPage({ viewport });
  const logs = [];
  page.on('console', (m) => logs.push(`${m.type()}: ${m.text()}`));
  page.on('pageerror', (e) => logs.push(`pageerror: ${e.message}`));
  // The reference page and three.js / three-vrm from tests/node_modules, on the relay's origin.
  await page.route(`${relay.url}/three-vrm/**`, (route) => {
    const rest = new URL(route.request().url()).pathname.replace(/^\/three-vrm\//, '');
    const file = rest.startsWith('modules/') ? path.join(MODULES, rest.slice('modules/'.length)) : path.join(REFERENCE, rest);
    const type = file.endsWith('.html') ? 'text/html' : 'text/javascript';
    route.fulfill({ body: readFileSync(file), contentType: type });
  });
  await page.goto(`${relay.url}/three-vrm/reference.html`);
  await page.waitForFunction(() => window.referenceReady, null, { timeout: 30000 });
  page.logs = logs;
  return page;
}

const NEUTRAL = {
  head: { yaw: 0, pitch: 0, roll: 0, x: 0, y: 0, z: 0 },
  eyes: { blink_l: 0, blink_r: 0, gaze_l: [0, 0], gaze_r: [0, 0] },
  mouth: { open: 0, wide: 0, smile_l: 0, smile_r: 0, visemes: { a: 0, i: 0, u: 0, e: 0, o: 0 } },
  brows: { up_l: 0, up_r: 0 },
  shapes: { jawOpen: 0 },
};

/**
 * Draws each `[name, pose, until]` case of `file` in kamen and in three-vrm from kamen's snapshot
 * and checks the parity and the outlines; returns kamen's hook after the last case.
 */
async function parityRun(file, cases, viewport) {
  const channel = `vrm-parity-${file}`;
  const page = await openAnimator(browser, relay, `avatar=/avatars/${file}&gui=0&background=transparent&channel=${channel}`, { viewport });
  // Compared as a viewer sees it, with the levels of detail the loader worker sends after the
  // first frame (not racing them).
  await waitHook(page, () => window.kamen.levels >= 1, null, 60000);
  const pub = await publisher(browser, relay, channel, page);
  const reference = await referencePage(viewport);
  try {
    const k = await hook(page);
    assert.deepEqual(k.errors, [], page.logs.join('\n'));
    assert.equal(k.avatars[0].format, 'VRM 1.0');
    const loaded = await reference.evaluate((url) => window.reference.load(url), `/avatars/${file}`);
    assert.ok(loaded.materials >= 11, `three-vrm MToon materials: ${JSON.stringify(loaded)} ${reference.logs.join('\n')}`);
    await waitHook(page, () => window.kamen.connected);
    for (const [name, pose, until] of cases) {
      // Frames for 1.5 s: the pose reached and the hair's swing settled.
      await pub.stream(pose, 1500);
      await waitHook(page, until);
      const frame = await kamenFrame(page);
      await reference.evaluate((state) => window.reference.draw(state), frame.state);
      const theirs = await pixels(reference, 'reference');
      const d = difference(frame.image, theirs);
      // Outline pixels: where three-vrm's frame changes when its outlines are hidden. kamen's
      // frame must show the same there (its outlines, in their colour), and differ from the
      // outline-less frame about as often.
      await reference.evaluate((state) => window.reference.draw(state, 0, { outlines: false }), frame.state);
      const bare = await pixels(reference, 'reference');
      const [three, mine] = [outlinePixels(theirs, bare), outlinePixels(frame.image, bare)];
      const shared = [...three].filter((p) => mine.has(p) && same(frame.image, theirs, p)).length;
      const result = { mean: d.mean, covered: d.covered, only_kamen: d.onlyA, only_three_vrm: d.onlyB,
        outline_kamen: mine.size, outline_three_vrm: three.size, outline_shared: shared };
      const head = (await hook(page)).avatars[0].head_rect;
      const region = [head[0] - head[2] * 0.4, head[1] - head[3] * 0.25, head[2] * 1.8, head[3] * 1.6];
      for (const [suffix, image] of [['kamen', frame.image], ['three-vrm', theirs], ['difference', { ...frame.image, rgba: d.diff }]]) {
        const shot = crop(image, region);
        writeFileSync(path.join(SHOTS, `vrm-${name}-${suffix}.png`), png(shot.width, shot.height, shot.rgba));
      }
      console.log(JSON.stringify({ parity: name, file, ...result, floor: PARITY_FLOOR }));
      assert.ok(d.covered > 20000, `${name}: the avatar covers ${d.covered} pixels`);
      assert.ok(d.mean <= PARITY_FLOOR, `${name}: mean difference ${d.mean.toFixed(2)}/255 over ${d.covered} pixels`);
      // The outlines (hair, mask, hoodie, drawstrings): drawn by both, in the same places.
      assert.ok(three.size > 1000, `${name}: three-vrm's outlines cover ${three.size} px`);
      assert.ok(shared >= 0.9 * three.size && mine.size <= 1.25 * three.size,
        `${name}: outlines ${mine.size} px, three-vrm's ${three.size}, shared ${shared}`);
    }
    return await hook(page);
  } finally {
    await reference.close();
    await pub.close();
    await page.close();
  }
}

/** A GLB with its JSON chunk replaced by `edit(json)`'s result (the binary chunk kept). */
function withJson(glb, edit) {
  const jsonLength = glb.readUInt32LE(12);
  const json = edit(JSON.parse(glb.subarray(20, 20 + jsonLength).toString()));
  let text = Buffer.from(JSON.stringify(json));
  text = Buffer.concat([text, Buffer.alloc((4 - (text.length % 4)) % 4, 0x20)]);
  const bin = glb.subarray(20 + jsonLength);
  const header = Buffer.alloc(20);
  header.write('glTF', 0);
  header.writeUInt32LE(2, 4);
  header.writeUInt32LE(20 + text.length + bin.length, 8);
  header.writeUInt32LE(text.length, 12);
  header.write('JSON', 16);
  return Buffer.concat([header, text, bin]);
}

/**
 * kamen.vrm with every MToon feature its own materials leave unused, and without its ARKit
 * expressions (so the presets, with their overrides, are driven): MatCap, UV scroll and
 * rotation under a mask texture with a repeating sampler and an outline width texture on the
 * hair; emission (with KHR_materials_emissive_strength), a rim multiply texture and a shading
 * shift texture on the skin; a rim with lighting mix and a screen-width, lighting-mixed
 * outline on the hoodie; a blended, double-sided, z-writing, normal-mapped mask in a later
 * render queue; cut-out accents; colour and texture transform binds on `happy`.
 */
function featuresVrm(glb) {
  return withJson(glb, (json) => {
    const mtoon = (name) => json.materials.find((m) => m.name === name).extensions.VRMC_materials_mtoon;
    const material = (name) => json.materials.find((m) => m.name === name);
    json.samplers.push({ magFilter: 9729, minFilter: 9987, wrapS: 10497, wrapT: 10497 });
    json.textures.push({ name: 'HairRepeat', sampler: json.samplers.length - 1, source: 2 });
    const repeat = json.textures.length - 1;
    material('Hair').pbrMetallicRoughness.baseColorTexture = { index: repeat };
    Object.assign(mtoon('Hair'), {
      shadeMultiplyTexture: { index: repeat },
      matcapTexture: { index: 1 }, matcapFactor: [0.5, 0.45, 0.4],
      uvAnimationMaskTexture: { index: 3 },
      uvAnimationScrollXSpeedFactor: 0.05, uvAnimationScrollYSpeedFactor: -0.03, uvAnimationRotationSpeedFactor: 0.1,
      outlineWidthMultiplyTexture: { index: 3 },
    });
    material('Skin').emissiveFactor = [0.06, 0.02, 0.0];
    material('Skin').extensions = { ...material('Skin').extensions, KHR_materials_emissive_strength: { emissiveStrength: 2 } };
    json.extensionsUsed.push('KHR_materials_emissive_strength');
    // (Not on the hair: three-vrm leaves a shading shift texture out of texture transform
    // binds, which kamen applies to every TEXCOORD_0 texture, as the bind is defined.)
    Object.assign(mtoon('Skin'), {
      parametricRimColorFactor: [0.5, 0.3, 0.3], rimMultiplyTexture: { index: 0 }, parametricRimFresnelPowerFactor: 3,
      shadingShiftTexture: { index: 3, scale: 0.4 },
    });
    Object.assign(mtoon('Hoodie'), {
      parametricRimColorFactor: [0.5, 0.25, 0.1], rimLightingMixFactor: 0.3, parametricRimFresnelPowerFactor: 2.5,
      parametricRimLiftFactor: 0.15,
      outlineWidthMode: 'screenCoordinates', outlineWidthFactor: 0.006, outlineLightingMixFactor: 0.5,
      outlineColorFactor: [0.4, 0.1, 0.1],
    });
    Object.assign(material('FoxMask'), { alphaMode: 'BLEND', doubleSided: true, normalTexture: { index: 2, scale: 0.6 } });
    material('FoxMask').pbrMetallicRoughness.baseColorFactor = [1, 1, 1, 0.55];
    Object.assign(mtoon('FoxMask'), { transparentWithZWrite: true, renderQueueOffsetNumber: 2 });
    Object.assign(material('Accent'), { alphaMode: 'MASK', alphaCutoff: 0.5 });
    material('Accent').pbrMetallicRoughness.baseColorFactor[3] = 0.3;
    const vrm = json.extensions.VRMC_vrm;
    vrm.expressions.custom = {};
    // happy (driven by the smiles) also tints the hair, greens the hoodie's rim and shade and
    // moves the hair's and the mask's textures. Only materials of one primitive each: three-vrm
    // applies a bind once per mesh using its material (twice for the skin, on the face and the
    // neck), the specification and kamen once.
    const index = (name) => json.materials.findIndex((m) => m.name === name);
    Object.assign(vrm.expressions.preset.happy, {
      materialColorBinds: [
        { material: index('Hair'), type: 'color', targetValue: [1, 0.6, 0.7, 1] },
        { material: index('Hoodie'), type: 'rimColor', targetValue: [0.1, 0.8, 0.2, 1] },
        { material: index('Hoodie'), type: 'shadeColor', targetValue: [0.05, 0.3, 0.1, 1] },
      ],
      textureTransformBinds: [
        { material: index('Hair'), offset: [0.08, 0.03], scale: [1.2, 1] },
        { material: index('FoxMask'), offset: [0.05, 0], scale: [1, 1.1] },
      ],
    });
    return json;
  });
}

describe('VRM drawn by kamen as three-vrm draws it', () => {
  const viewport = { width: 960, height: 600 };

  test('kamen.vrm: neutral, expressions, head turned — parity and outlines', async () => {
    const k = await parityRun('kamen.vrm', [
      ['neutral', NEUTRAL, () => window.kamen.last_applied !== null],
      ['expressions', {
        ...NEUTRAL,
        shapes: { jawOpen: 0.45, mouthSmileLeft: 0.8, mouthSmileRight: 0.8, eyeBlinkRight: 1, browInnerUp: 0.6, cheekSquintLeft: 0.5 },
      }, () => window.kamen.avatars[0].expressions.eyeBlinkRight > 0.99],
      ['head-turned', {
        ...NEUTRAL,
        head: { ...NEUTRAL.head, yaw: 0.55, pitch: 0.15, roll: -0.1 },
        eyes: { ...NEUTRAL.eyes, gaze_l: [0.6, 0.2], gaze_r: [0.6, 0.2] },
      }, () => window.kamen.avatars[0].gaze?.[0] > 17],
    ], viewport);
    // The lookAt's yaw: 0.6 of the 30° input range maps onto the 20° output range.
    assert.ok(Math.abs(k.avatars[0].gaze[0] - 18) < 0.01, `gaze ${k.avatars[0].gaze}`);
  });

  test('MToon features, alpha modes and render queues; presets reported after overrides', async () => {
    const k = await parityRun('kamen_features.vrm', [
      ['features', {
        ...NEUTRAL,
        head: { ...NEUTRAL.head, yaw: -0.3, pitch: -0.1 },
        eyes: { ...NEUTRAL.eyes, blink_l: 1, blink_r: 1 },
        mouth: { ...NEUTRAL.mouth, smile_l: 0.6, smile_r: 0.6 },
        shapes: { eyeWideLeft: 1, eyeWideRight: 1, eyeBlinkLeft: 1, eyeBlinkRight: 1 },
      }, () => window.kamen.avatars[0].expressions.surprised > 0.99],
    ], viewport);
    // surprised blocks the blinks (overrideBlink "block"): driven to 1, reported and drawn 0.
    const e = k.avatars[0].expressions;
    assert.ok(e.blinkLeft === 0 && e.blinkRight === 0 && e.surprised > 0.99 && e.happy > 0.5, JSON.stringify(e));
  });

  test('the hair swings when the head turns, and comes back', async () => {
    const channel = 'vrm-springs';
    const page = await openAnimator(browser, relay, `avatar=/avatars/kamen.vrm&gui=0&background=transparent&channel=${channel}`, { viewport });
    const pub = await publisher(browser, relay, channel, page);
    try {
      await waitHook(page, () => window.kamen.connected);
      const file = glbJson(readFileSync(path.join(ROOT, 'assets/avatars/kamen.vrm')));
      const springs = file.extensions.VRMC_springBone.springs;
      const joints = springs.flatMap((s) => s.joints.map((j) => j.node));
      await page.evaluate(() => window.kamenPose());
      await pub.stream(NEUTRAL, 1500);
      const rest = (await page.evaluate(() => window.kamenPose())).avatars[0].rotations;
      // Every drawn frame's spring-joint rotations (local: the head's turn itself is not in
      // them) while the head turns by 0.6 rad and holds still for 2.5 s.
      const recording = page.evaluate(async ([ms, nodes]) => {
        const out = [];
        const end = performance.now() + ms;
        while (performance.now() < end) {
          await new Promise((r) => requestAnimationFrame(r));
          const r = window.kamenPose().avatars[0].rotations;
          out.push(nodes.map((n) => r[n]));
        }
        return out;
      }, [3000, joints]);
      await pub.stream({ ...NEUTRAL, head: { ...NEUTRAL.head, yaw: 0.6 } }, 3000);
      const frames = await recording;
      const off = (q, n) => 2 * Math.acos(Math.min(1, Math.abs(q[0] * rest[n][0] + q[1] * rest[n][1] + q[2] * rest[n][2] + q[3] * rest[n][3])));
      const swing = joints.map((n, j) => Math.max(...frames.map((f) => off(f[j], n))));
      const last = frames[frames.length - 1];
      const settled = joints.map((n, j) => off(last[j], n));
      // The largest swing along each spring's chain, degrees.
      let at = 0;
      const chains = springs.map((s) => {
        const chain = swing.slice(at, at + s.joints.length);
        at += s.joints.length;
        return [s.name, Math.max(...chain) * 180 / Math.PI];
      });
      console.log(JSON.stringify({ springs: { frames: frames.length, joints: joints.length, chains: Object.fromEntries(chains.map(([n, d]) => [n, +d.toFixed(1)])), max_left_deg: Math.max(...settled) * 180 / Math.PI } }));
      assert.ok(frames.length >= 5, `${frames.length} frames recorded`);
      // The locks hang from the head and swing; the ahoge points along the turn's axis and the
      // drawstrings hang from the chest, which did not move.
      for (const [name, degrees] of chains) {
        if (/^(Fringe|SideLock)/.test(name)) assert.ok(degrees > 3, `${name} swung ${degrees.toFixed(1)}° at most`);
        if (/^Drawstring/.test(name)) assert.ok(degrees < 1, `${name} swung ${degrees.toFixed(1)}°`);
      }
      // A yaw leaves gravity where it was in the head's frame: the hair settles back.
      assert.ok(Math.max(...settled) < 0.035, `still ${(Math.max(...settled) * 57.3).toFixed(1)}° off after 2.5 s`);
    } finally {
      await pub.close();
      await page.close();
    }
  });
});

/** A GLB's JSON chunk. */
function glbJson(glb) {
  return JSON.parse(glb.subarray(20, 20 + glb.readUInt32LE(12)).toString());
}

describe('compressed glTF in the page', () => {
  const viewport = { width: 640, height: 480 };
  async function render(avatar) {
    const page = await openAnimator(browser, relay, `avatar=/avatars/${avatar}&gui=0&background=transparent&channel=still`, { viewport });
    try {
      const k = await hook(page);
      assert.deepEqual(k.errors, [], `${avatar}: ${page.logs.join('\n')}`);
      await waitHook(page, () => window.kamen.levels >= 1, null, 60000);
      await settle(page, 3);
      return image(await page.evaluate(`(${READ_KAMEN})()`));
    } finally {
      await page.close();
    }
  }

  for (const name of ['valid_white_m_1_casual', 'valid_asian_f_1_default']) {
    test(`${name}.glb (meshopt, quantized) renders as its .plain twin`, async () => {
      const [compressed, plain] = [await render(`${name}.glb`), await render(`${name}.plain.glb`)];
      const d = difference(compressed, plain);
      console.log(JSON.stringify({ twin: name, mean: d.mean, covered: d.covered, floor: TWIN_FLOOR }));
      assert.ok(d.covered > 5000, `covered ${d.covered}`);
      assert.ok(d.mean <= TWIN_FLOOR, `${name}: ${d.mean.toFixed(3)}/255 apart over ${d.covered} pixels`);
    });
  }

  test('a Draco copy of kamen.glb renders as its source', async () => {
    const [draco, source] = [await render('kamen_draco.glb'), await render('kamen_source.glb')];
    const d = difference(draco, source);
    console.log(JSON.stringify({ draco: 'kamen.glb', mean: d.mean, covered: d.covered, floor: TWIN_FLOOR }));
    assert.ok(d.covered > 5000);
    assert.ok(d.mean <= TWIN_FLOOR, `${d.mean.toFixed(3)}/255 apart over ${d.covered} pixels`);
  });

  test('a corrupt compressed buffer is one clear line on the page, and the page goes on', async () => {
    const page = await openAnimator(browser, relay, 'avatar=/avatars/corrupt_meshopt.glb&gui=0&background=transparent', { viewport });
    try {
      const box = page.locator('#kamen-errors');
      await box.waitFor({ state: 'visible', timeout: 20000 });
      const text = (await box.textContent()).trim();
      assert.equal(text.split('\n').length, 1, text);
      assert.match(text, /corrupt_meshopt\.glb: cannot decode buffer view \d+'s EXT_meshopt_compression data/);
      const frames = (await hook(page)).frames;
      await settle(page, 5);
      assert.ok((await hook(page)).frames > frames, 'still animating');
    } finally {
      await page.close();
    }
  });
});
