//! The page: loads avatars, follows relay channels (or `?ws=` websockets), renders every
//! animation frame, draws the panel and publishes the test hook `window.kamen`.

use std::cell::RefCell;
use std::rc::Rc;
use std::sync::Arc;

use glam::Vec3 as GVec3;
use kamen_avatar::face::Applied;
use kamen_avatar::{Avatar, Config, Rig};
use kamen_protocol::{Control, Incoming, parse_incoming};
use three_d::*;
use wasm_bindgen::JsCast;
use wasm_bindgen::prelude::*;
use web_sys::HtmlCanvasElement;

use crate::catalog::CatalogEntry;
use crate::dom::{self, Input};
use crate::gpu::GpuAvatar;
use crate::layout::{self, Subject};
use crate::loader::{self, AvatarFile};
use crate::net::Connection;
use crate::params::{self, AvatarSpec, Background, Feed, PageParams};

/// Where an avatar comes from, and the feed it follows.
#[derive(Clone)]
enum Source {
    Url(AvatarSpec),
    File(web_sys::File, Feed),
}

impl Source {
    /// The URL or file name.
    fn label(&self) -> String {
        match self {
            Source::Url(spec) => spec.url.clone(),
            Source::File(file, _) => file.name(),
        }
    }

    fn feed(&self) -> &Feed {
        match self {
            Source::Url(spec) => &spec.feed,
            Source::File(_, feed) => feed,
        }
    }

    fn set_feed(&mut self, to: Feed) {
        match self {
            Source::Url(spec) => spec.feed = to,
            Source::File(_, feed) => *feed = to,
        }
    }
}

/// A finished load, picked up by the frame loop: what was loaded (the relay's first avatar
/// once resolved), the avatar and its mapping.
struct Loaded {
    slot: usize,
    generation: u32,
    result: Result<(Source, Avatar, Rig), String>,
}

/// The relay's `/api/avatars`, or why it could not be read.
type Catalog = Result<Vec<CatalogEntry>, String>;

#[derive(Default)]
struct Stats {
    frames: u64,
    messages: u64,
    /// Messages that were neither frames nor control messages (a `?ws=` server forwards
    /// anything), and why the last one was.
    ignored: u64,
    last_ignored: Option<String>,
    fps: f64,
    frame_ms: f64,
    update_ms: f64,
    /// Panel (egui) layout and drawing, ms.
    gui_ms: f64,
    message_rate: f64,
    latency_ms: Option<f64>,
    last_applied: Option<(Applied, u64)>,
    window_start_ms: f64,
    window_frames: u64,
    window_messages: u64,
}

struct Slot {
    /// Kept to show the avatar again (the panel's "add") and to follow another feed.
    source: Source,
    avatar: Option<GpuAvatar>,
    error: Option<String>,
    loading: bool,
}

