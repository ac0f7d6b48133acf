// kamen-animator in headless Chromium against a real kamen-relay, driven by real websocket
// frames. Run: node tests/browser/run.mjs (after scripts/build-web.sh and
// cargo build --release -p kamen-relay). Screenshots go to docs/screenshots/.

import assert from 'node:assert/strict';
import { copyFileSync, readdirSync, writeFileSync } from 'node:fs';
import path from 'node:path';
import { after, before, describe, test } from 'node:test';

import {
  ROOT, angleBetween, changed, checkBuilt, hook, launchBrowser, openAnimator, png, publisher,
  removeDir, settle, sleep, snapshot, startRelay, tempDir, thesisPublisher, waitHook,
} from './lib.mjs';

const SHOTS = path.join(ROOT, 'docs/screenshots');
const VALID = 'valid_white_m_1_casual.plain.glb';
const BG = 'background=%23202830';

let relay;
let browser;
let closeBrowser;
let configs;

// The thesis's own format, for the VALID avatar: head from legacy nod/turn/rot, eyes from the
// eye ratios (multipliers in the spirit of the thesis: degrees → radians for the head).
const THESIS_CONFIG = {
  bones: {
    bone_jaw: null,
    bone_head: 'Head',
    bone_eye_L: 'LeftEye',
    bone_eye_R: 'RightEye',
    bone_eyelid_L: null,
    bone_eyelid_R: null,
    multipliers: { jaw: 0, head_rot: 1.0, head_nod: 0.0174533, head_turn: 0.0174533,
      eye_L_V: 0.5, eye_L_H: 0.5, eye_R_V: 0.5, eye_R_H: 0.5 },
    offsets: { head_rot: 0, head_nod: 0, head_turn: 0, eye_L_V: -0.25, eye_L_H: -0.25,
      eye_R_V: -0.25, eye_R_H: -0.25 },
    axis: { eye_H: 'y', eye_V: 'x' },
  },
  scale_factor: 1.0,
  camera_position: { x: 0, y: 1.65, z: 0.6 },
  camera_offsetY: 0.0,
};

before(async () => {
  checkBuilt();
  configs = tempDir('kamen-configs-');
  // The project's own configs (kamen.json for the default avatar) beside the tests' ones.
  for (const f of readdirSync(path.join(ROOT, 'configs')).filter((n) => n.endsWith('.json'))) {
    copyFileSync(path.join(ROOT, 'configs', f), path.join(configs, f));
  }
  writeFileSync(path.join(configs, 'valid_white_m_1_casual.thesis.json'), JSON.stringify(THESIS_CONFIG));
  writeFileSync(path.join(configs, 'broken.json'), '{"kamen_config": 1, "bones": [{"node": "Head", "from": "head.wobble", "axis": "y"}]}');
  relay = await startRelay({ configsDir: configs });
  ({ browser, close: closeBrowser } = await launchBrowser());
});

after(async () => {
  await closeBrowser?.();
  await relay?.stop();
  if (configs) removeDir(configs);
});

