//! kamen-animator: the browser page (wasm + WebGL2 through three-d) that skins glTF and VRM
//! avatars from the relay's face frames. Avatar logic lives in `kamen-avatar`; this crate is
//! the thin browser edge: canvas, events, websocket, GPU buffers, panel and test hook.

pub mod catalog;
pub mod joints;
pub mod layout;
pub mod params;

#[cfg(target_arch = "wasm32")]
mod app;
#[cfg(target_arch = "wasm32")]
mod dom;
#[cfg(target_arch = "wasm32")]
mod feeds;
#[cfg(target_arch = "wasm32")]
mod geometry;
#[cfg(target_arch = "wasm32")]
mod gl;
#[cfg(target_arch = "wasm32")]
mod gpu;
#[cfg(target_arch = "wasm32")]
mod hook;
#[cfg(target_arch = "wasm32")]
mod loader;
#[cfg(target_arch = "wasm32")]
mod mtoon;
#[cfg(target_arch = "wasm32")]
mod net;
#[cfg(target_arch = "wasm32")]
mod panel;
#[cfg(target_arch = "wasm32")]
mod program;
#[cfg(target_arch = "wasm32")]
mod slots;
#[cfg(target_arch = "wasm32")]
mod snapshot;
#[cfg(target_arch = "wasm32")]
mod stats;
#[cfg(target_arch = "wasm32")]
mod surface;

#[cfg(target_arch = "wasm32")]
mod web {
    use std::cell::RefCell;
    use std::rc::Rc;

    use wasm_bindgen::JsCast;
    use wasm_bindgen::prelude::*;

    use crate::app::App;
    use crate::dom;

    type Frame = Closure<dyn FnMut()>;

    /// How long the page waits before asking again whether the GPU is free.
    const POLL_MS: i32 = 2;

    /// Entry point, called by index.html once the module is ready (not on instantiation: the
    /// avatar loader worker instantiates the same module and must not start a page).
    #[wasm_bindgen]
    pub fn start() {
        std::panic::set_hook(Box::new(|info| {
            let message = format!("kamen-animator stopped: {info}");
            web_sys::console::error_1(&message.as_str().into());
            dom::show_errors(&[message]);
        }));
        let canvas: web_sys::HtmlCanvasElement = match dom::document()
            .get_element_by_id("kamen-canvas")
            .and_then(|e| e.dyn_into().ok())
        {
            Some(c) => c,
            None => {
                dom::show_errors(&["the page has no <canvas id=\"kamen-canvas\">".into()]);
                return;
            }
        };
        let app = match App::new(canvas) {
            Ok(app) => Rc::new(RefCell::new(app)),
            Err(e) => {
                dom::show_errors(&[e]);
                return;
            }
        };
        crate::hook::install(&app);
        // Each animation frame draws and asks for the next. While the GPU is busy (the frame
        // gate), the page tries again on a short timer instead and draws as soon as it is
        // free: an animation frame that draws nothing still costs the browser a composite of
        // the whole page (on software GL without a frame limit, kamen.glb waited 9 animation
        // frames per frame drawn, and the GPU process spent more than half its time on them).
        let tick: Rc<RefCell<Option<Frame>>> = Rc::new(RefCell::new(None));
        let next = tick.clone();
        *tick.borrow_mut() = Some(Closure::new(move || {
            let drawn = app.borrow_mut().frame();
            if let Some(cb) = next.borrow().as_ref() {
                let window = dom::window();
                let _ = if drawn {
                    window.request_animation_frame(cb.as_ref().unchecked_ref())
                } else {
                    window.set_timeout_with_callback_and_timeout_and_arguments_0(
                        cb.as_ref().unchecked_ref(),
                        POLL_MS,
                    )
                };
            }
        }));
        if let Some(cb) = tick.borrow().as_ref() {
            let _ = dom::window().request_animation_frame(cb.as_ref().unchecked_ref());
        }
    }
}
