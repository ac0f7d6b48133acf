//! The test hook: `window.kamen` (built when a script reads it, so frames pay nothing for it),
//! `kamenTrace()` (every received frame's mapped values), `kamenAdd(url)` (what the panel's
//! "add" does) and `kamenCapture()` (the pixels of the next drawn frame, which the canvas does
//! not keep).

use std::cell::RefCell;
use std::rc::{Rc, Weak};

use wasm_bindgen::JsCast;
use wasm_bindgen::prelude::*;

use crate::app::App;
use crate::dom;
use crate::params::Feed;
use crate::slots::FormatLabel;

thread_local! {
    static APP: RefCell<Weak<RefCell<App>>> = const { RefCell::new(Weak::new()) };
}

/// Makes `window.kamen` a getter describing `app`.
pub fn install(app: &Rc<RefCell<App>>) {
    APP.with(|a| *a.borrow_mut() = Rc::downgrade(app));
    let getter = Closure::<dyn Fn() -> JsValue>::new(|| {
        APP.with(|a| match a.borrow().upgrade() {
            Some(app) => app.try_borrow().map_or(JsValue::NULL, |app| state(&app)),
            None => JsValue::NULL,
        })
    });
    let descriptor = js_sys::Object::new();
    let _ = js_sys::Reflect::set(&descriptor, &"get".into(), getter.as_ref().unchecked_ref());
    let _ = js_sys::Reflect::set(&descriptor, &"configurable".into(), &true.into());
    js_sys::Object::define_property(&dom::window(), &"kamen".into(), &descriptor);
    // The getter lives as long as the page.
    getter.forget();
}