describe('avatars load and render', () => {
  const avatars = [
    'valid_white_m_1_casual.plain.glb', 'valid_asian_f_1_default.plain.glb', 'robot_expressive.glb',
    'cryptovoxels.vrm', 'simple_skin.gltf', 'AnimatedMorphCube.gltf',
  ];
  for (const name of avatars) {
    test(name, async () => {
      const page = await openAnimator(browser, relay, `avatar=/avatars/${name}&gui=0&${BG}&channel=load`);
      try {
        const k = await hook(page);
        assert.deepEqual(k.errors, [], page.logs.join('\n'));
        assert.equal(k.avatars[0].loaded, true);
        const whole = await snapshot(page, 'all');
        assert.ok(whole.fraction > 0.01, `canvas nearly blank: ${whole.fraction}`);
        const head = await snapshot(page, 'head', k.avatars[0].head_rect);
        assert.ok(head.fraction > 0.2, `head region nearly empty: ${JSON.stringify(head)} ${k.avatars[0].head_rect}`);
      } finally {
        await page.close();
      }
    });
  }

  test('unlit MASK materials cut out and KHR_texture_transform moves the texture', async () => {
    // Two quads built here: the left half of their texture opaque red, the right half green
    // with alpha 0. Unlit: pure red. MASK: the green half is discarded (the canvas stays clear
    // there: the page's background is CSS).
    // The second scales u by 0.5 (KHR_texture_transform), so it reads the red half only.
    const dir = tempDir('kamen-quads-');
    writeFileSync(path.join(dir, 'quad.gltf'), quadGltf(null));
    writeFileSync(path.join(dir, 'quad_transform.gltf'), quadGltf({ scale: [0.5, 1] }));
    const own = await startRelay({ configsDir: configs, args: ['--avatars', dir] });
    try {
      const colours = async (name) => {
        const page = await openAnimator(browser, own, `avatar=/avatars/${name}&gui=0&background=transparent`);
        try {
          const k = await hook(page);
          assert.deepEqual(k.errors, [], page.logs.join('\n'));
          await settle(page);
          await snapshot(page, 'quad');
          return await page.evaluate(() => {
            const d = window.__snaps.quad;
            const n = { red: 0, green: 0, clear: 0, other: 0 };
            for (let i = 0; i < d.length; i += 4) {
              const [r, g, b, a] = [d[i], d[i + 1], d[i + 2], d[i + 3]];
              if (a < 10) n.clear += 1;
              else if (r > 230 && g < 30 && b < 30) n.red += 1;
              else if (g > 150 && r < 100) n.green += 1;
              else n.other += 1;
            }
            return n;
          });
        } finally {
          await page.close();
        }
      };
      const plain = await colours('quad.gltf');
      const moved = await colours('quad_transform.gltf');
      assert.ok(plain.green < plain.red * 0.01, `the alpha-0 half is discarded: ${JSON.stringify(plain)}`);
      assert.ok(plain.red > 1000 && plain.clear > plain.red, `half a quad of pure red: ${JSON.stringify(plain)}`);
      assert.ok(moved.red > plain.red * 1.7, `the whole quad reads red: ${JSON.stringify(moved)} vs ${JSON.stringify(plain)}`);
      assert.ok(moved.green < moved.red * 0.01, JSON.stringify(moved));
    } finally {
      await own.stop();
      removeDir(dir);
    }
  });

  test('a file requiring an extension kamen lacks names it on the page', async () => {
    const dir = tempDir('kamen-unsupported-');
    const gltf = JSON.parse(quadGltf(null));
    gltf.extensionsUsed.push('EXT_example_unsupported');
    gltf.extensionsRequired = ['EXT_example_unsupported'];
    writeFileSync(path.join(dir, 'needs_more.gltf'), JSON.stringify(gltf));
    const own = await startRelay({ configsDir: configs, args: ['--avatars', dir] });
    const page = await openAnimator(browser, own, `avatar=/avatars/needs_more.gltf&gui=0&${BG}`);
    try {
      const box = page.locator('#kamen-errors');
      await box.waitFor({ state: 'visible', timeout: 10000 });
      const text = await box.textContent();
      assert.match(text, /needs_more\.gltf: unsupported required glTF extension: EXT_example_unsupported/);
      assert.match(text, /kamen supports .*KHR_mesh_quantization/, 'the supported ones are listed');
    } finally {
      await page.close();
      await own.stop();
      removeDir(dir);
    }
  });

  test('a bad config is reported, naming the problem', async () => {
    const page = await openAnimator(browser, relay, `avatar=/avatars/${VALID}&config=/configs/broken.json&gui=0`);
    try {
      const text = await page.locator('#kamen-errors').textContent();
      assert.match(text, /head\.wobble/);
    } finally {
      await page.close();
    }
  });
});

