// kamen-animator's avatar loader, on its own thread so the page keeps drawing and answering
// while a large or hostile file is fetched and parsed (animator-web/src/loader.rs). One
// message in (the compiled module, a URL or a dropped file, a label for errors, the memory
// budget), one out: the decoded avatar's bytes (or an error line); then, asked again, its
// levels of detail (or null).
import init, {
  avatar_decode_requests, avatar_external_uris, avatar_levels, decode_avatar, decoder_panic,
} from './kamen_animator.js';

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

/** meshoptimizer's and Draco's decoders, served in vendor/ (loaded when a file needs them). */
function decoders() {
  const vendor = (name) => new URL(`./vendor/${name}`, import.meta.url).href;
  return {
    meshopt: null,
    async load() {
      this.meshopt ??= (await import(vendor('meshopt_decoder.mjs'))).MeshoptDecoder;
      return this;
    },
    async draco() {
      // Draco's decoder is a CommonJS module: evaluated with a module object of its own.
      const [source, wasm] = await Promise.all([
        fetch(vendor('draco_decoder_gltf_nodejs.js')).then((r) => r.text()),
        fetchBytes(vendor('draco_decoder_gltf.wasm')),
      ]);
      const module = { exports: {} };
      new Function('module', 'exports', source)(module, module.exports);
      return module.exports({ wasmBinary: wasm });
    },
  };
}

/** Runs a call into the decoder, turning its failures into one line naming the file. */
function decoding(label, call) {
  try {
    return call();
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

async function load({ url, file, label, budget }) {
  const bytes = file ? new Uint8Array(await file.arrayBuffer()) : await fetchBytes(url);
  const names = [];
  const files = [];
  for (const uri of avatar_external_uris(bytes)) {
    if (!url) throw new Error(`${label}: refers to the external file \`${uri}\`; drop a .glb or .vrm instead`);
    names.push(uri);
    files.push(await fetchBytes(new URL(uri, url).href));
  }
  // A compressed file goes through the official decoders first (compressed.js).
  const requests = decoding(label, () => avatar_decode_requests(bytes, names, files, budget));
  let decoded;
  if (requests) {
    const { decodeCompressed } = await import('./compressed.js');
    try {
      decoded = await decodeCompressed(requests, await decoders().load());
    } catch (e) {
      throw new Error(`${label}: ${e?.message ?? e}`);
    }
  }
  return decoding(label, () => decode_avatar(bytes, names, files, budget, decoded));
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
    return;
  }
  // The levels wait until the page asks, once its avatars are drawn: building them beside the
  // page's first upload and shader compiles would delay its first frame.
  self.onmessage = ({ data: request }) => {
    if (!request?.levels) return;
    let levels = null;
    try {
      levels = avatar_levels() ?? null;
    } catch {
      // Without levels the avatar is drawn with all its triangles at any size.
    }
    self.postMessage({ levels }, levels ? [levels.buffer] : []);
  };
};
