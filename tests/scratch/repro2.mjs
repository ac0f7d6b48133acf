import { launchBrowser, startRelay, tempDir, waitHook, openAnimator, snapshot, publisher, settle, hook } from '../browser/lib.mjs';
const relay = await startRelay({ configsDir: tempDir('x') });
const { browser, close } = await launchBrowser();
const page = await openAnimator(browser, relay, `gui=0&channel=r`);
const pub = await publisher(browser, relay, 'r', page);
const f = () => page.evaluate(() => window.kamen.frames);
const NEUTRAL = { head: { yaw: 0, pitch: 0, roll: 0, x: 0, y: 0, z: 0 }, eyes: { blink_l: 0, blink_r: 0, gaze_l: [0, 0], gaze_r: [0, 0] }, mouth: { open: 0, wide: 0, smile_l: 0, smile_r: 0, visemes: { a: 0, i: 0, u: 0, e: 0, o: 0 } }, brows: { up_l: 0, up_r: 0 }, shapes: { jawOpen: 0 } };
await waitHook(page, () => window.kamen.connected);
for (let i = 0; i < 3; i++) {
  await pub.stream(NEUTRAL, 300);
  console.log('streamed', await f());
  await page.waitForTimeout(1000); console.log('1s later', await f(), (await hook(page)).fps);
  await snapshot(page, 'a' + i);
  console.log('captured', await f());
  await page.screenshot({ path: '/tmp/r.png' });
  console.log('shot', await f());
}
console.log(page.logs.join('\n'));
await close(); await relay.stop();