/**
 * Streams `pose`, waits for `until(kamen, arg)`, then snapshots `rect` (the neutral head
 * region) and returns the hook and the fraction of it that changed from the `neutral` snapshot.
 */
async function poseChanges(page, pub, pose, until, label, rect, arg) {
  const sent = await pub.stream(pose, 300);
  await waitHook(page, until, arg);
  await settle(page);
  const k = await hook(page);
  await snapshot(page, label, rect);
  const fraction = await changed(page, 'neutral', label);
  return { k, fraction, sent };
}

const NEUTRAL = {
  head: { yaw: 0, pitch: 0, roll: 0, x: 0, y: 0, z: 0 },
  eyes: { blink_l: 0, blink_r: 0, gaze_l: [0, 0], gaze_r: [0, 0] },
  mouth: { open: 0, wide: 0, smile_l: 0, smile_r: 0, visemes: { a: 0, i: 0, u: 0, e: 0, o: 0 } },
  brows: { up_l: 0, up_r: 0 },
  // A tracker sends its whole set every frame; an absent group holds its last values.
  shapes: { jawOpen: 0 },
};

/** Opens `avatar` on `channel` with a publisher, streams the neutral pose, snapshots the head. */
async function neutralStart(avatar, channel) {
  const page = await openAnimator(browser, relay, `avatar=/avatars/${avatar}&gui=0&${BG}&channel=${channel}`);
  const pub = await publisher(browser, relay, channel, page);
  await waitHook(page, () => window.kamen.connected);
  await pub.stream(NEUTRAL, 300);
  await waitHook(page, () => window.kamen.last_applied !== null);
  await settle(page);
  const neutral = await hook(page);
  const rect = neutral.avatars[0].head_rect;
  await snapshot(page, 'neutral', rect);
  return { page, pub, neutral, rect };
}

