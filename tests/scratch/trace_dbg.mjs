import { launchBrowser, startRelay, tempDir, waitHook } from '../browser/lib.mjs';
const relay = await startRelay({ configsDir: tempDir('x') });
const { browser, close } = await launchBrowser();
const page = await browser.newPage({ viewport: { width: 480, height: 360 } });
await page.goto(`${relay.url}/?avatar=/avatars/kamen.glb&gui=0&channel=x`);
await waitHook(page, () => window.kamen && window.kamen.ready, null, 60000);
const cdp = await page.context().newCDPSession(page);
const events = [];
cdp.on('Tracing.dataCollected', ({ value }) => events.push(...value));
const done = new Promise((r) => cdp.once('Tracing.tracingComplete', r));
await cdp.send('Tracing.start', { categories: 'devtools.timeline,toplevel,blink.user_timing', transferMode: 'ReportEvents' });
await page.evaluate(() => performance.mark('x-start'));
await page.waitForTimeout(1000);
await cdp.send('Tracing.end'); await done;
const names = new Map(); for (const e of events) { const k = `${e.ph} ${e.cat} ${e.name}`; names.set(k, (names.get(k) ?? 0) + 1); }
console.log([...names].sort((a,b)=>b[1]-a[1]).slice(0, 30));
console.log(events.filter(e => e.ph === 'M').map(e => `${e.pid}:${e.tid} ${e.name} ${JSON.stringify(e.args)}`).slice(0, 30));
await close(); await relay.stop();
