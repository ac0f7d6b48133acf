//! Browser plumbing: clocks, fetch, the page's notice and error boxes, and DOM input events
//! turned into three-d events (mouse, wheel, one-finger orbit, two-finger pinch, keys).

use std::cell::RefCell;
use std::rc::Rc;

use three_d::{Event, Key, Modifiers, MouseButton, PhysicalPoint};
use wasm_bindgen::JsCast;
use wasm_bindgen::prelude::*;
use wasm_bindgen_futures::JsFuture;
use web_sys::{HtmlCanvasElement, HtmlElement, KeyboardEvent, MouseEvent, TouchEvent, WheelEvent};

pub fn window() -> web_sys::Window {
    web_sys::window().expect("a browser window")
}

pub fn document() -> web_sys::Document {
    window().document().expect("a document")
}

/// Monotonic milliseconds (performance.now()).
pub fn now_ms() -> f64 {
    window().performance().map(|p| p.now()).unwrap_or(0.0)
}

/// Wall clock, microseconds since the Unix epoch (what frames' `t_us` use).
pub fn epoch_us() -> u64 {
    (js_sys::Date::now() * 1000.0) as u64
}

pub fn js_error(e: JsValue) -> String {
    e.as_string()
        .or_else(|| {
            e.dyn_ref::<js_sys::Error>()
                .map(|e| String::from(e.message()))
        })
        .unwrap_or_else(|| format!("{e:?}"))
}

/// The text at `url`, `None` on 404 (an optional file). The request is sent when this is
/// called, not when the answer is first awaited, so it travels beside other work.
pub fn fetch_optional_text(
    url: &str,
) -> impl Future<Output = Result<Option<String>, String>> + 'static {
    let request = JsFuture::from(window().fetch_with_str(url));
    let url = url.to_string();
    async move {
        let response = request
            .await
            .map_err(|e| format!("{url}: {}", js_error(e)))?;
        let response: web_sys::Response = response.dyn_into().map_err(js_error)?;
        if response.status() == 404 {
            return Ok(None);
        }
        if !response.ok() {
            return Err(format!("{url}: HTTP {}", response.status()));
        }
        let text = JsFuture::from(response.text().map_err(js_error)?)
            .await
            .map_err(|e| format!("{url}: {}", js_error(e)))?;
        Ok(text.as_string())
    }
}

/// The text at `url` (sent when called, as [`fetch_optional_text`]).
pub fn fetch_text(url: &str) -> impl Future<Output = Result<String, String>> + 'static {
    let text = fetch_optional_text(url);
    let url = url.to_string();
    async move { text.await?.ok_or_else(|| format!("{url}: HTTP 404")) }
}

/// `relative` resolved against `base` (itself relative to the page).
pub fn resolve_url(relative: &str, base: &str) -> String {
    let page = window().location().href().unwrap_or_default();
    web_sys::Url::new_with_base(base, &page)
        .and_then(|b| web_sys::Url::new_with_base(relative, &b.href()))
        .map(|u| u.href())
        .unwrap_or_else(|_| relative.to_string())
}

fn element(id: &str) -> Option<HtmlElement> {
    document().get_element_by_id(id)?.dyn_into().ok()
}

/// Shows (or, with `None`, hides) the connection notice.
pub fn set_notice(text: Option<&str>) {
    if let Some(el) = element("kamen-notice") {
        match text {
            Some(t) => {
                if el.text_content().as_deref() != Some(t) {
                    el.set_text_content(Some(t));
                }
                let _ = el.style().set_property("display", "block");
            }
            None => {
                let _ = el.style().set_property("display", "none");
            }
        }
    }
}

/// Lists the page's errors (broken avatar, unsupported extension, bad config, …).
pub fn show_errors(errors: &[String]) {
    if let Some(el) = element("kamen-errors") {
        el.set_inner_html("");
        for e in errors {
            if let Ok(line) = document().create_element("div") {
                line.set_text_content(Some(e));
                let _ = el.append_child(&line);
            }
        }
        let display = if errors.is_empty() { "none" } else { "block" };
        let _ = el.style().set_property("display", display);
    }
}

pub fn set_page_background(css: &str) {
    if let Some(body) = document().body() {
        let _ = body.style().set_property("background", css);
    }
    if let Some(html) = document().document_element()
        && let Ok(html) = html.dyn_into::<HtmlElement>()
    {
        let transparent = css == "transparent";
        let _ = html
            .style()
            .set_property("background", if transparent { "transparent" } else { "" });
    }
}

/// Input state shared between DOM listeners and the frame loop.
#[derive(Default)]
pub struct Input {
    pub events: Vec<Event>,
    pressed: Option<MouseButton>,
    last: Option<(f32, f32)>,
    pinch: Option<f32>,
    modifiers: Modifiers,
    /// Files dropped on the page.
    pub dropped: Vec<web_sys::File>,
}