describe('frames drive bones, morphs and pixels', () => {
  test(`${VALID}: jaw open, blink and head yaw`, async () => {
    const channel = 'drive-valid';
    const { page, pub, neutral, rect } = await neutralStart(VALID, channel);
    try {
      await page.screenshot({ path: path.join(SHOTS, 'valid-neutral.png') });

      await page.evaluate(() => window.kamenTrace()); // starts the per-frame trace
      const open = await poseChanges(page, pub,
        { ...NEUTRAL, mouth: { ...NEUTRAL.mouth, open: 1 }, shapes: { jawOpen: 1 } },
        () => window.kamen.avatars[0].morphs['h_expressions.MouthOpen_h'] > 0.99, 'open', rect);
      // Every frame sent arrived and was mapped, in order, whatever the render rate.
      const trace = await page.evaluate(() => window.kamenTrace());
      const seqs = trace.map((e) => e.seq);
      const expected = Array.from({ length: open.sent.last - open.sent.first + 1 }, (_, i) => open.sent.first + i);
      assert.deepEqual(seqs, expected, 'every frame arrived, in order');
      assert.equal(trace.at(-1).morphs['h_expressions.MouthOpen_h'], 1);
      assert.ok(open.fraction > 0.01, `jaw open changed ${open.fraction} of the head region`);
      await page.screenshot({ path: path.join(SHOTS, 'valid-mouth-open.png') });

      const blink = await poseChanges(page, pub,
        { ...NEUTRAL, eyes: { ...NEUTRAL.eyes, blink_l: 1, blink_r: 1 } },
        () => window.kamen.avatars[0].morphs['h_expressions.LeyeClose_h'] > 0.99
          && window.kamen.avatars[0].morphs['h_expressions.MouthOpen_h'] < 0.01, 'blink', rect);
      assert.equal(blink.k.avatars[0].morphs['h_expressions.ReyeClose_h'], 1);
      assert.ok(blink.fraction > 0.002, `blink changed ${blink.fraction} of the head region`);
      await page.screenshot({ path: path.join(SHOTS, 'valid-eyes-closed.png') });

      const yaw = await poseChanges(page, pub,
        { ...NEUTRAL, head: { ...NEUTRAL.head, yaw: 0.5 } },
        () => window.kamen.avatars[0].morphs['h_expressions.LeyeClose_h'] < 0.01, 'yaw', rect);
      const turned = angleBetween(yaw.k.avatars[0].bones.Head, neutral.avatars[0].bones.Head);
      // Neck and head share the yaw (35 % / 65 %).
      assert.ok(turned > 0.25 && turned < 0.4, `head bone turned ${turned} rad`);
      assert.ok(yaw.fraction > 0.05, `head yaw changed ${yaw.fraction} of the head region`);
      await page.screenshot({ path: path.join(SHOTS, 'valid-head-turned.png') });
      assert.ok(yaw.k.latency_ms !== null && yaw.k.latency_ms < 1000, `latency ${yaw.k.latency_ms}`);
    } finally {
      await pub.close();
      await page.close();
    }
  });

  for (const [name, bone, morph] of [
    ['robot_expressive.glb', 'Head', 'Surprised'],
    ['cryptovoxels.vrm', 'Head', null],
  ]) {
    test(`${name}: head yaw${morph ? ' and mouth' : ''}`, async () => {
      const channel = `drive-${name.split('.')[0]}`;
      const { page, pub, neutral, rect } = await neutralStart(name, channel);
      try {
        const yaw = await poseChanges(page, pub, { ...NEUTRAL, head: { ...NEUTRAL.head, yaw: 0.6 } },
          (b) => {
            const q = window.kamen.avatars[0].bones[b];
            return q && Math.abs(q[0]) + Math.abs(q[1]) + Math.abs(q[2]) > 0.1;
          }, 'yaw', rect, bone);
        assert.ok(angleBetween(yaw.k.avatars[0].bones[bone], neutral.avatars[0].bones[bone]) > 0.3);
        assert.ok(yaw.fraction > 0.05, `head yaw changed ${yaw.fraction} of the head region`);
        if (morph) {
          const open = await poseChanges(page, pub, { ...NEUTRAL, mouth: { ...NEUTRAL.mouth, open: 1 } },
            (m) => window.kamen.avatars[0].morphs[m] > 0.99, 'open', rect, morph);
          assert.ok(open.fraction > 0.005, `mouth changed ${open.fraction}`);
        }
      } finally {
        await pub.close();
        await page.close();
      }
    });
  }
});

/** three.js's XYZ Euler angles of a quaternion [x, y, z, w] (away from gimbal lock). */
function eulerXYZ([x, y, z, w]) {
  const m11 = 1 - 2 * (y * y + z * z);
  const m12 = 2 * (x * y - z * w);
  const m13 = 2 * (x * z + y * w);
  const m23 = 2 * (y * z - x * w);
  const m33 = 1 - 2 * (x * x + y * y);
  return [Math.atan2(-m23, m33), Math.asin(Math.max(-1, Math.min(1, m13))), Math.atan2(-m12, m11)];
}

const eulerZ = (q) => eulerXYZ(q)[2];

/** The quaternion [x, y, z, w] of three.js's XYZ Euler angles. */
function fromEulerXYZ([a, b, c]) {
  const [c1, c2, c3] = [Math.cos(a / 2), Math.cos(b / 2), Math.cos(c / 2)];
  const [s1, s2, s3] = [Math.sin(a / 2), Math.sin(b / 2), Math.sin(c / 2)];
  return [s1 * c2 * c3 + c1 * s2 * s3, c1 * s2 * c3 - s1 * c2 * s3,
    c1 * c2 * s3 + s1 * s2 * c3, c1 * c2 * c3 - s1 * s2 * s3];
}