/// Everything `window.kamen` says (see README, "Test hook").
fn state(app: &App) -> JsValue {
    let hook = js_sys::Object::new();
    let set = |o: &js_sys::Object, k: &str, v: JsValue| {
        let _ = js_sys::Reflect::set(o, &k.into(), &v);
    };
    let s = &app.stats;
    set(&hook, "fps", s.fps.into());
    set(&hook, "frames", (s.frames as f64).into());
    set(&hook, "gated", (s.gated as f64).into());
    set(&hook, "messages", (s.messages as f64).into());
    set(&hook, "ignored", (s.ignored as f64).into());
    let connected =
        !app.connections.is_empty() && app.connections.iter().all(|c| c.link.borrow().connected);
    set(&hook, "connected", connected.into());
    set(&hook, "channel", app.params.channel.as_str().into());
    set(
        &hook,
        "ws",
        app.params
            .ws
            .as_deref()
            .map_or(JsValue::NULL, JsValue::from),
    );
    set(&hook, "renderer", app.renderer.as_str().into());
    set(&hook, "antialias", app.antialias.into());
    set(&hook, "frame_ms", s.frame_ms.0.into());
    set(&hook, "update_ms", s.stages.update.0.into());
    set(
        &hook,
        "gui_ms",
        (s.stages.panel.0 + s.stages.render.0).into(),
    );
    let stages = js_sys::Object::new();
    for (name, value) in [
        ("receive", s.stages.receive),
        ("update", s.stages.update),
        ("panel", s.stages.panel),
        ("render", s.stages.render),
        ("total", s.stages.total),
    ] {
        set(&stages, name, value.0.into());
    }
    set(&hook, "stage_ms", stages.into());
    let panel = match app.panel_rect {
        Some((r, open)) => {
            let o = js_sys::Object::new();
            set(&o, "open", open.into());
            let rect: js_sys::Array = [r.x, r.y, r.w, r.h]
                .iter()
                .map(|&v| JsValue::from(v))
                .collect();
            set(&o, "rect", rect.into());
            o.into()
        }
        None => JsValue::NULL,
    };
    set(&hook, "panel", panel);
    set(
        &hook,
        "first_frame_ms",
        s.first_frame_ms.map_or(JsValue::NULL, JsValue::from),
    );
    set(&hook, "message_rate", s.message_rate.into());
    set(
        &hook,
        "latency_ms",
        s.latency_ms.map_or(JsValue::NULL, JsValue::from),
    );
    set(
        &hook,
        "notice",
        app.notice().map_or(JsValue::NULL, |n| n.into()),
    );
    let ready = app.slots.iter().all(|slot| !slot.loading);
    set(&hook, "ready", ready.into());
    let with_levels = app
        .slots
        .iter()
        .filter_map(|slot| slot.avatar.as_ref())
        .filter(|a| a.has_levels)
        .count();
    set(&hook, "levels", (with_levels as f64).into());
    // Triangles drawn in the last frame and at full detail: the levels of detail at work; and
    // of those drawn, the ones lit per vertex.
    let t = s.triangles;
    set(
        &hook,
        "triangles",
        js_sys::Array::of2(&(t.drawn as f64).into(), &(t.full as f64).into()).into(),
    );
    set(&hook, "lit_per_vertex", (t.lit_per_vertex as f64).into());
    set(
        &hook,
        "errors",
        app.errors()
            .iter()
            .map(|e| JsValue::from(e.as_str()))
            .collect::<js_sys::Array>()
            .into(),
    );
    set(
        &hook,
        "canvas",
        js_sys::Array::of2(&app.canvas.width().into(), &app.canvas.height().into()).into(),
    );
    if let Some((applied, at_us)) = s.last_applied {
        let last = js_sys::Object::new();
        set(&last, "seq", (applied.seq as f64).into());
        set(&last, "t_us", (applied.t_us as f64).into());
        set(&last, "applied_us", (at_us as f64).into());
        set(&hook, "last_applied", last.into());
    } else {
        set(&hook, "last_applied", JsValue::NULL);
    }
    let avatars = js_sys::Array::new();
    for (slot_index, slot) in app.slots.iter().enumerate() {
        let o = js_sys::Object::new();
        set(&o, "url", slot.source.label().into());
        let (channel, ws) = match slot.source.feed() {
            Feed::Channel(c) => (JsValue::from(c.as_str()), JsValue::NULL),
            Feed::Url(u) => (JsValue::NULL, JsValue::from(u.as_str())),
        };
        set(&o, "channel", channel);
        set(&o, "ws", ws);
        set(&o, "loaded", slot.avatar.is_some().into());
        set(
            &o,
            "error",
            slot.error.as_deref().map_or(JsValue::NULL, JsValue::from),
        );
        if let Some(a) = &slot.avatar {
            let bones = js_sys::Object::new();
            for &n in &a.driven_nodes {
                let q = a.pose.rotations[n];
                let v: js_sys::Array = [q.x, q.y, q.z, q.w]
                    .iter()
                    .map(|&x| JsValue::from(x))
                    .collect();
                set(&bones, &a.avatar.nodes[n].name, v.into());
            }
            set(&o, "bones", bones.into());
            let morphs = js_sys::Object::new();
            for &(mesh, target) in &a.driven_targets {
                let name = &a.avatar.meshes[mesh].target_names[target];
                set(&morphs, name, a.pose.weights[mesh][target].into());
            }
            set(&o, "morphs", morphs.into());
            if let Some(weights) = a.expression_weights() {
                let expressions = js_sys::Object::new();
                for (name, w) in weights {
                    set(&expressions, name, w.into());
                }
                set(&o, "expressions", expressions.into());
            }
            set(
                &o,
                "gaze",
                a.gaze().map_or(JsValue::NULL, |[yaw, pitch]| {
                    js_sys::Array::of2(&yaw.into(), &pitch.into()).into()
                }),
            );
            set(&o, "format", a.avatar.format_label().into());
            set(
                &o,
                "mapping",
                a.rig
                    .summary
                    .iter()
                    .map(|s| JsValue::from(s.as_str()))
                    .collect::<js_sys::Array>()
                    .into(),
            );
            let rect = app.head_rect(a, slot_index);
            set(
                &o,
                "head_rect",
                rect.iter()
                    .map(|&x| JsValue::from(x))
                    .collect::<js_sys::Array>()
                    .into(),
            );
        }
        avatars.push(&o);
    }
    set(&hook, "avatars", avatars.into());
    hook.into()
}

