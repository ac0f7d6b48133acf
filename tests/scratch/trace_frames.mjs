// Usage: node trace_frames.mjs kamen|three AVATAR
import { launchBrowser, startRelay, tempDir, waitHook, publisher, AVATAR_DIRS, ROOT, freePort } from '../browser/lib.mjs';
import { writeFileSync } from 'node:fs';
import path from 'node:path';
import { lowPolyAvatar } from '../browser/lowpoly-avatar.mjs';
const [who, avatar] = process.argv.slice(2);
const extra = tempDir('e'); writeFileSync(path.join(extra, 'lowpoly.glb'), await lowPolyAvatar());
const relay = await startRelay({ configsDir: tempDir('x'), args: ['--avatars', extra] });
const { browser, close } = await launchBrowser();
const page = await browser.newPage({ viewport: { width: 1280, height: 720 } });
let stop = false; let run = Promise.resolve();
const framesOf = who === 'kamen' ? () => window.kamen.frames : () => window.bench.frames;
if (who === 'kamen') {
await page.goto(`${relay.url}/?avatar=/avatars/${avatar}&gui=0&background=transparent&channel=t`);
await waitHook(page, () => window.kamen && window.kamen.ready && window.kamen.frames > 5, null, 60000);
const pub = await publisher(browser, relay, 't', page);
run = (async () => { while (!stop) { const s = Math.sin(Date.now()/240); await pub.send({ head: { yaw: 0.3*s, pitch: 0.1*s, roll: 0, x:0,y:0,z:0 }, mouth: { open: 0.5+0.5*s, wide:0, smile_l:0, smile_r:0, visemes:{a:0,i:0,u:0,e:0,o:0} } }); await new Promise(r=>setTimeout(r,16)); } })();
} else {
  const { createServer } = await import('node:http'); const { createReadStream, existsSync } = await import('node:fs');
  const mods = path.join(ROOT, 'tests/node_modules');
  const srv = createServer((req, res) => { const u = decodeURIComponent(req.url.split('?')[0]); let f;
    if (u.startsWith('/three/')) f = path.join(mods, 'three', u.slice(7)); else if (u.startsWith('/meshopt/')) f = path.join(mods, 'meshoptimizer', u.slice(9)); else if (u.startsWith('/page/')) f = path.join(ROOT, 'bench/three', u.slice(6)); else if (u.startsWith('/avatars/')) f = [...AVATAR_DIRS, extra].map(d => path.join(d, path.basename(u))).find(existsSync);
    if (!f || !existsSync(f)) { res.writeHead(404).end(); return; }
    res.writeHead(200, { 'content-type': f.endsWith('js') ? 'text/javascript' : f.endsWith('html') ? 'text/html' : 'application/octet-stream' }); createReadStream(f).pipe(res); });
  const port = await freePort(); await new Promise(r => srv.listen(port, '127.0.0.1', r));
  await page.goto(`http://127.0.0.1:${port}/page/index.html?avatar=/avatars/${avatar}`);
  await page.waitForFunction(() => window.bench && window.bench.frames > 5, null, { timeout: 60000 });
  if (process.argv[4]) await page.evaluate((d) => window.bench.setDistance(d), Number(process.argv[4]));
}
await page.bringToFront(); await new Promise(r=>setTimeout(r,1500));
const cdp = await page.context().newCDPSession(page);
const events = []; cdp.on('Tracing.dataCollected', ({ value }) => events.push(...value));
const done = new Promise((r) => cdp.once('Tracing.tracingComplete', r));
await cdp.send('Tracing.start', { categories: 'toplevel,gpu,gpu.angle,angle,disabled-by-default-gpu.angle,devtools.timeline', transferMode: 'ReportEvents' });
const f0 = await page.evaluate(framesOf);
await new Promise(r=>setTimeout(r,3000));
const f1 = await page.evaluate(framesOf);
await cdp.send('Tracing.end'); await done;
stop = true; await run;
const threads = new Map(events.filter(e => e.ph === 'M' && e.name === 'thread_name').map(e => [`${e.pid}:${e.tid}`, e.args.name]));
const procs = new Map(events.filter(e => e.ph === 'M' && e.name === 'process_name').map(e => [e.pid, e.args.name]));
const agg = new Map();
for (const e of events) if (e.ph === 'X') { const k = `${procs.get(e.pid)}/${threads.get(`${e.pid}:${e.tid}`)} ${e.name}`; const a = agg.get(k) ?? { n: 0, dur: 0, tdur: 0 }; a.n++; a.dur += e.dur ?? 0; a.tdur += e.tdur ?? 0; agg.set(k, a); }
const frames = f1 - f0;
console.log('frames', frames);
for (const [k, a] of [...agg].filter(([k]) => k.startsWith('GPU')).sort((x, y) => y[1].dur - x[1].dur).slice(0, 45)) console.log((a.tdur/1000/frames).toFixed(2).padStart(8), 'cpu ms/f', (a.dur/1000/frames).toFixed(2).padStart(8), 'wall', String(a.n).padStart(6), k.slice(0, 120));
await close(); await relay.stop();