test('the default avatar (no ?avatar) with its kamen config: expressions for the README', async () => {
  const channel = 'default-avatar';
  const page = await openAnimator(browser, relay, `gui=0&${BG}&channel=${channel}`);
  const pub = await publisher(browser, relay, channel, page);
  try {
    const k0 = await hook(page);
    assert.deepEqual(k0.errors, []);
    assert.equal(k0.avatars[0].url, '/avatars/kamen.glb');
    // kamen.json is used: it maps morphs by their ARKit names.
    assert.ok('jawOpen' in k0.avatars[0].morphs && 'eyeBlinkLeft' in k0.avatars[0].morphs, JSON.stringify(k0.avatars[0].mapping));
    await waitHook(page, () => window.kamen.connected);
    const poses = [
      ['neutral', NEUTRAL, () => window.kamen.last_applied !== null],
      ['mouth-open', { ...NEUTRAL, mouth: { ...NEUTRAL.mouth, open: 1, visemes: { ...NEUTRAL.mouth.visemes, a: 1 } }, shapes: { jawOpen: 1 } },
        () => window.kamen.avatars[0].morphs.jawOpen > 0.99],
      ['eyes-closed', { ...NEUTRAL, eyes: { ...NEUTRAL.eyes, blink_l: 1, blink_r: 1 } },
        () => window.kamen.avatars[0].morphs.eyeBlinkLeft > 0.99 && window.kamen.avatars[0].morphs.jawOpen < 0.01],
      ['smiling', { ...NEUTRAL, mouth: { ...NEUTRAL.mouth, smile_l: 1, smile_r: 1 } },
        () => window.kamen.avatars[0].morphs.mouthSmileLeft > 0.99 && window.kamen.avatars[0].morphs.eyeBlinkLeft < 0.01],
      ['head-turned', { ...NEUTRAL, head: { ...NEUTRAL.head, yaw: 0.5 } },
        () => window.kamen.avatars[0].morphs.mouthSmileLeft < 0.01
          && Math.abs(window.kamen.avatars[0].bones.Head[1]) > 0.2],
    ];
    let rect;
    for (const [name, pose, until] of poses) {
      await pub.stream(pose, 300);
      await waitHook(page, until);
      await settle(page);
      rect ??= (await hook(page)).avatars[0].head_rect;
      await snapshot(page, name, rect);
      if (name !== 'neutral') {
        const fraction = await changed(page, 'neutral', name);
        // A smile moves few pixels on this stylised face; the others move many more.
        const floor = name === 'smiling' ? 0.001 : 0.003;
        assert.ok(fraction > floor, `${name} changed ${fraction} of the head region`);
      }
      await page.screenshot({ path: path.join(SHOTS, `kamen-${name}.png`) });
    }
  } finally {
    await pub.close();
    await page.close();
  }
});

test('a thesis-format config drives its bones from legacy values', async () => {
  const channel = 'thesis';
  const page = await openAnimator(browser, relay,
    `avatar=/avatars/${VALID}&config=/configs/valid_white_m_1_casual.thesis.json&gui=0&${BG}&channel=${channel}`);
  const pub = await publisher(browser, relay, channel, page);
  try {
    const k0 = await hook(page);
    assert.deepEqual(Object.keys(k0.avatars[0].bones).sort(), ['Head', 'LeftEye', 'RightEye']);
    assert.deepEqual(k0.avatars[0].morphs, {}, 'a thesis config drives bones only');
    await waitHook(page, () => window.kamen.connected);
    // turn = 20° → rotation.y = 20 × 0.0174533 rad; nod = rot = 0; kamen's own groups ignored.
    const legacy = { gap: 0.02, rot: 0, nod: 0, turn: 20, blinkL: 0.4, blinkR: 0.4,
      eye_L_H: 0.5, eye_R_H: 0.5, eye_L_V: 0.5, eye_R_V: 0.5 };
    await pub.stream({ ...NEUTRAL, mouth: { ...NEUTRAL.mouth, open: 1 }, legacy }, 300);
    // The rest pose of this Head already turns −19°: wait for the thesis's +20°.
    await waitHook(page, () => window.kamen.avatars[0].bones.Head[1] > 0.15);
    const q = (await hook(page)).avatars[0].bones.Head;
    const expected = [0, Math.sin((20 * 0.0174533) / 2), 0, Math.cos((20 * 0.0174533) / 2)];
    assert.ok(angleBetween(q, expected) < 1e-3, `Head ${q} vs ${expected}`);
    // Eyes: x and y = 0.5 × 0.5 − 0.25 = 0; z keeps its rest value, as three.js's Euler does.
    const eye = (await hook(page)).avatars[0].bones.LeftEye;
    const z = eulerZ(k0.avatars[0].bones.LeftEye);
    assert.ok(angleBetween(eye, [0, 0, Math.sin(z / 2), Math.cos(z / 2)]) < 1e-3, `LeftEye ${eye}`);
  } finally {
    await pub.close();
    await page.close();
  }
});

