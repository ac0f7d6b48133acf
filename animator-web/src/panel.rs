//! The panel (egui): the shown avatars, the relay's avatars (show / add), the scene, the
//! connection and the figures. On narrow or touch screens it starts closed, as a small button,
//! and it is never wider or taller than the page.

use crate::app::App;
use crate::catalog::CatalogEntry;
use crate::dom;
use crate::layout::Rect;
use three_d::egui;

use crate::params::{self, AvatarSpec, Background};
use crate::slots::{FormatLabel, Source};

pub(crate) enum Action {
    Show(CatalogEntry, bool),
    Channel(String),
}

fn short(url: &str) -> &str {
    url.rsplit('/').next().unwrap_or(url)
}

/// The panel's margin to the page's edges, CSS pixels.
const MARGIN: f32 = 8.0;
/// Its widest, on a large page.
const MAX_WIDTH: f32 = 330.0;

impl App {
    /// Draws the panel; returns what was clicked, where the panel is and whether it is open.
    /// Closed, it is a small button (one tap opens it); open, a window with a close button.
    pub(crate) fn panel(&mut self, ui: &mut egui::Ui) -> (Vec<Action>, Option<(Rect, bool)>) {
        let mut actions = Vec::new();
        let page = ui.ctx().content_rect();
        let to_rect = |r: egui::Rect| Rect {
            x: r.min.x,
            y: r.min.y,
            w: r.width(),
            h: r.height(),
        };
        if !self.panel_open {
            let button = egui::Area::new(egui::Id::new("kamen-panel-button"))
                .anchor(egui::Align2::RIGHT_TOP, [-MARGIN, MARGIN])
                .show(ui.ctx(), |ui| {
                    let label = egui::RichText::new("≡ kamen").size(16.0);
                    if ui.button(label).clicked() {
                        self.panel_open = true;
                    }
                });
            return (actions, Some((to_rect(button.response.rect), false)));
        }
        // The window's own frame and scroll bar come around its contents.
        let spacing = &ui.style().spacing;
        let frame = spacing.window_margin.sum().x + spacing.scroll.bar_width + 4.0;
        let width = (page.width() - 2.0 * MARGIN).clamp(120.0, MAX_WIDTH) - frame;
        let mut open = true;
        let shown = egui::Window::new("kamen")
            .open(&mut open)
            .collapsible(false)
            .anchor(egui::Align2::RIGHT_TOP, [-MARGIN, MARGIN])
            .resizable(false)
            .constrain(true)
            .max_width(width)
            .max_height((page.height() - 2.0 * MARGIN).max(60.0))
            .vscroll(true)
            .show(ui.ctx(), |ui| {
                ui.set_max_width(width);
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
                            ui.horizontal_wrapped(|ui| {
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
                    ui.add(
                        egui::TextEdit::singleline(&mut self.background)
                            .desired_width(ui.available_width()),
                    );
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
                    // The button first from the right: the field takes what is left.
                    let right = egui::Layout::right_to_left(egui::Align::Center);
                    ui.with_layout(right, |ui| {
                        if ui.button("follow").clicked() {
                            actions.push(Action::Channel(self.channel_edit.clone()));
                        }
                        ui.add(
                            egui::TextEdit::singleline(&mut self.channel_edit)
                                .desired_width(ui.available_width()),
                        );
                    });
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
                    s.fps, s.frame_ms.0, s.stages.update.0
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
        self.panel_open = open;
        let state = shown.map(|r| (to_rect(r.response.rect), open));
        (actions, state)
    }

    pub(crate) fn act(&mut self, actions: Vec<Action>) {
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
}