pub struct App {
    context: Context,
    canvas: HtmlCanvasElement,
    renderer: String,
    /// Whether the canvas is multisampled.
    antialias: bool,
    camera: Camera,
    control: OrbitControl,
    gui: Option<GUI>,
    input: Rc<RefCell<Input>>,
    slots: Vec<Slot>,
    generation: u32,
    loads: Rc<RefCell<Vec<Loaded>>>,
    catalog: Rc<RefCell<Option<Catalog>>>,
    /// The relay's `/api/backgrounds` (names); empty until it arrived or when it failed.
    backgrounds: Rc<RefCell<Vec<String>>>,
    connections: Vec<Connection>,
    params: PageParams,
    page_errors: Vec<String>,
    shown_errors: Vec<String>,
    front_light: f32,
    back_light: f32,
    background: String,
    channel_edit: String,
    stats: Stats,
    last_frame_ms: f64,
    relayout: bool,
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
    // Lets tests and screenshots read the canvas after the frame.
    attributes.set_preserve_drawing_buffer(true);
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

async fn load_avatar(source: Source, budget_bytes: u64) -> Result<(Source, Avatar, Rig), String> {
    let label = source.label();
    let (avatar, config_url, optional_config) = match &source {
        Source::File(file, _) => {
            let avatar = loader::load(AvatarFile::Dropped(file), &label, budget_bytes).await?;
            (avatar, None, false)
        }
        Source::Url(spec) => {
            let is_default = spec.url == params::DEFAULT_AVATAR;
            let url = dom::resolve_url(&spec.url, ".");
            let avatar = loader::load(AvatarFile::Url(&url), &label, budget_bytes).await?;
            let (config, optional) = match spec.config.clone() {
                Some(c) => (Some(c), false),
                None if is_default => (Some(params::DEFAULT_CONFIG.to_string()), true),
                None => (None, false),
            };
            (avatar, config, optional)
        }
    };
    let config = match config_url {
        Some(url) => {
            let text = if optional_config {
                dom::fetch_optional_text(&url).await?
            } else {
                Some(dom::fetch_text(&url).await?)
            };
            text.map(|t| Config::parse(&t).map_err(|e| format!("{url}: {e}")))
                .transpose()?
        }
        None => None,
    };
    let rig = Rig::new(&avatar, config.as_ref()).map_err(|e| format!("{label}: {e}"))?;
    Ok((source, avatar, rig))
}

impl App {
    pub fn new(canvas: HtmlCanvasElement) -> Result<App, String> {
        let mut params = page_params();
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
        let viewport = Viewport::new_at_origo(canvas.width().max(1), canvas.height().max(1));
        let camera = Camera::new_perspective(
            viewport,
            vec3(0.0, 1.5, 1.0),
            vec3(0.0, 1.5, 0.0),
            vec3(0.0, 1.0, 0.0),
            degrees(35.0),
            0.01,
            100.0,
        );
        let gui = params.gui.then(|| GUI::new(&context));
        let mut app = App {
            control: OrbitControl::new(vec3(0.0, 1.5, 0.0), 0.1, 20.0),
            channel_edit: params.channel.clone(),
            page_errors: params.errors.clone(),
            context,
            canvas,
            renderer,
            antialias,
            camera,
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
        let sources = app
            .params
            .avatars
            .iter()
            .cloned()
            .map(Source::Url)
            .collect();
        app.show(sources);
        app.fetch_catalog();
        Ok(app)
    }

    fn fetch_catalog(&self) {
        let catalog = self.catalog.clone();
        wasm_bindgen_futures::spawn_local(async move {
            let result = match dom::fetch_text("/api/avatars").await {
                Ok(text) => serde_json::from_str::<Vec<CatalogEntry>>(&text)
                    .map_err(|e| format!("/api/avatars: {e}")),
                Err(e) => Err(e),
            };
            *catalog.borrow_mut() = Some(result);
        });
        let backgrounds = self.backgrounds.clone();
        wasm_bindgen_futures::spawn_local(async move {
            // Only the panel's menu needs them: without the list, names can still be typed.
            if let Ok(names) = dom::fetch_text("/api/backgrounds")
                .await
                .and_then(|t| serde_json::from_str::<Vec<String>>(&t).map_err(|e| e.to_string()))
            {
                *backgrounds.borrow_mut() = names;
            }
        });
    }

    /// Replaces the shown avatars and starts loading them.
    fn show(&mut self, sources: Vec<Source>) {
        self.generation += 1;
        self.slots.clear();
        for source in sources {
            self.add(source);
        }
    }

    /// Shows one more avatar beside the others (which stay as they are) and starts loading it.
    fn add(&mut self, source: Source) {
        let slot = self.slots.len();
        self.slots.push(Slot {
            source: source.clone(),
            avatar: None,
            error: None,
            loading: true,
        });
        self.sync_connections();
        let loads = self.loads.clone();
        let generation = self.generation;
        let budget = self.params.load_budget_bytes;
        wasm_bindgen_futures::spawn_local(async move {
            let result = load_avatar(source, budget).await;
            loads.borrow_mut().push(Loaded {
                slot,
                generation,
                result,
            });
        });
    }

    /// One connection per feed some avatar follows.
    fn sync_connections(&mut self) {
        let mut wanted: Vec<Feed> = self.slots.iter().map(|s| s.source.feed().clone()).collect();
        wanted.sort();
        wanted.dedup();
        self.connections.retain(|c| wanted.contains(&c.feed));
        for feed in wanted {
            if !self.connections.iter().any(|c| c.feed == feed) {
                self.connections.push(Connection::open(&feed));
            }
        }
    }

    fn take_loads(&mut self) {
        let loads: Vec<Loaded> = self.loads.borrow_mut().drain(..).collect();
        for load in loads {
            if load.generation != self.generation {
                continue;
            }
            let Some(slot) = self.slots.get_mut(load.slot) else {
                continue;
            };
            slot.loading = false;
            match load.result {
                Ok((mut source, avatar, rig)) => {
                    // The feed may have changed while it loaded: the slot's is the current one.
                    source.set_feed(slot.source.feed().clone());
                    let label = source.label();
                    slot.source = source;
                    match GpuAvatar::new(&self.context, avatar, rig) {
                        Ok(mut gpu) => {
                            gpu.timeline.smoothing = self.params.smoothing;
                            slot.avatar = Some(gpu);
                            self.relayout = true;
                        }
                        Err(e) => slot.error = Some(format!("{label}: {e}")),
                    }
                }
                Err(e) => {
                    let missing_default = self.params.default_avatar
                        && slot.source.label() == params::DEFAULT_AVATAR
                        && e.contains("HTTP 404");
                    if missing_default {
                        self.show_first_catalog_avatar();
                        return;
                    }
                    slot.error = Some(e);
                }
            }
        }
    }

    /// The default avatar is not on the relay yet: show the first one it has, when it has any.
    fn show_first_catalog_avatar(&mut self) {
        let loads = self.loads.clone();
        self.generation += 1;
        let generation = self.generation;
        let feed = self.params.default_feed();
        let budget = self.params.load_budget_bytes;
        self.slots = vec![Slot {
            source: Source::Url(AvatarSpec {
                url: "(first avatar of /api/avatars)".into(),
                feed: feed.clone(),
                config: None,
            }),
            avatar: None,
            error: None,
            loading: true,
        }];
        wasm_bindgen_futures::spawn_local(async move {
            let result = async {
                let text = dom::fetch_text("/api/avatars").await?;
                let list: Vec<CatalogEntry> =
                    serde_json::from_str(&text).map_err(|e| format!("/api/avatars: {e}"))?;
                let first = list.first().ok_or_else(|| {
                    format!(
                        "{} is missing and the relay lists no avatars: pass ?avatar=URL",
                        params::DEFAULT_AVATAR
                    )
                })?;
                let spec = AvatarSpec {
                    url: first.url.clone(),
                    feed,
                    config: first.config(),
                };
                load_avatar(Source::Url(spec), budget).await
            }
            .await;
            loads.borrow_mut().push(Loaded {
                slot: 0,
                generation,
                result,
            });
        });
    }

    fn layout(&mut self) {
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
        if subjects.is_empty() {
            return;
        }
        let aspect = self.canvas.width() as f32 / self.canvas.height().max(1) as f32;
        let framing = layout::frame(&subjects, aspect);
        let avatars = self.slots.iter_mut().filter_map(|s| s.avatar.as_mut());
        for (avatar, placement) in avatars.zip(&framing.placements) {
            avatar.placement = *placement;
        }
        let (e, t) = (framing.eye, framing.target);
        self.camera.set_view(
            vec3(e.x, e.y, e.z),
            vec3(t.x, t.y, t.z),
            vec3(0.0, 1.0, 0.0),
        );
        self.camera
            .set_perspective_projection(degrees(framing.fov_deg), 0.01, 100.0);
        let distance = (e - t).length();
        self.control = OrbitControl::new(vec3(t.x, t.y, t.z), distance * 0.2, distance * 6.0);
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
        self.camera.set_viewport(Viewport::new_at_origo(w, h));
    }

    fn receive(&mut self) {
        for connection in &self.connections {
            let messages: Vec<(String, u64)> =
                connection.link.borrow_mut().inbox.drain(..).collect();
            for (text, now_us) in messages {
                let feed = &connection.feed;
                match parse_incoming(&text) {
                    Ok(Incoming::Frame(frame)) => {
                        self.stats.messages += 1;
                        deliver(&mut self.slots, feed, frame.seq, frame.t_us, now_us, |t| {
                            t.push(&frame, now_us)
                        });
                    }
                    Ok(Incoming::Thesis(legacy)) => {
                        // No sequence number nor timestamp: the arrival stands for both.
                        self.stats.messages += 1;
                        let seq = self.stats.messages;
                        deliver(&mut self.slots, feed, seq, now_us, now_us, |t| {
                            t.push_thesis(&legacy, seq, now_us)
                        });
                    }
                    Ok(Incoming::Control(control)) => {
                        let publisher = match control {
                            Control::Welcome { publisher, .. } => publisher,
                            Control::PublisherGone { .. } => false,
                            Control::PublisherBack { .. } => true,
                        };
                        connection.link.borrow_mut().publisher = Some(publisher);
                    }
                    Err(e) => {
                        self.stats.ignored += 1;
                        // Logged at 1, 2, 4, 8, … so a stream of garbage cannot flood the console.
                        if self.stats.ignored.is_power_of_two() {
                            web_sys::console::warn_1(
                                &format!(
                                    "kamen: ignored a message from {} ({} so far): {e}",
                                    feed.describe(),
                                    self.stats.ignored
                                )
                                .into(),
                            );
                        }
                        self.stats.last_ignored = Some(e.to_string());
                    }
                }
            }
        }
    }

    fn notice(&self) -> Option<String> {
        let now = dom::now_ms();
        let mut parts = Vec::new();
        for c in &self.connections {
            let link = c.link.borrow();
            let to = match &c.feed {
                Feed::Channel(channel) => format!("the relay (channel {channel})"),
                Feed::Url(url) => url.clone(),
            };
            if link.gave_up() {
                let why = link
                    .last_close
                    .as_deref()
                    .unwrap_or("refused by the browser");
                parts.push(format!("Cannot connect to {to}: {why}"));
            } else if !link.connected {
                let retry = link
                    .retry_at_ms
                    .map(|t| {
                        format!(
                            " — reconnecting in {:.0} s",
                            ((t - now) / 1000.0).max(0.0).ceil()
                        )
                    })
                    .unwrap_or_else(|| " — connecting…".into());
                if link.ever_connected {
                    parts.push(format!(
                        "Connection to {to} lost{retry}; the avatar holds its last pose."
                    ));
                } else {
                    parts.push(format!("Not connected to {to}{retry}"));
                }
            } else if link.publisher == Some(false) {
                parts.push(format!(
                    "No tracker is publishing on {} yet.",
                    c.feed.describe()
                ));
            }
        }
        (!parts.is_empty()).then(|| parts.join("\n"))
    }

    fn errors(&self) -> Vec<String> {
        let mut errors = self.page_errors.clone();
        errors.extend(self.slots.iter().filter_map(|s| s.error.clone()));
        errors
    }

    fn panel(&mut self, ui: &mut egui::Ui) -> Vec<Action> {
        let mut actions = Vec::new();
        egui::Window::new("kamen")
            .anchor(egui::Align2::RIGHT_TOP, [-8.0, 8.0])
            .default_open(true)
            .resizable(false)
            .show(ui.ctx(), |ui| {
                ui.heading("Avatars");
                for s in &self.slots {
                    let status = match (&s.avatar, &s.error, s.loading) {
                        (Some(a), _, _) => format!(
                            "{} · {} bones, {} morphs driven",
                            a.avatar.format_label(),
                            a.driven_nodes.len(),
                            a.driven_targets.len()
                        ),
                        (_, Some(_), _) => "error (see message)".into(),
                        _ => "loading…".into(),
                    };
                    ui.label(format!(
                        "{} @{}",
                        short(&s.source.label()),
                        s.source.feed().name()
                    ));
                    ui.small(status);
                }
                ui.collapsing("Relay's avatars", |ui| match &*self.catalog.borrow() {
                    None => {
                        ui.label("loading /api/avatars…");
                    }
                    Some(Err(e)) => {
                        ui.label(e.as_str());
                    }
                    Some(Ok(list)) if list.is_empty() => {
                        ui.label("none");
                    }
                    Some(Ok(list)) => {
                        for entry in list {
                            ui.horizontal(|ui| {
                                ui.label(entry.name.as_str());
                                if ui.button("show").clicked() {
                                    actions.push(Action::Show(entry.clone(), false));
                                }
                                if ui.button("add").clicked() {
                                    actions.push(Action::Show(entry.clone(), true));
                                }
                            });
                        }
                    }
                });
                ui.small("Drop a .glb or .vrm file on the page to show it.");
                ui.separator();
                ui.heading("Scene");
                let before = self.background.clone();
                egui::ComboBox::from_label("background")
                    .selected_text(self.background.clone())
                    .show_ui(ui, |ui| {
                        let generated = self.backgrounds.borrow();
                        let fixed = ["default", "transparent", "#000000", "#ffffff", "#00b140"];
                        for b in fixed
                            .into_iter()
                            .chain(generated.iter().map(String::as_str))
                        {
                            ui.selectable_value(&mut self.background, b.to_string(), b);
                        }
                    });
                ui.horizontal(|ui| {
                    ui.label("image");
                    ui.text_edit_singleline(&mut self.background);
                });
                if self.background != before
                    && let Ok(b) = Background::parse(&self.background)
                {
                    dom::set_page_background(&b.css());
                }
                ui.add(egui::Slider::new(&mut self.front_light, 0.0..=5.0).text("front light"));
                ui.add(egui::Slider::new(&mut self.back_light, 0.0..=5.0).text("back light"));
                if ui.button("reframe").clicked() {
                    self.relayout = true;
                }
                ui.separator();
                ui.heading("Connection");
                ui.horizontal(|ui| {
                    ui.label("channel");
                    ui.text_edit_singleline(&mut self.channel_edit);
                    if ui.button("follow").clicked() {
                        actions.push(Action::Channel(self.channel_edit.clone()));
                    }
                });
                for c in &self.connections {
                    let link = c.link.borrow();
                    let state = match (link.connected, link.publisher) {
                        (true, Some(true)) => "connected, tracker live",
                        (true, Some(false)) => "connected, no tracker",
                        (true, None) => "connected",
                        (false, _) => "disconnected",
                    };
                    ui.label(format!("{}: {state}", c.feed.describe()));
                }
                let s = &self.stats;
                ui.label(format!(
                    "{:.0} FPS · frame {:.1} ms · update {:.2} ms",
                    s.fps, s.frame_ms, s.update_ms
                ));
                if let Some(why) = &s.last_ignored {
                    ui.small(format!("{} messages ignored, the last: {why}", s.ignored));
                }
                ui.label(format!(
                    "{:.0} messages/s · latency {}",
                    s.message_rate,
                    s.latency_ms.map_or("–".into(), |l| format!("{l:.0} ms"))
                ));
                ui.small(format!(
                    "{} · MSAA {}",
                    self.renderer,
                    if self.antialias { "on" } else { "off" }
                ));
            });
        actions
    }

    fn act(&mut self, actions: Vec<Action>) {
        for action in actions {
            match action {
                Action::Show(entry, add) => {
                    let spec = AvatarSpec {
                        url: entry.url.clone(),
                        feed: self.params.default_feed(),
                        config: entry.config(),
                    };
                    if add {
                        self.add(Source::Url(spec));
                    } else {
                        self.show(vec![Source::Url(spec)]);
                    }
                }
                Action::Channel(channel) => {
                    let pairs = [("channel".to_string(), channel.clone())];
                    let parsed = params::parse(&pairs);
                    if parsed.errors.is_empty() {
                        // Following a relay channel leaves any `?ws=` websocket.
                        self.params.channel = parsed.channel;
                        self.params.ws = None;
                        let feed = self.params.default_feed();
                        for s in &mut self.slots {
                            s.source.set_feed(feed.clone());
                            if let Some(a) = &mut s.avatar {
                                // Another sender: its clock, pacing and groups start afresh.
                                let smoothing = a.timeline.smoothing;
                                a.timeline = kamen_avatar::Timeline::default();
                                a.timeline.smoothing = smoothing;
                            }
                        }
                        self.sync_connections();
                    }
                }
            }
        }
    }

    /// One animation frame.
    pub fn frame(&mut self) {
        let start = dom::now_ms();
        let dt = start - self.last_frame_ms;
        self.last_frame_ms = start;
        self.stats.frames += 1;
        self.stats.frame_ms += (dt - self.stats.frame_ms) * 0.1;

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
        self.take_loads();
        self.resize();
        if self.relayout {
            self.relayout = false;
            self.layout();
        }
        self.receive();

        let update_start = dom::now_ms();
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
        let update_ms = dom::now_ms() - update_start;
        self.stats.update_ms += (update_ms - self.stats.update_ms) * 0.1;
        if let Some(applied) = newest
            && self.stats.last_applied.is_none_or(|(a, _)| a != applied)
        {
            self.stats.last_applied = Some((applied, now_us));
            self.stats.latency_ms = Some(now_us.saturating_sub(applied.t_us) as f64 / 1000.0);
        }

        let mut events: Vec<Event> = self.input.borrow_mut().events.drain(..).collect();
        let viewport = self.camera.viewport();
        let mut actions = Vec::new();
        let gui_start = dom::now_ms();
        if let Some(mut gui) = self.gui.take() {
            gui.update(
                &mut events,
                start,
                viewport,
                dom::pixel_ratio() as f32,
                |ui| {
                    actions = self.panel(ui);
                },
            );
            self.gui = Some(gui);
        }
        let gui_update_ms = dom::now_ms() - gui_start;
        self.act(actions);
        self.control.handle_events(&mut self.camera, &mut events);

        let ambient = AmbientLight::new(&self.context, 0.35, Srgba::WHITE);
        let front = DirectionalLight::new(
            &self.context,
            self.front_light,
            Srgba::WHITE,
            vec3(-0.4, -0.4, -1.0),
        );
        let back = DirectionalLight::new(
            &self.context,
            self.back_light,
            Srgba::new(220, 230, 255, 255),
            vec3(0.4, -0.3, 1.0),
        );
        let lights: [&dyn Light; 3] = [&ambient, &front, &back];
        let screen = RenderTarget::screen(&self.context, viewport.width, viewport.height);
        screen.clear(ClearState::color_and_depth(0.0, 0.0, 0.0, 0.0, 1.0));
        let camera = &self.camera;
        let slots = &self.slots;
        let _ = screen.write::<RendererError>(|| {
            for a in slots.iter().filter_map(|s| s.avatar.as_ref()) {
                a.render(camera, &lights);
            }
            Ok(())
        });
        if let Some(gui) = &self.gui {
            let render_start = dom::now_ms();
            let _ = screen.write(|| gui.render());
            let gui_ms = gui_update_ms + dom::now_ms() - render_start;
            self.stats.gui_ms += (gui_ms - self.stats.gui_ms) * 0.1;
        }

        let elapsed = start - self.stats.window_start_ms;
        if elapsed >= 1000.0 {
            let s = &mut self.stats;
            s.fps = (s.frames - s.window_frames) as f64 * 1000.0 / elapsed;
            s.message_rate = (s.messages - s.window_messages) as f64 * 1000.0 / elapsed;
            s.window_start_ms = start;
            s.window_frames = s.frames;
            s.window_messages = s.messages;
        }
        let notice = self.notice();
        dom::set_notice(notice.as_deref());
        let errors = self.errors();
        if errors != self.shown_errors {
            dom::show_errors(&errors);
            self.shown_errors = errors.clone();
        }
        self.publish_hook(notice, &errors);
    }

    fn publish_hook(&self, notice: Option<String>, errors: &[String]) {
        let hook = js_sys::Object::new();
        let set = |o: &js_sys::Object, k: &str, v: JsValue| {
            let _ = js_sys::Reflect::set(o, &k.into(), &v);
        };
        let s = &self.stats;
        set(&hook, "fps", s.fps.into());
        set(&hook, "frames", (s.frames as f64).into());
        set(&hook, "messages", (s.messages as f64).into());
        set(&hook, "ignored", (s.ignored as f64).into());
        let connected = !self.connections.is_empty()
            && self.connections.iter().all(|c| c.link.borrow().connected);
        set(&hook, "connected", connected.into());
        set(&hook, "channel", self.params.channel.as_str().into());
        set(
            &hook,
            "ws",
            self.params
                .ws
                .as_deref()
                .map_or(JsValue::NULL, JsValue::from),
        );
        set(&hook, "renderer", self.renderer.as_str().into());
        set(&hook, "antialias", self.antialias.into());
        set(&hook, "frame_ms", s.frame_ms.into());
        set(&hook, "update_ms", s.update_ms.into());
        set(&hook, "gui_ms", s.gui_ms.into());
        set(&hook, "message_rate", s.message_rate.into());
        set(
            &hook,
            "latency_ms",
            s.latency_ms.map_or(JsValue::NULL, JsValue::from),
        );
        set(&hook, "notice", notice.map_or(JsValue::NULL, |n| n.into()));
        let ready = self.slots.iter().all(|slot| !slot.loading);
        set(&hook, "ready", ready.into());
        set(
            &hook,
            "errors",
            errors
                .iter()
                .map(|e| JsValue::from(e.as_str()))
                .collect::<js_sys::Array>()
                .into(),
        );
        set(
            &hook,
            "canvas",
            js_sys::Array::of2(&self.canvas.width().into(), &self.canvas.height().into()).into(),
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
        for slot in &self.slots {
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
                let rect = self.head_rect(a);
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
        let _ = js_sys::Reflect::set(&dom::window(), &"kamen".into(), &hook);
    }

    /// The head's square on the page, CSS pixels `[x, y, width, height]`.
    fn head_rect(&self, a: &GpuAvatar) -> [f64; 4] {
        let c = a.head_position();
        let r = a.head_radius();
        let view_projection = self.camera.projection() * self.camera.view();
        let project = |p: GVec3| {
            let clip = view_projection * vec4(p.x, p.y, p.z, 1.0);
            (clip.x / clip.w, clip.y / clip.w)
        };
        let up = self.camera.up();
        let (cx, cy) = project(c);
        let (_, ty) = project(c + GVec3::new(up.x, up.y, up.z) * r);
        let css_w = self.canvas.client_width() as f64;
        let css_h = self.canvas.client_height() as f64;
        let x = (cx as f64 * 0.5 + 0.5) * css_w;
        let y = (0.5 - cy as f64 * 0.5) * css_h;
        let half = ((ty - cy).abs() as f64 * 0.5 * css_h).max(1.0);
        [x - half, y - half, 2.0 * half, 2.0 * half]
    }
}

/// Hands a received message to every avatar following `feed` (`push` adds it to a timeline),
/// recording it in the trace when that is on.
fn deliver(
    slots: &mut [Slot],
    feed: &Feed,
    seq: u64,
    t_us: u64,
    now_us: u64,
    push: impl Fn(&mut kamen_avatar::Timeline),
) {
    let avatars = slots
        .iter_mut()
        .filter_map(|s| Some((s.source.feed(), s.avatar.as_mut()?)));
    for (i, (follows, a)) in avatars.enumerate() {
        if follows == feed {
            push(&mut a.timeline);
            if trace::enabled() {
                let mut entry = a.trace_entry(seq, t_us, now_us);
                entry["avatar"] = i.into();
                trace::record(entry);
            }
        }
    }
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
mod requests {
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

enum Action {
    Show(CatalogEntry, bool),
    Channel(String),
}

fn short(url: &str) -> &str {
    url.rsplit('/').next().unwrap_or(url)
}

trait FormatLabel {
    fn format_label(&self) -> &'static str;
}

impl FormatLabel for Avatar {
    fn format_label(&self) -> &'static str {
        match self.format {
            kamen_avatar::Format::Gltf => "glTF",
            kamen_avatar::Format::Vrm0 => "VRM 0.x",
            kamen_avatar::Format::Vrm1 => "VRM 1.0",
        }
    }
}