test('?ws= follows kamen-relay --legacy: the thesis\'s own flat messages drive a thesis config', async () => {
  const legacy = await startRelay({ configsDir: configs, args: ['--legacy'] });
  const ws = `ws://127.0.0.1:${legacy.port}/`;
  // kamen's avatar with its thesis-format config: Jaw, Head, eyes and eyelids.
  const page = await openAnimator(browser, legacy,
    `avatar=/avatars/kamen.glb&config=/configs/kamen.thesis.json&ws=${encodeURIComponent(ws)}&gui=0&${BG}`);
  const pub = await thesisPublisher(browser, legacy, page);
  try {
    const k0 = await hook(page);
    assert.deepEqual(k0.errors, []);
    assert.equal(k0.ws, ws);
    assert.equal(k0.avatars[0].ws, ws);
    assert.deepEqual(Object.keys(k0.avatars[0].bones).sort(),
      ['Head', 'Jaw', 'LeftEye', 'LeftEyelid', 'RightEye', 'RightEyelid']);
    assert.deepEqual(k0.avatars[0].morphs, {}, 'a thesis config drives bones only');
    await waitHook(page, () => window.kamen.connected);
    const rest = Object.fromEntries(Object.entries(k0.avatars[0].bones).map(([n, q]) => [n, eulerXYZ(q)]));
    // configs/kamen.thesis.json: jaw x = rest + gap × 5; head y = turn × −0.029; eye y = H × −2.4
    // + 1.2 and x = V × −1.5 + 0.75 (so 0.5 centres them); eyelid x = 1.0 while blink < 0.27.
    const expect = (v, lidsClosed) => ({
      Head: fromEulerXYZ([0, v.turn * -0.029, 0]),
      Jaw: fromEulerXYZ([rest.Jaw[0] + v.gap * 5, rest.Jaw[1], rest.Jaw[2]]),
      LeftEye: fromEulerXYZ([v.eye_L_V * -1.5 + 0.75, v.eye_L_H * -2.4 + 1.2, rest.LeftEye[2]]),
      RightEye: fromEulerXYZ([v.eye_R_V * -1.5 + 0.75, v.eye_R_H * -2.4 + 1.2, rest.RightEye[2]]),
      LeftEyelid: fromEulerXYZ([lidsClosed ? 1 : rest.LeftEyelid[0], rest.LeftEyelid[1], rest.LeftEyelid[2]]),
      RightEyelid: fromEulerXYZ([lidsClosed ? 1 : rest.RightEyelid[0], rest.RightEyelid[1], rest.RightEyelid[2]]),
    });
    const reach = async (values, lidsClosed, label) => {
      const wanted = expect(values, lidsClosed);
      await pub.stream(values, 300);
      // Interpolated towards the stream's constant values: wait until every bone is there.
      await waitHook(page, ({ wanted }) => Object.entries(wanted).every(([n, q]) => {
        const b = window.kamen.avatars[0].bones[n];
        return Math.abs(b[0] * q[0] + b[1] * q[1] + b[2] * q[2] + b[3] * q[3]) > Math.cos(1e-3);
      }), { wanted });
      await settle(page);
      const k = await hook(page);
      for (const [name, q] of Object.entries(wanted)) {
        const off = angleBetween(k.avatars[0].bones[name], q);
        assert.ok(off < 2e-3, `${label}: ${name} ${k.avatars[0].bones[name]} vs ${q}`);
      }
      await snapshot(page, label, k0.avatars[0].head_rect);
      return k;
    };
    const open = { gap: 0.0, rot: 0.0, nod: 0.0, turn: 0.0, blinkR: 0.4, blinkL: 0.4,
      eye_R_H: 0.5, eye_L_H: 0.5, eye_R_V: 0.5, eye_L_V: 0.5 };
    await reach(open, false, 'neutral');
    const moved = { gap: 0.064, rot: 0.0, nod: 0.0, turn: 15.5, blinkR: 0.12, blinkL: 0.08,
      eye_R_H: 0.55, eye_L_H: 0.55, eye_R_V: 0.45, eye_L_V: 0.45 };
    const k = await reach(moved, true, 'moved');
    assert.ok(k.messages >= 10, `${k.messages} thesis messages counted`);
    const fraction = await changed(page, 'neutral', 'moved');
    assert.ok(fraction > 0.01, `thesis head turn, jaw and lids changed ${fraction} of the head region`);
    await page.screenshot({ path: path.join(SHOTS, 'kamen-thesis-legacy.png') });
    // Back above the threshold: the lids open again.
    await reach({ ...moved, blinkR: 0.3, blinkL: 0.35 }, false, 'reopened');
    // The thesis's server forwards anything: garbage is counted and skipped, the stream goes on.
    assert.equal(k.ignored, 0);
    await pub.page.evaluate(() => {
      window.pub.send('not json');
      window.pub.send('{"gap": "wide"}');
    });
    await waitHook(page, () => window.kamen.ignored === 2);
    await reach(open, false, 'after garbage');
  } finally {
    await pub.close();
    await page.close();
    await legacy.stop();
  }
});

