// Where kamen-animator puts its avatars and its panel, in headless Chromium against a real
// kamen-relay: 1, 2, 4 and 8 avatars each whole in its own cell; a phone (390 × 844, DPR 3,
// touch) with the panel collapsed to a button, then opened, the head always whole and clear of
// it. Screenshots for the README go to docs/screenshots/. Run: node tests/browser/layout.mjs.

import assert from 'node:assert/strict';
import path from 'node:path';
import { after, before, test } from 'node:test';

import {
  ROOT, canvasPixels, checkBuilt, differingPixels, hook, launchBrowser, openAnimator, removeDir,
  settle, snapshot, startRelay, tempDir, waitHook,
} from './lib.mjs';

const SHOTS = path.join(ROOT, 'docs/screenshots');
const BG = 'background=%23202830';

let relay;
let configs;

before(async () => {
  checkBuilt();
  configs = tempDir('kamen-layout-configs-');
  relay = await startRelay({ configsDir: configs });
});

after(async () => {
  await relay?.stop();
  if (configs) removeDir(configs);
});

const inside = ([x, y, w, h], width, height) => x >= -0.5 && y >= -0.5 && x + w <= width + 0.5 && y + h <= height + 0.5;
const overlap = (a, b) => a[0] < b[0] + b[2] && b[0] < a[0] + a[2] && a[1] < b[1] + b[3] && b[1] < a[1] + a[3];

/** Every avatar's head square is on the page, apart from the others and from `avoid`. */
function assertHeadsWhole(k, width, height, avoid) {
  const rects = k.avatars.map((a) => a.head_rect);
  for (const [i, r] of rects.entries()) {
    assert.ok(inside(r, width, height), `head ${i} ${r} is not inside ${width}×${height}`);
    for (const [j, other] of rects.entries()) {
      if (j > i) assert.ok(!overlap(r, other), `heads ${i} ${r} and ${j} ${other} overlap`);
    }
    if (avoid) assert.ok(!overlap(r, avoid), `head ${i} ${r} is under the panel ${avoid}`);
  }
}

