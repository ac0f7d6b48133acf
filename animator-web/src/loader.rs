//! Avatars are fetched and decoded in a Web Worker that runs this same wasm module
//! (www/loader.js): fetching, parsing and checking a large or hostile file — a 100 000-node
//! hierarchy, gigabytes of declared accessors, image bombs — never blocks the page, which keeps
//! drawing and answering meanwhile. The worker sends the decoded avatar back as bytes
//! ([`Avatar::to_bytes`]), then, asked once the page has drawn its avatars, the levels of
//! detail ([`AvatarLevels`]: built later so they never delay the first frame), and is then
//! dropped, giving all its memory back.

use std::cell::RefCell;
use std::collections::HashMap;

use js_sys::{Array, Object, Reflect, Uint8Array};
use kamen_avatar::lod::AvatarLevels;
use kamen_avatar::{Avatar, LoadOptions};
use wasm_bindgen::JsCast;
use wasm_bindgen::prelude::*;
use web_sys::{MessageEvent, Worker, WorkerOptions, WorkerType};

use crate::dom::js_error;

thread_local! {
    /// The last panic of the decoder, for the worker to report after the trap.
    static PANIC: RefCell<String> = const { RefCell::new(String::new()) };
    /// The avatar the worker decoded, kept for [`avatar_levels`].
    static DECODED: RefCell<Option<Avatar>> = const { RefCell::new(None) };
}

/// The external files (buffers, images) a `.gltf` names; run by the worker before it fetches
/// them.
#[wasm_bindgen]
pub fn avatar_external_uris(bytes: &[u8]) -> Result<Vec<String>, JsError> {
    kamen_avatar::external_uris(bytes).map_err(|e| JsError::new(&e.to_string()))
}

fn resources(names: Vec<String>, files: Array) -> HashMap<String, Vec<u8>> {
    names
        .into_iter()
        .zip(files.iter())
        .map(|(name, file)| (name, Uint8Array::new(&file).to_vec()))
        .collect()
}

fn catch_panics() {
    std::panic::set_hook(Box::new(|info| {
        PANIC.with(|p| *p.borrow_mut() = info.to_string());
    }));
}

/// What of a compressed file (EXT_meshopt_compression, KHR_draco_mesh_compression) the official
/// decoders must decode, for www/compressed.js (`undefined` when nothing is compressed); the
/// worker runs it before [`decode_avatar`].
#[wasm_bindgen]
pub fn avatar_decode_requests(
    bytes: &[u8],
    names: Vec<String>,
    files: Array,
    budget_bytes: f64,
) -> Result<Option<Vec<u8>>, JsError> {
    catch_panics();
    let options = LoadOptions {
        budget_bytes: budget_bytes as u64,
    };
    kamen_avatar::compressed::decode_requests(bytes, &resources(names, files), &options)
        .map_err(|e| JsError::new(&e.to_string()))
}

/// Decodes an avatar file (with its external files, `names[i]` → `files[i]`, and the decoders'
/// answer when it is compressed) within `budget_bytes`; what the worker runs.
#[wasm_bindgen]
pub fn decode_avatar(
    bytes: &[u8],
    names: Vec<String>,
    files: Array,
    budget_bytes: f64,
    decoded: Option<Vec<u8>>,
) -> Result<Vec<u8>, JsError> {
    catch_panics();
    let resources = resources(names, files);
    let options = LoadOptions {
        budget_bytes: budget_bytes as u64,
    };
    match decoded {
        Some(decoded) => Avatar::load_decoded(bytes, &resources, &decoded, &options),
        None => Avatar::load_with(bytes, &resources, &options),
    }
    .map(|avatar| {
        let bytes = avatar.to_bytes();
        DECODED.with(|d| *d.borrow_mut() = Some(avatar));
        bytes
    })
    .map_err(|e| JsError::new(&e.to_string()))
}

/// The levels of detail of the avatar [`decode_avatar`] decoded, as bytes; what the worker
/// runs once it has sent the avatar.
#[wasm_bindgen]
pub fn avatar_levels() -> Option<Vec<u8>> {
    let avatar = DECODED.with(|d| d.borrow_mut().take())?;
    Some(AvatarLevels::of(&avatar).to_bytes())
}

/// What the decoder panicked with (empty if it did not).
#[wasm_bindgen]
pub fn decoder_panic() -> String {
    PANIC.with(|p| p.borrow().clone())
}