test('a bad ?ws= URL is reported on the page and the relay channel kept', async () => {
  const page = await openAnimator(browser, relay,
    `avatar=/avatars/kamen.glb&ws=${encodeURIComponent('http://127.0.0.1:8765/')}&gui=0&channel=badws`);
  try {
    const text = await page.locator('#kamen-errors').textContent();
    assert.match(text, /ws `http:\/\/127\.0\.0\.1:8765\/`: expected a ws:\/\/ or wss:\/\/ URL/);
    const k = await hook(page);
    assert.equal(k.ws, null);
    assert.equal(k.avatars[0].channel, 'badws');
    await waitHook(page, () => window.kamen.connected);
  } finally {
    await page.close();
  }
});

test('connection loss shows the notice, the pose holds, the page reconnects', async () => {
  const lossConfigs = tempDir('kamen-configs-');
  const own = await startRelay({ configsDir: lossConfigs });
  const channel = 'loss';
  const page = await openAnimator(browser, own, `avatar=/avatars/${VALID}&gui=0&${BG}&channel=${channel}`);
  let pub = await publisher(browser, own, channel, page);
  let again;
  try {
    await waitHook(page, () => window.kamen.connected);
    await pub.stream({ ...NEUTRAL, mouth: { ...NEUTRAL.mouth, open: 0.8 }, shapes: { jawOpen: 0.8 },
      head: { ...NEUTRAL.head, yaw: 0.3 } }, 300);
    await waitHook(page, () => window.kamen.avatars[0].morphs['h_expressions.MouthOpen_h'] > 0.79);
    const held = (await hook(page)).avatars[0];
    await pub.close();
    await own.stop('SIGKILL');
    const notice = page.locator('#kamen-notice');
    await notice.waitFor({ state: 'visible', timeout: 10000 });
    assert.match(await notice.textContent(), /lost/);
    await sleep(1200);
    const k = await hook(page);
    assert.equal(k.connected, false);
    assert.deepEqual(k.avatars[0].morphs, held.morphs, 'morphs hold');
    assert.deepEqual(k.avatars[0].bones, held.bones, 'bones hold');
    await page.screenshot({ path: path.join(SHOTS, 'connection-lost.png') });
    // The relay comes back on the same port: the page reconnects by itself (backoff ≤ 8 s).
    again = await startRelay({ port: own.port, configsDir: lossConfigs });
    await waitHook(page, () => window.kamen.connected, undefined, 20000);
    await notice.waitFor({ state: 'hidden', timeout: 5000 }).catch(async () => {
      // The relay says no tracker publishes yet: that notice is expected, not the loss one.
      assert.doesNotMatch(await notice.textContent(), /lost/);
    });
  } finally {
    await pub.close();
    await page.close();
    await again?.stop();
    await own.stop('SIGKILL');
    removeDir(lossConfigs);
  }
});