test('1, 2, 4 and 8 avatars: every head whole, in its own cell', async () => {
  const { browser, close } = await launchBrowser();
  const names = ['kamen.glb', 'valid_white_m_1_casual.plain.glb', 'robot_expressive.glb',
    'cryptovoxels.vrm', 'valid_asian_f_1_default.plain.glb', 'simple_skin.gltf',
    'AnimatedMorphCube.gltf', 'kamen.glb'];
  try {
    for (const n of [1, 2, 4, 8]) {
      const list = names.slice(0, n).map((name, i) => `/avatars/${name}${i === 7 ? '@other' : ''}`).join(',');
      const page = await openAnimator(browser, relay, `avatar=${list}&gui=0&${BG}&channel=layout${n}`,
        { viewport: { width: 1280, height: 720 }, timeout: 180000 });
      try {
        const k = await hook(page);
        assert.deepEqual(k.errors, []);
        assert.deepEqual(k.avatars.map((a) => a.loaded), Array(n).fill(true));
        if (n === 8) assert.equal(k.avatars[7].channel, 'other');
        assertHeadsWhole(k, 1280, 720);
        for (const [i, a] of k.avatars.entries()) {
          const s = await snapshot(page, `head${i}`, a.head_rect);
          assert.ok(s.fraction > 0.1, `${n} avatars, avatar ${i} (${names[i]}) is not drawn there: ${JSON.stringify(s)}`);
        }
        if (n === 8) {
          // The loader workers' levels of detail arrive after the avatars; in cells this small
          // the large meshes are drawn with fewer triangles (at most a pixel away).
          await waitHook(page, () => window.kamen.levels === 8, null, 120000);
          await settle(page, 3);
          const [drawn, full] = (await hook(page)).triangles;
          assert.ok(drawn < 0.9 * full, `8 avatars draw ${drawn} of their ${full} triangles`);
          await page.screenshot({ path: path.join(SHOTS, 'eight-avatars.png') });
          // And they look the same as every triangle drawn (`?lod=0`): within a pixel, only
          // edge pixels may change.
          const withLevels = await canvasPixels(page);
          const allPage = await openAnimator(browser, relay,
            `avatar=${list}&gui=0&${BG}&channel=layout${n}&lod=0`,
            { viewport: { width: 1280, height: 720 }, timeout: 180000 });
          try {
            await settle(allPage, 3);
            assert.equal((await hook(allPage)).triangles[0], full);
            const differing = differingPixels(withLevels, await canvasPixels(allPage));
            const share = differing / (withLevels.width * withLevels.height);
            console.log(`# 8 avatars: ${drawn} of ${full} triangles drawn; ${differing} pixels (${(100 * share).toFixed(3)} %) differ from every triangle drawn`);
            assert.ok(share < 0.005, `levels of detail change ${differing} pixels`);
          } finally {
            await allPage.close();
          }
          // Drawn this small, most surfaces are lit per vertex, and look as lit per pixel
          // (`?vertexlight=0`) but for a few pixels of highlights.
          const perVertex = (await hook(page)).lit_per_vertex;
          assert.ok(perVertex > 0.5 * drawn, `${perVertex} of ${drawn} triangles lit per vertex`);
          const perPixelPage = await openAnimator(browser, relay,
            `avatar=${list}&gui=0&${BG}&channel=layout${n}&vertexlight=0`,
            { viewport: { width: 1280, height: 720 }, timeout: 180000 });
          try {
            await waitHook(perPixelPage, () => window.kamen.levels === 8, null, 120000);
            await settle(perPixelPage, 3);
            const k = await hook(perPixelPage);
            assert.deepEqual([k.triangles[0], k.lit_per_vertex], [drawn, 0]);
            const differing = differingPixels(withLevels, await canvasPixels(perPixelPage));
            const share = differing / (withLevels.width * withLevels.height);
            console.log(`# 8 avatars: ${perVertex} of ${drawn} triangles lit per vertex; ${differing} pixels (${(100 * share).toFixed(3)} %) differ from all lit per pixel`);
            assert.ok(share < 0.001, `lighting per vertex changes ${differing} pixels`);
          } finally {
            await perPixelPage.close();
          }
        }
      } finally {
        await page.close();
      }
    }
  } finally {
    await close();
  }
});

test('on a phone the panel starts as a button inside the page and the head stays clear of it', async () => {
  const { browser, close } = await launchBrowser({ phone: true });
  try {
    const page = await openAnimator(browser, relay, `${BG}&channel=phone`);
    try {
      const viewport = page.viewportSize();
      assert.deepEqual(viewport, { width: 390, height: 844 });
      let k = await hook(page);
      assert.deepEqual(k.errors, []);
      assert.ok(k.canvas[0] >= 780, `canvas ${k.canvas} on a 3× phone`);
      assert.equal(k.panel.open, false, 'the panel starts collapsed on a phone');
      assert.ok(inside(k.panel.rect, 390, 844), `panel button ${k.panel.rect}`);
      assert.ok(k.panel.rect[2] < 200 && k.panel.rect[3] < 60, `the button is small: ${k.panel.rect}`);
      assertHeadsWhole(k, 390, 844, k.panel.rect);
      const head = await snapshot(page, 'head', k.avatars[0].head_rect);
      assert.ok(head.fraction > 0.2, `head region nearly empty: ${JSON.stringify(head)}`);
      await page.screenshot({ path: path.join(SHOTS, 'phone.png') });

      // A tap on the button opens the panel: it fits the page and the head moves below it.
      const [x, y, w, h] = k.panel.rect;
      await page.touchscreen.tap(x + w / 2, y + h / 2);
      await waitHook(page, () => window.kamen.panel && window.kamen.panel.open);
      await settle(page, 5);
      k = await hook(page);
      assert.ok(inside(k.panel.rect, 390, 844), `the open panel ${k.panel.rect} is not inside the page`);
      assertHeadsWhole(k, 390, 844, k.panel.rect);
      await page.screenshot({ path: path.join(SHOTS, 'phone-panel.png') });
    } finally {
      await page.close();
    }
  } finally {
    await close();
  }
});
