//! The page: one animation frame after another, as a short sequence of stages — take what
//! arrived (loads, files, websocket messages), pose the avatars, lay out and draw the panel,
//! draw each avatar in its cell. Loading, feeds, the panel and the test hook live in their own
//! modules (`slots`, `feeds`, `panel`, `hook`).

use std::cell::RefCell;
use std::rc::Rc;
use std::sync::Arc;

use glam::Vec3 as GVec3;
use kamen_avatar::face::Applied;
use three_d::*;
use wasm_bindgen::JsCast;
use web_sys::HtmlCanvasElement;

use crate::dom::{self, Input};
use crate::gpu::GpuAvatar;
use crate::hook::{self, requests};
use crate::layout::{self, Rect, Shot, Subject};
use crate::net::Connection;
use crate::params::{self, AvatarSpec, Background, Feed, PageParams};
use crate::slots::{Catalog, Loaded, Slot, Source, start_load};
use crate::stats::Stats;

pub struct App {
    pub(crate) context: Context,
    /// kamen's own programs and the GL state its draws set.
    pub(crate) draw_cache: crate::program::DrawCache,
    pub(crate) frame_gate: crate::gl::FrameGate,
    pub(crate) canvas: HtmlCanvasElement,
    pub(crate) renderer: String,
    /// Whether the canvas is multisampled.
    pub(crate) antialias: bool,
    /// The orbit the pointer steers (see [`App::camera`]) and its control.
    pub(crate) orbit: Camera,
    pub(crate) control: OrbitControl,
    /// How each loaded avatar is shown, in the order of the slots that hold one.
    pub(crate) shots: Vec<Shot>,
    pub(crate) gui: Option<GUI>,
    /// The panel's rectangle on the page (CSS pixels) and whether it is open, when shown.
    pub(crate) panel_rect: Option<(Rect, bool)>,
    /// Whether the panel is open (it starts closed on narrow or touch screens).
    pub(crate) panel_open: bool,
    pub(crate) input: Rc<RefCell<Input>>,
    pub(crate) slots: Vec<Slot>,
    pub(crate) generation: u32,
    pub(crate) loads: Rc<RefCell<Vec<Loaded>>>,
    pub(crate) catalog: Rc<RefCell<Option<Catalog>>>,
    /// The relay's `/api/backgrounds` (names); empty until it arrived or when it failed.
    pub(crate) backgrounds: Rc<RefCell<Vec<String>>>,
    pub(crate) connections: Vec<Connection>,
    pub(crate) params: PageParams,
    pub(crate) page_errors: Vec<String>,
    pub(crate) shown_errors: Vec<String>,
    pub(crate) front_light: f32,
    pub(crate) back_light: f32,
    pub(crate) background: String,
    pub(crate) channel_edit: String,
    pub(crate) stats: Stats,
    pub(crate) last_frame_ms: f64,
    pub(crate) relayout: bool,
}

fn page_params() -> PageParams {
    let search = dom::window().location().search().unwrap_or_default();
    let mut pairs = Vec::new();
    if let Ok(query) = web_sys::UrlSearchParams::new_with_str(&search) {
        let entries = js_sys::try_iter(&query.entries()).ok().flatten();
        for entry in entries.into_iter().flatten().flatten() {
            let entry: js_sys::Array = entry.unchecked_into();
            if let (Some(k), Some(v)) = (entry.get(0).as_string(), entry.get(1).as_string()) {
                pairs.push((k, v));
            }
        }
    }
    params::parse(&pairs)
}

/// The WebGL renderer's name: UNMASKED_RENDERER_WEBGL from WEBGL_debug_renderer_info when the
/// browser shares it, else RENDERER.
fn renderer_name(gl: &web_sys::WebGl2RenderingContext) -> String {
    gl.get_extension("WEBGL_debug_renderer_info")
        .ok()
        .flatten()
        .and_then(|_| gl.get_parameter(0x9246).ok())
        .and_then(|v| v.as_string())
        .or_else(|| {
            gl.get_parameter(web_sys::WebGl2RenderingContext::RENDERER)
                .ok()
                .and_then(|v| v.as_string())
        })
        .unwrap_or_default()
}