/** A PNG of RGBA rows (8 bits per channel), for textures made by the tests. */
/**
 * A 1 × 1 quad facing the camera, unlit, alpha MASK (cutoff 0.5), textured with 8 × 1 texels:
 * four opaque red, four green with alpha 0; `transform` is its KHR_texture_transform.
 */
function quadGltf(transform) {
  const texels = new Uint8Array(8 * 4);
  for (let i = 0; i < 8; i += 1) texels.set(i < 4 ? [255, 0, 0, 255] : [0, 255, 0, 0], i * 4);
  const positions = new Float32Array([-0.5, -0.5, 0, 0.5, -0.5, 0, 0.5, 0.5, 0, -0.5, 0.5, 0]);
  const uvs = new Float32Array([0, 1, 1, 1, 1, 0, 0, 0]);
  const indices = new Uint16Array([0, 1, 2, 0, 2, 3, 0]);
  const bytes = Buffer.concat([positions, uvs, indices].map((a) => Buffer.from(a.buffer)));
  const texture = { index: 0 };
  if (transform) texture.extensions = { KHR_texture_transform: transform };
  return JSON.stringify({
    asset: { version: '2.0' },
    extensionsUsed: ['KHR_materials_unlit', 'KHR_texture_transform'],
    scene: 0,
    scenes: [{ nodes: [0] }],
    nodes: [{ name: 'Quad', mesh: 0 }],
    meshes: [{ primitives: [{ attributes: { POSITION: 0, TEXCOORD_0: 1 }, indices: 2, material: 0 }] }],
    materials: [{
      pbrMetallicRoughness: { baseColorTexture: texture },
      alphaMode: 'MASK', alphaCutoff: 0.5, doubleSided: true,
      extensions: { KHR_materials_unlit: {} },
    }],
    textures: [{ source: 0 }],
    images: [{ uri: `data:image/png;base64,${png(8, 1, texels).toString('base64')}` }],
    buffers: [{ byteLength: bytes.length, uri: `data:application/octet-stream;base64,${bytes.toString('base64')}` }],
    bufferViews: [
      { buffer: 0, byteOffset: 0, byteLength: 48 },
      { buffer: 0, byteOffset: 48, byteLength: 32 },
      { buffer: 0, byteOffset: 80, byteLength: 14 },
    ],
    accessors: [
      { bufferView: 0, componentType: 5126, count: 4, type: 'VEC3', min: [-0.5, -0.5, 0], max: [0.5, 0.5, 0] },
      { bufferView: 1, componentType: 5126, count: 4, type: 'VEC2' },
      { bufferView: 2, componentType: 5123, count: 6, type: 'SCALAR' },
    ],
  });
}
