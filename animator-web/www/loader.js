// kamen-animator's avatar loader, on its own thread so the page keeps drawing and answering
// while a large or hostile file is fetched and parsed (animator-web/src/loader.rs). One
// message in (the compiled module, a URL or a dropped file, a label for errors, the memory
// budget), one message out (the decoded avatar's bytes, or an error line).
import init, { avatar_external_uris, decode_avatar, decoder_panic } from './kamen_animator.js';

async function fetchBytes(url) {
  let response;
  try {
    response = await fetch(url);
  } catch (e) {
    throw new Error(`${url}: ${e.message}`);
  }
  if (!response.ok) throw new Error(`${url}: HTTP ${response.status}`);
  return new Uint8Array(await response.arrayBuffer());
}

async function load({ url, file, label, budget }) {
  const bytes = file ? new Uint8Array(await file.arrayBuffer()) : await fetchBytes(url);
  const names = [];
  const files = [];
  for (const uri of avatar_external_uris(bytes)) {
    if (!url) throw new Error(`${label}: refers to the external file \`${uri}\`; drop a .glb or .vrm instead`);
    names.push(uri);
    files.push(await fetchBytes(new URL(uri, url).href));
  }
  try {
    return decode_avatar(bytes, names, files, budget);
  } catch (e) {
    let panic = '';
    try { panic = decoder_panic(); } catch { /* the instance is gone */ }
    if (panic) throw new Error(`${label}: the avatar decoder crashed: ${panic}`);
    if (e instanceof WebAssembly.RuntimeError) {
      throw new Error(`${label}: the avatar decoder ran out of memory or crashed (${e.message})`);
    }
    throw new Error(`${label}: ${e?.message ?? e}`);
  }
}

self.onmessage = async ({ data }) => {
  try {
    await init({ module_or_path: data.module });
  } catch (e) {
    self.postMessage({ error: `the avatar loader could not start: ${e}` });
    return;
  }
  try {
    const avatar = await load(data);
    self.postMessage({ avatar }, [avatar.buffer]);
  } catch (e) {
    self.postMessage({ error: String(e?.message ?? e).split('\n')[0] });
  }
};