/// Where the worker reads the avatar from.
pub enum AvatarFile<'a> {
    /// An absolute URL (external files are resolved against it).
    Url(&'a str),
    /// A file dropped on the page.
    Dropped(&'a web_sys::File),
}

/// The compiled module and the worker script, as the page's index.html publishes them.
fn worker_setup() -> Result<(JsValue, String), String> {
    let global = js_sys::global();
    let module = Reflect::get(&global, &"kamenModule".into()).unwrap_or(JsValue::UNDEFINED);
    let script = Reflect::get(&global, &"kamenLoaderUrl".into())
        .ok()
        .and_then(|s| s.as_string());
    match script {
        Some(script) if module.is_instance_of::<js_sys::WebAssembly::Module>() => {
            Ok((module, script))
        }
        _ => Err(
            "the avatar loader needs kamen-animator's own index.html (it starts the loader worker)"
                .into(),
        ),
    }
}

/// The worker index.html started at boot, its scripts already loading, taken by the first load
/// only (each worker answers one load and is then dropped).
fn spare_worker() -> Option<Worker> {
    let global = js_sys::global();
    let key = JsValue::from("kamenSpareLoader");
    let worker = Reflect::get(&global, &key)
        .ok()?
        .dyn_into::<Worker>()
        .ok()?;
    let _ = Reflect::delete_property(global.unchecked_ref::<Object>(), &key);
    Some(worker)
}

/// The worker, kept for the avatar's levels of detail: [`PendingLevels::levels`] asks for them
/// (once the page has drawn its avatars) and ends the worker.
pub struct PendingLevels {
    worker: Worker,
    answer: js_sys::Promise,
    _handlers: Vec<Closure<dyn FnMut(JsValue)>>,
}

impl PendingLevels {
    /// The levels, or none if the worker could not build them (the avatar is then drawn with
    /// its full triangles at any size).
    pub async fn levels(self) -> Option<AvatarLevels> {
        let request = Object::new();
        Reflect::set(&request, &"levels".into(), &true.into()).ok()?;
        self.worker.post_message(&request).ok()?;
        let reply = wasm_bindgen_futures::JsFuture::from(self.answer.clone()).await;
        let bytes = Reflect::get(&reply.ok()?, &"levels".into()).ok()?;
        if !bytes.is_instance_of::<Uint8Array>() {
            return None;
        }
        AvatarLevels::from_bytes(&Uint8Array::new(&bytes).to_vec()).ok()
    }
}

impl Drop for PendingLevels {
    fn drop(&mut self) {
        self.worker.terminate();
    }
}

/// An avatar the loader worker is fetching (or reading) and decoding, off the page's thread.
pub struct Loading {
    worker: Worker,
    label: String,
    avatar: js_sys::Promise,
    levels: js_sys::Promise,
    handlers: Vec<Closure<dyn FnMut(JsValue)>>,
}

/// Starts loading an avatar: the worker has its request when this returns, so it fetches and
/// decodes while the page goes on (at start, creating the WebGL context). `label` names it in
/// errors.
pub fn start(file: AvatarFile<'_>, label: &str, budget_bytes: u64) -> Result<Loading, String> {
    let (module, script) = worker_setup()?;
    let worker = match spare_worker() {
        Some(worker) => worker,
        None => {
            let options = WorkerOptions::new();
            options.set_type(WorkerType::Module);
            Worker::new_with_options(&script, &options).map_err(js_error)?
        }
    };
    let message = Object::new();
    let set = |key: &str, value: &JsValue| Reflect::set(&message, &key.into(), value);
    set("module", &module).map_err(js_error)?;
    match file {
        AvatarFile::Url(url) => set("url", &url.into()),
        AvatarFile::Dropped(file) => set("file", file),
    }
    .map_err(js_error)?;
    set("label", &label.into()).map_err(js_error)?;
    set("budget", &(budget_bytes as f64).into()).map_err(js_error)?;

    // The worker answers with the avatar's bytes or an error line, then (asked) with the
    // levels. The executors run at once, inside Promise::new, handing out their functions.
    let mut avatar_answer = None;
    let avatar =
        js_sys::Promise::new(&mut |resolve, reject| avatar_answer = Some((resolve, reject)));
    let mut levels_answer = None;
    let levels = js_sys::Promise::new(&mut |resolve, _| levels_answer = Some(resolve));
    let (Some((resolve_avatar, reject_avatar)), Some(resolve_levels)) =
        (avatar_answer, levels_answer)
    else {
        return Err("the avatar loader could not wait for its worker".into());
    };
    let resolve_levels_on_error = resolve_levels.clone();
    let mut answered = 0;
    let on_message = Closure::<dyn FnMut(JsValue)>::new(move |event: JsValue| {
        let data = event.unchecked_into::<MessageEvent>().data();
        let resolve = if answered == 0 {
            &resolve_avatar
        } else {
            &resolve_levels
        };
        answered += 1;
        let _ = resolve.call1(&JsValue::UNDEFINED, &data);
    });
    let on_error = Closure::<dyn FnMut(JsValue)>::new(move |event: JsValue| {
        let text = Reflect::get(&event, &"message".into())
            .ok()
            .and_then(|m| m.as_string())
            .unwrap_or_else(|| "the avatar loader stopped".into());
        let _ = reject_avatar.call1(&JsValue::UNDEFINED, &text.into());
        let _ = resolve_levels_on_error.call0(&JsValue::UNDEFINED);
    });
    worker.set_onmessage(Some(on_message.as_ref().unchecked_ref()));
    worker.set_onerror(Some(on_error.as_ref().unchecked_ref()));
    worker.post_message(&message).map_err(js_error)?;
    Ok(Loading {
        worker,
        label: label.to_string(),
        avatar,
        levels,
        handlers: vec![on_message, on_error],
    })
}

impl Loading {
    /// The decoded avatar, with the worker kept for its levels of detail.
    pub async fn finish(mut self) -> Result<(Avatar, PendingLevels), String> {
        let reply = wasm_bindgen_futures::JsFuture::from(self.avatar.clone()).await;
        let avatar = reply.map_err(js_error).and_then(|reply| {
            if let Some(error) = Reflect::get(&reply, &"error".into())
                .ok()
                .and_then(|e| e.as_string())
            {
                return Err(error);
            }
            let avatar = Reflect::get(&reply, &"avatar".into()).map_err(js_error)?;
            Avatar::from_bytes(&Uint8Array::new(&avatar).to_vec())
                .map_err(|e| format!("{}: {e}", self.label))
        })?;
        let levels = PendingLevels {
            worker: self.worker.clone(),
            answer: self.levels.clone(),
            _handlers: std::mem::take(&mut self.handlers),
        };
        Ok((avatar, levels))
    }
}

impl Drop for Loading {
    /// A load that failed or was dropped unfinished ends its worker, which would otherwise
    /// answer into dropped handlers (a finished one handed them to its [`PendingLevels`]).
    fn drop(&mut self) {
        if !self.handlers.is_empty() {
            self.worker.terminate();
        }
    }
}