/// The renderer, asked of a throwaway context: a canvas's attributes (MSAA) are fixed by its
/// first context, so the real one is made knowing it.
fn probe_renderer() -> String {
    let Some(gl) = dom::document()
        .create_element("canvas")
        .ok()
        .and_then(|c| c.dyn_into::<HtmlCanvasElement>().ok())
        .and_then(|c| c.get_context("webgl2").ok().flatten())
        .and_then(|c| c.dyn_into::<web_sys::WebGl2RenderingContext>().ok())
    else {
        return String::new();
    };
    let name = renderer_name(&gl);
    if let Ok(Some(lose)) = gl.get_extension("WEBGL_lose_context") {
        lose.unchecked_into::<web_sys::WebglLoseContext>()
            .lose_context();
    }
    name
}

fn create_context(
    canvas: &HtmlCanvasElement,
    antialias: Option<bool>,
) -> Result<(Context, String, bool), String> {
    let antialias = antialias.unwrap_or_else(|| !params::is_software_renderer(&probe_renderer()));
    let attributes = web_sys::WebGlContextAttributes::new();
    attributes.set_alpha(true);
    attributes.set_antialias(antialias);
    attributes.set_premultiplied_alpha(true);
    // Not preserved: preserving makes the browser copy every frame (on software GL a full
    // readback, ~45 ms a frame at 1280×720). Screenshots and tests read the canvas as shown.
    attributes.set_preserve_drawing_buffer(false);
    let gl: web_sys::WebGl2RenderingContext = canvas
        .get_context_with_context_options("webgl2", &attributes)
        .map_err(|e| format!("cannot create a WebGL2 context: {e:?}"))?
        .ok_or("this browser has no WebGL2")?
        .dyn_into()
        .map_err(|_| "not a WebGL2 context")?;
    let renderer = renderer_name(&gl);
    // three-d takes an Arc; the page has one thread.
    #[allow(clippy::arc_with_non_send_sync)]
    let gl = Arc::new(glow::Context::from_webgl2_context(gl));
    let context = Context::from_gl_context(gl).map_err(|e| format!("cannot start three-d: {e}"))?;
    Ok((context, renderer, antialias))
}

/// The page's lights: an ambient one, then two directional ones, which three-d numbers after it.
pub(crate) struct PageLights {
    ambient: AmbientLight,
    front: DirectionalLight,
    back: DirectionalLight,
}

impl PageLights {
    /// In the order the materials' shaders are built for.
    pub(crate) fn all(&self) -> [&dyn Light; 3] {
        [&self.ambient, &self.front, &self.back]
    }
}

impl App {
    pub fn new(canvas: HtmlCanvasElement) -> Result<App, String> {
        let mut params = page_params();
        // The avatars' loader workers get their requests before the WebGL context is made:
        // making it (a throwaway context asking the renderer, then the page's, enabling its
        // extensions one round trip each) takes ~55 ms of the page's thread, which the
        // workers spend fetching and decoding.
        let first_loads = params
            .avatars
            .iter()
            .cloned()
            .map(|spec| start_load(Source::Url(spec), params.load_budget_bytes))
            .collect();
        let (context, renderer, antialias) = create_context(&canvas, params.antialias)?;
        // A page served over https may not open ws:// (mixed content): say so instead of retrying.
        let secure = dom::window()
            .location()
            .protocol()
            .is_ok_and(|p| p == "https:");
        let insecure: std::collections::BTreeSet<String> = params
            .avatars
            .iter()
            .filter_map(|a| match &a.feed {
                Feed::Url(url) if secure && url.starts_with("ws://") => Some(url.clone()),
                _ => None,
            })
            .collect();
        params.errors.extend(insecure.into_iter().map(|url| {
            format!(
                "ws `{url}`: this page is served over https, which cannot open ws:// — use wss://"
            )
        }));
        let input = Rc::new(RefCell::new(Input::default()));
        dom::install_input(&canvas, &input);
        let background = match &params.background {
            Background::Default => "default".to_string(),
            Background::Transparent => "transparent".to_string(),
            Background::Color([r, g, b]) => format!("#{r:02x}{g:02x}{b:02x}"),
            Background::Image(name) => name.clone(),
        };
        dom::set_page_background(&params.background.css());
        // The orbit the mouse and fingers steer, applied to every avatar's own camera: it
        // starts one unit in front of its target.
        let orbit = Camera::new_perspective(
            Viewport::new_at_origo(1, 1),
            vec3(0.0, 0.0, 1.0),
            vec3(0.0, 0.0, 0.0),
            vec3(0.0, 1.0, 0.0),
            degrees(35.0),
            0.01,
            100.0,
        );
        let gui = params.gui.then(|| GUI::new(&context));
        let mut app = App {
            control: OrbitControl::new(vec3(0.0, 0.0, 0.0), 0.2, 6.0),
            orbit,
            shots: Vec::new(),
            panel_rect: None,
            panel_open: !dom::is_narrow_or_touch(),
            channel_edit: params.channel.clone(),
            page_errors: params.errors.clone(),
            draw_cache: crate::program::DrawCache::new(&context),
            frame_gate: crate::gl::FrameGate::new(&context),
            context,
            canvas,
            renderer,
            antialias,
            gui,
            input,
            slots: Vec::new(),
            generation: 0,
            loads: Rc::default(),
            catalog: Rc::default(),
            backgrounds: Rc::default(),
            connections: Vec::new(),
            params,
            shown_errors: Vec::new(),
            front_light: 2.0,
            back_light: 0.8,
            background,
            stats: Stats::default(),
            last_frame_ms: dom::now_ms(),
            relayout: true,
        };
        app.show_started(first_loads);
        app.fetch_catalog();
        Ok(app)
    }