/// The device pixel ratio used for the canvas (capped: phones report 3–4).
/// A phone or a tablet: a narrow page, or a screen driven by touch.
pub fn is_narrow_or_touch() -> bool {
    let w = window();
    let narrow = w
        .inner_width()
        .ok()
        .and_then(|v| v.as_f64())
        .is_some_and(|px| px < 600.0);
    narrow || w.navigator().max_touch_points() > 0
}

pub fn pixel_ratio() -> f64 {
    window().device_pixel_ratio().clamp(1.0, 2.0)
}

fn point(canvas: &HtmlCanvasElement, x: f64, y: f64) -> PhysicalPoint {
    let rect = canvas.get_bounding_client_rect();
    let ratio = canvas.width() as f64 / rect.width().max(1.0);
    PhysicalPoint {
        x: ((x - rect.left()) * ratio) as f32,
        y: (canvas.height() as f64 - (y - rect.top()) * ratio) as f32,
    }
}

fn modifiers(ctrl: bool, shift: bool, alt: bool, meta: bool) -> Modifiers {
    Modifiers {
        alt,
        ctrl,
        shift,
        command: ctrl || meta,
    }
}

fn button(b: i16) -> Option<MouseButton> {
    match b {
        0 => Some(MouseButton::Left),
        1 => Some(MouseButton::Middle),
        2 => Some(MouseButton::Right),
        _ => None,
    }
}

fn key(name: &str) -> Option<Key> {
    Some(match name {
        "ArrowDown" => Key::ArrowDown,
        "ArrowLeft" => Key::ArrowLeft,
        "ArrowRight" => Key::ArrowRight,
        "ArrowUp" => Key::ArrowUp,
        "Escape" => Key::Escape,
        "Tab" => Key::Tab,
        "Backspace" => Key::Backspace,
        "Enter" => Key::Enter,
        "Delete" => Key::Delete,
        "Home" => Key::Home,
        "End" => Key::End,
        _ => return None,
    })
}

fn listen<E: wasm_bindgen::convert::FromWasmAbi + 'static>(
    target: &web_sys::EventTarget,
    name: &str,
    handler: impl FnMut(E) + 'static,
) {
    let closure = Closure::<dyn FnMut(E)>::new(handler);
    let options = web_sys::AddEventListenerOptions::new();
    options.set_passive(false);
    let _ = target.add_event_listener_with_callback_and_add_event_listener_options(
        name,
        closure.as_ref().unchecked_ref(),
        &options,
    );
    // Listeners live as long as the page.
    closure.forget();
}

fn touches(e: &TouchEvent) -> Vec<(f64, f64)> {
    let list = e.touches();
    (0..list.length())
        .filter_map(|i| list.get(i))
        .map(|t| (t.client_x() as f64, t.client_y() as f64))
        .collect()
}

