import { chromium } from 'playwright-core';
import { startRelay, tempDir, waitHook } from '../browser/lib.mjs';
const relay = await startRelay({ configsDir: tempDir('x') });
const base = ['--headless', '--no-sandbox', '--enable-unsafe-swiftshader', '--disable-quic', '--no-first-run',
  '--disable-background-networking', '--disable-component-update', '--disable-sync',
  '--disable-background-timer-throttling', '--disable-renderer-backgrounding', '--disable-backgrounding-occluded-windows'];
const variants = {
  current: [...base, '--disable-gpu', '--use-angle=swiftshader'],
  nodisable: [...base, '--use-angle=swiftshader'],
  nodisable_gl: [...base, '--use-gl=angle', '--use-angle=swiftshader-webgl'],
};
for (const [name, args] of Object.entries(variants)) {
  const ctx = await chromium.launchPersistentContext(tempDir('p'), { executablePath: '/usr/bin/chromium', headless: true, args, viewport: { width: 480, height: 360 } });
  const page = await ctx.newPage();
  await page.addInitScript(() => { const probe = { ticks: [] }; window.__probe = probe; setInterval(() => probe.ticks.push(performance.now()), 10); });
  try {
    await page.goto(`${relay.url}/?avatar=/avatars/kamen.glb&gui=0&channel=x`);
    await waitHook(page, () => window.kamen && window.kamen.ready && window.kamen.frames > 5, null, 60000);
    const t0 = await page.evaluate(() => performance.now());
    await page.waitForTimeout(4000);
    const p = await page.evaluate((t0) => { const t = window.__probe.ticks.filter(x => x > t0); const g = t.slice(1).map((x, i) => x - t[i]).sort((a,b)=>a-b); return { max: g[g.length-1], med: g[g.length>>1], n: g.length, fps: window.kamen.fps, renderer: window.kamen.renderer }; }, t0);
    console.log(name, JSON.stringify(p));
  } catch (e) { console.log(name, 'failed', e.message.slice(0, 200)); }
  await ctx.close();
}
await relay.stop();