    /// One frame; `false` when it was skipped because the GPU still draws the frames before
    /// (see [`crate::gl::FrameGate`]).
    pub fn frame(&mut self) -> bool {
        let start = dom::now_ms();
        if self.frame_gate.busy(start) {
            self.stats.gated += 1;
            return false;
        }
        self.stats.frame_started(start, start - self.last_frame_ms);
        self.last_frame_ms = start;

        self.take_requests();
        self.take_loads();
        self.resize();
        self.receive();
        let receive_end = dom::now_ms();
        self.stats.stages.receive.add(receive_end - start);

        self.update_avatars();
        let update_end = dom::now_ms();
        self.stats.stages.update.add(update_end - receive_end);

        let mut events: Vec<Event> = self.input.borrow_mut().events.drain(..).collect();
        let actions = self.update_panel(&mut events, start);
        self.act(actions);
        self.control.handle_events(&mut self.orbit, &mut events);
        if self.relayout {
            self.relayout = false;
            self.layout();
        }
        let panel_end = dom::now_ms();
        self.stats.stages.panel.add(panel_end - update_end);

        self.stats.triangles = self.render();
        self.frame_gate.submitted();
        let drawn = self.slots.iter().any(|s| s.avatar.is_some());
        if drawn && self.stats.first_frame_ms.is_none() && self.slots.iter().all(|s| !s.loading) {
            self.stats.first_frame_ms = Some(dom::now_ms());
        }
        self.request_levels();
        hook::capture::deliver(&self.context, self.canvas.width(), self.canvas.height());
        let render_end = dom::now_ms();
        self.stats.stages.render.add(render_end - panel_end);

        self.show_messages();
        self.stats.stages.total.add(dom::now_ms() - start);
        true
    }

    /// Files dropped on the page replace the avatars; `kamenAdd(url)` adds one.
    fn take_requests(&mut self) {
        let dropped: Vec<web_sys::File> = self.input.borrow_mut().dropped.drain(..).collect();
        if let Some(file) = dropped.into_iter().next() {
            let feed = self.params.default_feed();
            self.show(vec![Source::File(file, feed)]);
        }
        for url in requests::take_added() {
            let spec = AvatarSpec {
                url,
                feed: self.params.default_feed(),
                config: None,
            };
            self.add(Source::Url(spec));
        }
    }

    /// Poses every avatar for now (uploads the morphed vertices and joints that changed).
    fn update_avatars(&mut self) {
        let now_us = dom::epoch_us();
        let mut newest: Option<Applied> = None;
        for a in self.slots.iter_mut().filter_map(|s| s.avatar.as_mut()) {
            a.update(now_us);
            if let Some(applied) = a.timeline.applied()
                && newest.is_none_or(|n| applied.t_us > n.t_us)
            {
                newest = Some(applied);
            }
        }
        if let Some(applied) = newest
            && self.stats.last_applied.is_none_or(|(a, _)| a != applied)
        {
            self.stats.last_applied = Some((applied, now_us));
            self.stats.latency_ms = Some(now_us.saturating_sub(applied.t_us) as f64 / 1000.0);
        }
    }

