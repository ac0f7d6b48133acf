import { launchBrowser, startRelay, tempDir, waitHook } from '../browser/lib.mjs';
const relay = await startRelay({ configsDir: tempDir('x') });
const { browser, close } = await launchBrowser();
for (const a of process.argv.slice(2)) {
const page = await browser.newPage({ viewport: { width: 1280, height: 720 } });
await page.goto(`${relay.url}/?avatar=/avatars/${a}&gui=0&background=transparent&channel=s`);
await waitHook(page, () => window.kamen && window.kamen.ready && window.kamen.frames > 5, null, 60000);
await page.waitForTimeout(500);
const r = await page.evaluate(() => { const canvas = document.querySelector('#kamen-canvas'); const copy = document.createElement('canvas'); copy.width = canvas.width; copy.height = canvas.height; const g = copy.getContext('2d'); g.drawImage(canvas, 0, 0); const d = g.getImageData(0, 0, copy.width, copy.height).data; let c = 0, hist = {}; for (let i = 3; i < d.length; i += 4) { if (d[i] > 0) c++; const k = d[i] >> 5; hist[k] = (hist[k]||0)+1; } return { cov: c / (d.length / 4), w: canvas.width, h: canvas.height, hist }; });
console.log(a, JSON.stringify(r));
await page.screenshot({ path: `/tmp/cov_${a}.png`, omitBackground: true });
await page.close();
}
await close(); await relay.stop();
