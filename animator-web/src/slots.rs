//! The avatars the page shows: where each comes from, loading them (fetched and decoded in
//! the loader worker), replacing them and adding one beside the others.

use std::cell::RefCell;
use std::pin::Pin;

use kamen_avatar::lod::AvatarLevels;
use kamen_avatar::{Avatar, Config, Rig};

use crate::app::App;
use crate::catalog::CatalogEntry;
use crate::dom;
use crate::gpu::GpuAvatar;
use crate::loader::{self, AvatarFile, PendingLevels};
use crate::params::{self, AvatarSpec, Feed};

/// Where an avatar comes from, and the feed it follows.
#[derive(Clone)]
pub(crate) enum Source {
    Url(AvatarSpec),
    File(web_sys::File, Feed),
}

impl Source {
    /// The URL or file name.
    pub(crate) fn label(&self) -> String {
        match self {
            Source::Url(spec) => spec.url.clone(),
            Source::File(file, _) => file.name(),
        }
    }

    pub(crate) fn feed(&self) -> &Feed {
        match self {
            Source::Url(spec) => &spec.feed,
            Source::File(_, feed) => feed,
        }
    }

    pub(crate) fn set_feed(&mut self, to: Feed) {
        match self {
            Source::Url(spec) => spec.feed = to,
            Source::File(_, feed) => *feed = to,
        }
    }
}

/// A finished load, picked up by the frame loop: what was loaded (the relay's first avatar
/// once resolved), the avatar and its mapping.
pub(crate) struct Loaded {
    pub(crate) slot: usize,
    pub(crate) generation: u32,
    pub(crate) arrival: Arrival,
}

/// What a load delivers: the avatar (or why not) with its loader worker, then, asked for, its
/// levels of detail.
pub(crate) enum Arrival {
    Avatar(Box<LoadResult>),
    Levels(AvatarLevels),
}

/// The relay's `/api/avatars`, or why it could not be read.
pub(crate) type Catalog = Result<Vec<CatalogEntry>, String>;

pub(crate) struct Slot {
    /// Kept to show the avatar again (the panel's "add") and to follow another feed.
    pub(crate) source: Source,
    pub(crate) avatar: Option<GpuAvatar>,
    pub(crate) error: Option<String>,
    pub(crate) loading: bool,
    /// The loader worker, until the avatar's levels of detail are asked for.
    pub(crate) pending_levels: Option<PendingLevels>,
}

/// What a load gives: what was loaded, the avatar, its mapping and its loader worker.
type LoadResult = Result<(Source, Avatar, Rig, PendingLevels), String>;

/// A config's text on its way (`None`: an optional one that is not there).
type ConfigText = Pin<Box<dyn Future<Output = Result<Option<String>, String>>>>;

/// An avatar whose load has started: its worker has the request (and a config it needs is
/// being fetched); `finish` gives the result.
pub(crate) struct StartedLoad {
    source: Source,
    finish: Pin<Box<dyn Future<Output = LoadResult>>>,
}

/// Starts loading `source` now, not when the returned load is first awaited, so that the
/// worker fetches and decodes (and the config travels) while the page does other work.
pub(crate) fn start_load(source: Source, budget_bytes: u64) -> StartedLoad {
    let label = source.label();
    let (loading, config) = match &source {
        Source::File(file, _) => (
            loader::start(AvatarFile::Dropped(file), &label, budget_bytes),
            None,
        ),
        Source::Url(spec) => {
            let is_default = spec.url == params::DEFAULT_AVATAR;
            let url = dom::resolve_url(&spec.url, ".");
            let loading = loader::start(AvatarFile::Url(&url), &label, budget_bytes);
            // A default avatar's config is optional (a 404 is no error), a named one's is not.
            let config: Option<(ConfigText, String)> = match spec.config.clone() {
                Some(c) => {
                    let text = dom::fetch_text(&c);
                    Some((Box::pin(async move { text.await.map(Some) }), c))
                }
                None if is_default => Some((
                    Box::pin(dom::fetch_optional_text(params::DEFAULT_CONFIG)),
                    params::DEFAULT_CONFIG.to_string(),
                )),
                None => None,
            };
            (loading, config)
        }
    };
    let finish = {
        let source = source.clone();
        async move {
            let (avatar, levels) = loading?.finish().await?;
            let config = match config {
                Some((text, url)) => text
                    .await?
                    .map(|t| Config::parse(&t).map_err(|e| format!("{url}: {e}")))
                    .transpose()?,
                None => None,
            };
            let rig = Rig::new(&avatar, config.as_ref()).map_err(|e| format!("{label}: {e}"))?;
            Ok((source, avatar, rig, levels))
        }
    };
    StartedLoad {
        source,
        finish: Box::pin(finish),
    }
}