    /// Lays out the panel (when shown) and returns what was clicked; a moved or resized panel
    /// lays the avatars out again in the room it leaves.
    fn update_panel(&mut self, events: &mut [Event], now_ms: f64) -> Vec<crate::panel::Action> {
        let mut actions = Vec::new();
        let Some(mut gui) = self.gui.take() else {
            return actions;
        };
        let viewport = Viewport::new_at_origo(self.canvas.width(), self.canvas.height());
        let mut panel_rect = None;
        gui.update(events, now_ms, viewport, dom::pixel_ratio() as f32, |ui| {
            let (a, rect) = self.panel(ui);
            actions = a;
            panel_rect = rect;
        });
        self.gui = Some(gui);
        let moved = match (panel_rect, self.panel_rect) {
            (Some((a, open_a)), Some((b, open_b))) => {
                open_a != open_b
                    || (a.x - b.x).abs() + (a.y - b.y).abs() + (a.w - b.w).abs() + (a.h - b.h).abs()
                        > 2.0
            }
            (a, b) => a.is_some() != b.is_some(),
        };
        if moved {
            self.panel_rect = panel_rect;
            self.relayout = true;
        }
        actions
    }

    /// Each avatar's cell and camera in the part of the page the panel leaves free.
    pub(crate) fn layout(&mut self) {
        let subjects: Vec<Subject> = self
            .slots
            .iter()
            .filter_map(|s| s.avatar.as_ref())
            .map(|a| {
                let rest = kamen_avatar::world_matrices(
                    &a.avatar,
                    &kamen_avatar::Pose::rest(&a.avatar).rotations,
                    glam::Mat4::IDENTITY,
                );
                Subject {
                    head: a.rest_head,
                    head_bone: a.rig.head.map(|h| rest[h].transform_point3(GVec3::ZERO)),
                    scale: a.rig.scale,
                    camera: a.rig.camera.clone(),
                }
            })
            .collect();
        let page = Rect {
            x: 0.0,
            y: 0.0,
            w: self.canvas.client_width().max(1) as f32,
            h: self.canvas.client_height().max(1) as f32,
        };
        let panel = self.panel_rect.map(|(rect, _)| rect);
        self.shots = layout::frame(&subjects, layout::free_area(page, panel));
        let avatars = self.slots.iter_mut().filter_map(|s| s.avatar.as_mut());
        for (avatar, shot) in avatars.zip(&self.shots) {
            avatar.placement = shot.placement;
        }
    }

    fn resize(&mut self) {
        let ratio = dom::pixel_ratio();
        let w = (self.canvas.client_width() as f64 * ratio).round().max(1.0) as u32;
        let h = (self.canvas.client_height() as f64 * ratio)
            .round()
            .max(1.0) as u32;
        if w != self.canvas.width() || h != self.canvas.height() {
            self.canvas.set_width(w);
            self.canvas.set_height(h);
            self.relayout = true;
        }
    }

    /// The camera of `shot` as the orbit turns and zooms it, on its cell of the canvas.
    pub(crate) fn camera(&self, shot: &Shot) -> Camera {
        let (eye, target) = self.orbited(shot);
        let ratio = dom::pixel_ratio() as f32;
        let css_h = self.canvas.client_height() as f32;
        let c = shot.cell;
        let viewport = Viewport {
            x: (c.x * ratio).round() as i32,
            y: ((css_h - c.y - c.h) * ratio).round() as i32,
            width: (c.w * ratio).round().max(1.0) as u32,
            height: (c.h * ratio).round().max(1.0) as u32,
        };
        let up = self.orbit.up();
        let mut camera = Camera::new_perspective(
            viewport,
            vec3(eye.x, eye.y, eye.z),
            vec3(target.x, target.y, target.z),
            up,
            degrees(shot.fov_deg),
            0.01,
            100.0,
        );
        // The one the materials' shaders are built for.
        camera.tone_mapping = crate::surface::TONE_MAPPING;
        camera
    }

    /// `shot`'s eye and target after the orbit's turn and zoom.
    pub(crate) fn orbited(&self, shot: &Shot) -> (GVec3, GVec3) {
        let p = self.orbit.position();
        let dir = GVec3::new(p.x, p.y, p.z);
        let turn = glam::Quat::from_rotation_arc(GVec3::Z, dir.normalize_or(GVec3::Z));
        let eye = shot.target + turn * (shot.eye - shot.target) * dir.length();
        (eye, shot.target)
    }

    /// The lights as the panel sets them.
    pub(crate) fn lights(&self) -> PageLights {
        PageLights {
            ambient: AmbientLight::new(&self.context, 0.35, Srgba::WHITE),
            front: DirectionalLight::new(
                &self.context,
                self.front_light,
                Srgba::WHITE,
                vec3(-0.4, -0.4, -1.0),
            ),
            back: DirectionalLight::new(
                &self.context,
                self.back_light,
                Srgba::new(220, 230, 255, 255),
                vec3(0.4, -0.3, 1.0),
            ),
        }
    }