/// Installs the canvas and page listeners.
pub fn install_input(canvas: &HtmlCanvasElement, input: &Rc<RefCell<Input>>) {
    let target: &web_sys::EventTarget = canvas.as_ref();
    {
        let (input, canvas) = (input.clone(), canvas.clone());
        listen(target, "mousedown", move |e: MouseEvent| {
            let mut i = input.borrow_mut();
            let m = modifiers(e.ctrl_key(), e.shift_key(), e.alt_key(), e.meta_key());
            if let Some(b) = button(e.button()) {
                i.pressed = Some(b);
                i.last = Some((e.client_x() as f32, e.client_y() as f32));
                i.events.push(Event::MousePress {
                    button: b,
                    position: point(&canvas, e.client_x() as f64, e.client_y() as f64),
                    modifiers: m,
                    handled: false,
                });
            }
        });
    }
    {
        let (input, canvas) = (input.clone(), canvas.clone());
        let up = move |e: MouseEvent| {
            let mut i = input.borrow_mut();
            if let Some(b) = button(e.button()) {
                i.pressed = None;
                let m = i.modifiers;
                i.events.push(Event::MouseRelease {
                    button: b,
                    position: point(&canvas, e.client_x() as f64, e.client_y() as f64),
                    modifiers: m,
                    handled: false,
                });
            }
        };
        listen(window().as_ref(), "mouseup", up);
    }
    {
        let (input, canvas) = (input.clone(), canvas.clone());
        listen(target, "mousemove", move |e: MouseEvent| {
            let mut i = input.borrow_mut();
            let now = (e.client_x() as f32, e.client_y() as f32);
            let delta = i.last.map_or((0.0, 0.0), |l| (now.0 - l.0, now.1 - l.1));
            i.last = Some(now);
            let (button, modifiers) = (i.pressed, i.modifiers);
            i.events.push(Event::MouseMotion {
                button,
                delta,
                position: point(&canvas, now.0 as f64, now.1 as f64),
                modifiers,
                handled: false,
            });
        });
    }
    {
        let (input, canvas) = (input.clone(), canvas.clone());
        listen(target, "wheel", move |e: WheelEvent| {
            e.prevent_default();
            // Pixels, lines or pages → roughly pixels, scaled like three-d's own window does.
            let unit = match e.delta_mode() {
                1 => 24.0,
                2 => 240.0,
                _ => 0.24,
            };
            let mut i = input.borrow_mut();
            let modifiers = i.modifiers;
            i.events.push(Event::MouseWheel {
                delta: (-(e.delta_x() * unit) as f32, -(e.delta_y() * unit) as f32),
                position: point(&canvas, e.client_x() as f64, e.client_y() as f64),
                modifiers,
                handled: false,
            });
        });
    }
    {
        let input = input.clone();
        listen(target, "contextmenu", move |e: MouseEvent| {
            e.prevent_default();
            input.borrow_mut().pressed = None;
        });
    }
    for name in ["touchstart", "touchmove", "touchend", "touchcancel"] {
        let (input, canvas) = (input.clone(), canvas.clone());
        let kind = name.to_string();
        listen(target, name, move |e: TouchEvent| {
            e.prevent_default();
            let mut i = input.borrow_mut();
            let t = touches(&e);
            let modifiers = i.modifiers;
            match t.as_slice() {
                [(x, y)] => {
                    let now = (*x as f32, *y as f32);
                    let position = point(&canvas, *x, *y);
                    if i.pressed.is_none() || kind == "touchstart" {
                        i.pressed = Some(MouseButton::Left);
                        i.last = Some(now);
                        i.events.push(Event::MousePress {
                            button: MouseButton::Left,
                            position,
                            modifiers,
                            handled: false,
                        });
                    } else {
                        let delta = i.last.map_or((0.0, 0.0), |l| (now.0 - l.0, now.1 - l.1));
                        i.last = Some(now);
                        i.events.push(Event::MouseMotion {
                            button: Some(MouseButton::Left),
                            delta,
                            position,
                            modifiers,
                            handled: false,
                        });
                    }
                    i.pinch = None;
                }
                [(x0, y0), (x1, y1), ..] => {
                    let distance = ((x1 - x0).powi(2) + (y1 - y0).powi(2)).sqrt() as f32;
                    if let Some(before) = i.pinch {
                        i.events.push(Event::PinchGesture {
                            delta: (distance - before) / before.max(1.0),
                            position: point(&canvas, (x0 + x1) / 2.0, (y0 + y1) / 2.0),
                            modifiers,
                            handled: false,
                        });
                    }
                    i.pinch = Some(distance);
                    i.pressed = None;
                }
                [] => {
                    if let Some(b) = i.pressed.take() {
                        let (x, y) = i.last.unwrap_or((0.0, 0.0));
                        i.events.push(Event::MouseRelease {
                            button: b,
                            position: point(&canvas, x as f64, y as f64),
                            modifiers,
                            handled: false,
                        });
                    }
                    i.pinch = None;
                }
            }
        });
    }
    for name in ["keydown", "keyup"] {
        let input = input.clone();
        let down = name == "keydown";
        listen(window().as_ref(), name, move |e: KeyboardEvent| {
            let mut i = input.borrow_mut();
            let m = modifiers(e.ctrl_key(), e.shift_key(), e.alt_key(), e.meta_key());
            if m != i.modifiers {
                i.modifiers = m;
                i.events.push(Event::ModifiersChange { modifiers: m });
            }
            let name = e.key();
            if let Some(k) = key(&name) {
                i.events.push(if down {
                    Event::KeyPress {
                        kind: k,
                        modifiers: m,
                        handled: false,
                    }
                } else {
                    Event::KeyRelease {
                        kind: k,
                        modifiers: m,
                        handled: false,
                    }
                });
            } else if down && name.chars().count() == 1 && !m.ctrl && !m.command {
                i.events.push(Event::Text(name));
            }
        });
    }
    for name in ["dragover", "dragenter"] {
        listen(window().as_ref(), name, move |e: web_sys::DragEvent| {
            e.prevent_default();
        });
    }
    {
        let input = input.clone();
        listen(window().as_ref(), "drop", move |e: web_sys::DragEvent| {
            e.prevent_default();
            let Some(files) = e.data_transfer().and_then(|d| d.files()) else {
                return;
            };
            let mut i = input.borrow_mut();
            i.dropped
                .extend((0..files.length()).filter_map(|k| files.get(k)));
        });
    }
}