/// Hands a load's avatar (or error) to the page.
fn deliver(loads: &RefCell<Vec<Loaded>>, slot: usize, generation: u32, result: LoadResult) {
    loads.borrow_mut().push(Loaded {
        slot,
        generation,
        arrival: Arrival::Avatar(Box::new(result)),
    });
}

impl App {
    pub(crate) fn fetch_catalog(&self) {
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
    pub(crate) fn show(&mut self, sources: Vec<Source>) {
        let budget = self.params.load_budget_bytes;
        let loads = sources.into_iter().map(|s| start_load(s, budget)).collect();
        self.show_started(loads);
    }

    /// Replaces the shown avatars with ones whose loads have started.
    pub(crate) fn show_started(&mut self, loads: Vec<StartedLoad>) {
        self.generation += 1;
        self.slots.clear();
        for load in loads {
            self.add_started(load);
        }
    }

    /// Shows one more avatar beside the others (which stay as they are) and starts loading it.
    pub(crate) fn add(&mut self, source: Source) {
        let load = start_load(source, self.params.load_budget_bytes);
        self.add_started(load);
    }

    fn add_started(&mut self, load: StartedLoad) {
        let slot = self.slots.len();
        self.slots.push(Slot {
            source: load.source,
            avatar: None,
            error: None,
            loading: true,
            pending_levels: None,
        });
        self.sync_connections();
        let loads = self.loads.clone();
        let generation = self.generation;
        wasm_bindgen_futures::spawn_local(async move {
            let result = load.finish.await;
            deliver(&loads, slot, generation, result);
        });
    }

    pub(crate) fn take_loads(&mut self) {
        let loads: Vec<Loaded> = self.loads.borrow_mut().drain(..).collect();
        if loads.is_empty() {
            return;
        }
        let lights = self.lights();
        for load in loads {
            if load.generation != self.generation {
                continue;
            }
            let Some(slot) = self.slots.get_mut(load.slot) else {
                continue;
            };
            let result = match load.arrival {
                Arrival::Avatar(result) => *result,
                Arrival::Levels(levels) => {
                    if let Some(avatar) = &mut slot.avatar
                        && let Err(e) = avatar.set_levels(&levels)
                    {
                        slot.error = Some(format!("levels of detail: {e}"));
                    }
                    continue;
                }
            };
            slot.loading = false;
            match result {
                Ok((mut source, avatar, rig, levels)) => {
                    // The feed may have changed while it loaded: the slot's is the current one.
                    source.set_feed(slot.source.feed().clone());
                    let label = source.label();
                    slot.source = source;
                    let created = GpuAvatar::new(
                        &self.context,
                        &self.draw_cache,
                        &lights.all(),
                        avatar,
                        rig,
                        self.params.vrm_rendering,
                    );
                    match created {
                        Ok(mut gpu) => {
                            gpu.timeline.smoothing = self.params.smoothing;
                            slot.avatar = Some(gpu);
                            slot.pending_levels = Some(levels);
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

    /// Once every avatar has been drawn, asks the loader workers for the levels of detail
    /// (they are built after, not beside, the first frame's uploads and shader compiles), or,
    /// with `?lod=0`, lets the workers go.
    pub(crate) fn request_levels(&mut self) {
        if !self.params.levels_of_detail {
            self.slots
                .iter_mut()
                .for_each(|s| drop(s.pending_levels.take()));
            return;
        }
        if self.stats.first_frame_ms.is_none() {
            return;
        }
        let generation = self.generation;
        for (slot, s) in self.slots.iter_mut().enumerate() {
            let Some(pending) = s.pending_levels.take() else {
                continue;
            };
            let loads = self.loads.clone();
            wasm_bindgen_futures::spawn_local(async move {
                if let Some(levels) = pending.levels().await {
                    loads.borrow_mut().push(Loaded {
                        slot,
                        generation,
                        arrival: Arrival::Levels(levels),
                    });
                }
            });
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
            pending_levels: None,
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
                start_load(Source::Url(spec), budget).finish.await
            }
            .await;
            deliver(&loads, 0, generation, result);
        });
    }
}

pub(crate) trait FormatLabel {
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