    /// Clears the canvas, draws each avatar in its cell, then the panel; returns the triangles
    /// drawn.
    fn render(&self) -> crate::stats::Triangles {
        let (w, h) = (self.canvas.width(), self.canvas.height());
        let page_lights = self.lights();
        let lights = page_lights.all();
        let scene_lights = crate::mtoon::SceneLights::of(
            &page_lights.ambient,
            &[&page_lights.front, &page_lights.back],
        );
        if crate::snapshot::enabled() {
            crate::snapshot::record(self.snapshot(&scene_lights).to_string());
        }
        let screen = RenderTarget::screen(&self.context, w, h);
        screen.clear(ClearState::color_and_depth(0.0, 0.0, 0.0, 0.0, 1.0));
        let avatars = self.slots.iter().filter_map(|s| s.avatar.as_ref());
        let mut triangles = crate::stats::Triangles::default();
        // three-d's clear (and last frame's egui) set state behind kamen's draws.
        self.draw_cache.state.forget();
        let _ = screen.write::<RendererError>(|| {
            for (a, shot) in avatars.zip(&self.shots) {
                let camera = self.camera(shot);
                triangles += a.render(
                    &self.draw_cache,
                    &camera,
                    &lights,
                    &scene_lights,
                    self.params.vertex_lighting,
                );
            }
            Ok(())
        });
        if let Some(gui) = &self.gui {
            let _ = screen.write(|| gui.render());
        }
        triangles
    }

    /// The notice and the error lines on the page.
    fn show_messages(&mut self) {
        let notice = self.notice();
        dom::set_notice(notice.as_deref());
        let errors = self.errors();
        if errors != self.shown_errors {
            dom::show_errors(&errors);
            self.shown_errors = errors;
        }
    }

    /// This frame's avatars, each with its camera, and the lights (see [`crate::snapshot`]);
    /// `camera` is the first avatar's.
    fn snapshot(&self, lights: &crate::mtoon::SceneLights) -> serde_json::Value {
        let matrix = |m: Mat4| -> Vec<f32> {
            let c: [[f32; 4]; 4] = m.into();
            c.iter().flatten().copied().collect()
        };
        let camera_json = |camera: &Camera| {
            let p = camera.position();
            let v = camera.viewport();
            serde_json::json!({
                "view": matrix(camera.view()),
                "projection": matrix(camera.projection()),
                "position": [p.x, p.y, p.z],
                "viewport": [v.width, v.height],
            })
        };
        let avatars: Vec<serde_json::Value> = self
            .slots
            .iter()
            .filter_map(|s| Some((s.source.label(), s.avatar.as_ref()?)))
            .zip(&self.shots)
            .map(|((url, a), shot)| {
                let mut v = a.snapshot();
                v["url"] = url.into();
                v["camera"] = camera_json(&self.camera(shot));
                v
            })
            .collect();
        let first = avatars
            .first()
            .map_or(serde_json::Value::Null, |a| a["camera"].clone());
        serde_json::json!({
            "avatars": avatars,
            "camera": first,
            "lights": {
                "ambient": lights.ambient,
                "directional": lights.directional.iter().map(|(d, c)| serde_json::json!({"towards": d.to_array(), "color": c})).collect::<Vec<_>>(),
            },
        })
    }

    pub(crate) fn errors(&self) -> Vec<String> {
        let mut errors = self.page_errors.clone();
        errors.extend(self.slots.iter().filter_map(|s| s.error.clone()));
        errors
    }

    /// The head's square on the page, CSS pixels `[x, y, width, height]`, of the avatar in
    /// `slot`.
    pub(crate) fn head_rect(&self, a: &GpuAvatar, slot: usize) -> [f64; 4] {
        let index = self.slots[..slot]
            .iter()
            .filter(|s| s.avatar.is_some())
            .count();
        let Some(shot) = self.shots.get(index) else {
            return [0.0; 4];
        };
        let (eye, target) = self.orbited(shot);
        let seen = Shot {
            eye,
            target,
            ..shot.clone()
        };
        let (x, y, half) = layout::project(&seen, a.head_position(), a.head_radius());
        let half = half.max(1.0);
        [x - half, y - half, 2.0 * half, 2.0 * half].map(f64::from)
    }
}