/// Per received frame, the values the mapping gives (`kamenTrace()` in the page): lets tests
/// check every frame arrived and correlate the avatar with the tracker whatever the render rate.
pub mod trace {
    use std::cell::RefCell;
    use std::collections::VecDeque;

    use wasm_bindgen::prelude::*;

    const CAPACITY: usize = 5000;

    thread_local! {
        static TRACE: RefCell<Option<VecDeque<serde_json::Value>>> = const { RefCell::new(None) };
    }

    pub fn enabled() -> bool {
        TRACE.with(|t| t.borrow().is_some())
    }

    pub fn record(entry: serde_json::Value) {
        TRACE.with(|t| {
            if let Some(log) = t.borrow_mut().as_mut() {
                if log.len() == CAPACITY {
                    log.pop_front();
                }
                log.push_back(entry);
            }
        });
    }

    /// Starts recording (the first call) and returns the entries so far as a JSON array,
    /// emptying the log.
    #[wasm_bindgen(js_name = kamenTrace)]
    pub fn take() -> String {
        TRACE.with(|t| {
            let mut t = t.borrow_mut();
            let entries: Vec<serde_json::Value> =
                t.get_or_insert_with(VecDeque::new).drain(..).collect();
            serde_json::Value::Array(entries).to_string()
        })
    }
}

/// Avatars a script asks the page to add (`kamenAdd(url)`), as the panel's "add" does.
pub mod requests {
    use std::cell::RefCell;

    use wasm_bindgen::prelude::*;

    thread_local! {
        static ADDED: RefCell<Vec<String>> = const { RefCell::new(Vec::new()) };
    }

    /// Shows the avatar at `url` beside the others from the next frame on.
    #[wasm_bindgen(js_name = kamenAdd)]
    pub fn add(url: String) {
        ADDED.with(|a| a.borrow_mut().push(url));
    }

    pub fn take_added() -> Vec<String> {
        ADDED.with(|a| std::mem::take(&mut *a.borrow_mut()))
    }
}

/// `kamenCapture()`: a promise of the next drawn frame's pixels, `{ width, height, data }`
/// (RGBA rows from the top), read right after drawing.
pub mod capture {
    use std::cell::RefCell;

    use three_d::context::HasContext;
    use wasm_bindgen::prelude::*;

    thread_local! {
        static WAITING: RefCell<Vec<js_sys::Function>> = const { RefCell::new(Vec::new()) };
    }

    #[wasm_bindgen(js_name = kamenCapture)]
    pub fn capture() -> js_sys::Promise {
        js_sys::Promise::new(&mut |resolve, _| WAITING.with(|w| w.borrow_mut().push(resolve)))
    }

    /// Hands the frame just drawn (`width` × `height` physical pixels) to whoever waits for it.
    pub fn deliver(context: &three_d::Context, width: u32, height: u32) {
        let waiting = WAITING.with(|w| std::mem::take(&mut *w.borrow_mut()));
        if waiting.is_empty() {
            return;
        }
        let row = width as usize * 4;
        let mut pixels = vec![0u8; row * height as usize];
        // SAFETY: reads the default framebuffer of the page's own context into `pixels`,
        // which holds exactly width × height RGBA texels.
        unsafe {
            context.bind_framebuffer(three_d::context::FRAMEBUFFER, None);
            context.read_pixels(
                0,
                0,
                width as i32,
                height as i32,
                three_d::context::RGBA,
                three_d::context::UNSIGNED_BYTE,
                three_d::context::PixelPackData::Slice(Some(&mut pixels)),
            );
        }
        let mut top_down = Vec::with_capacity(pixels.len());
        for r in pixels.chunks_exact(row).rev() {
            top_down.extend_from_slice(r);
        }
        let frame = js_sys::Object::new();
        let _ = js_sys::Reflect::set(&frame, &"width".into(), &width.into());
        let _ = js_sys::Reflect::set(&frame, &"height".into(), &height.into());
        let data = js_sys::Uint8Array::from(&top_down[..]);
        let _ = js_sys::Reflect::set(&frame, &"data".into(), &data);
        for resolve in waiting {
            let _ = resolve.call1(&JsValue::NULL, &frame);
        }
    }
}
