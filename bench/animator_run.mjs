// One timed run of kamen-animator for the animator benches (animator.mjs, vrm_cost.mjs): the page
// opened with `query`, a publisher streaming `pose(i)` at 25 fps on `channel`, 1.5 s of warm-up
// (shaders compiled, frames flowing), then `seconds` of frames counted and `update_ms` sampled
// every 250 ms.

import { openAnimator, publisher, sleep } from '../tests/browser/lib.mjs';

/** Frame time, mean `update_ms` and what the hook says of the page at the end of the run. */
export async function timedRun(browser, relay, { query, channel, seconds, pose }) {
  const page = await openAnimator(browser, relay, `${query}&channel=${channel}`,
    { viewport: { width: 1280, height: 720 }, timeout: 180000 });
  const pub = await publisher(browser, relay, channel, page);
  let stop = false;
  const streaming = (async () => {
    for (let i = 0; !stop; i += 1) {
      await pub.send(pose(i));
      await sleep(40);
    }
  })();
  await sleep(1500);
  const start = await page.evaluate(() => ({ frames: window.kamen.frames, t: performance.now() }));
  const updates = [];
  const end = Date.now() + seconds * 1000;
  while (Date.now() < end) {
    updates.push(await page.evaluate(() => window.kamen.update_ms));
    await sleep(250);
  }
  const k = await page.evaluate(() => ({ frames: window.kamen.frames, t: performance.now(),
    renderer: window.kamen.renderer, antialias: window.kamen.antialias, messages: window.kamen.messages,
    latency: window.kamen.latency_ms, format: window.kamen.avatars[0]?.format }));
  stop = true;
  await streaming;
  await pub.close();
  await page.close();
  const frames = k.frames - start.frames;
  return {
    frames,
    frameMs: (k.t - start.t) / Math.max(1, frames),
    updateMs: updates.reduce((a, b) => a + b, 0) / updates.length,
    hook: k,
  };
}
