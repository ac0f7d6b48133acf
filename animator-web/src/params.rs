//! The page's URL parameters, parsed without the browser so they unit-test natively.

use kamen_protocol::valid_channel_name;

/// The channel used when the URL names none.
pub const DEFAULT_CHANNEL: &str = "default";
/// The avatar shown when the URL names none (made by kamen's avatar generator).
pub const DEFAULT_AVATAR: &str = "/avatars/kamen.glb";
/// Its config, used when the relay has it.
pub const DEFAULT_CONFIG: &str = "/configs/kamen.json";

/// Where an avatar's frames come from.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub enum Feed {
    /// A channel of the page's own relay: `/ws/sub/{channel}` (kamen frames only).
    Channel(String),
    /// Any websocket, as given: `kamen-relay --legacy`'s `/` or the thesis's own server, where
    /// the thesis's flat messages travel.
    Url(String),
}

impl Feed {
    /// The channel name, or the URL.
    pub fn name(&self) -> &str {
        match self {
            Feed::Channel(c) | Feed::Url(c) => c,
        }
    }

    /// For messages: `channel NAME` or the URL.
    pub fn describe(&self) -> String {
        match self {
            Feed::Channel(c) => format!("channel {c}"),
            Feed::Url(u) => u.clone(),
        }
    }
}

/// Checks a websocket URL (`ws://` or `wss://`, a host, an optional port, no spaces).
pub fn parse_ws_url(value: &str) -> Result<String, String> {
    let v = value.trim();
    let bad = || {
        format!(
            "ws `{v}`: expected a ws:// or wss:// URL with a host, e.g. ws://192.168.1.20:8765/"
        )
    };
    let rest = v
        .strip_prefix("ws://")
        .or_else(|| v.strip_prefix("wss://"))
        .ok_or_else(bad)?;
    if v.chars().any(|c| c.is_whitespace() || c.is_control()) {
        return Err(bad());
    }
    let authority = rest.split(['/', '?', '#']).next().unwrap_or_default();
    let host_port = authority.rsplit('@').next().unwrap_or_default();
    let (host, port) = match host_port.strip_prefix('[') {
        // An IPv6 literal: `[::1]:8765`.
        Some(v6) => {
            let (host, after) = v6.split_once(']').ok_or_else(bad)?;
            let port = match after {
                "" => None,
                p => Some(p.strip_prefix(':').ok_or_else(bad)?),
            };
            (host, port)
        }
        None => match host_port.rsplit_once(':') {
            Some((h, p)) => (h, Some(p)),
            None => (host_port, None),
        },
    };
    let host_ok = !host.is_empty()
        && host
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "-._~%:".contains(c));
    let port_ok = port.is_none_or(|p| p.parse::<u16>().is_ok_and(|n| n > 0));
    if host_ok && port_ok {
        Ok(v.to_string())
    } else {
        Err(bad())
    }
}

/// One avatar to show, with where its frames come from.
#[derive(Debug, Clone, PartialEq)]
pub struct AvatarSpec {
    pub url: String,
    pub feed: Feed,
    /// A config URL, if one was given for it.
    pub config: Option<String>,
}

#[derive(Debug, Clone, PartialEq)]
pub enum Background {
    /// The page's own gradient.
    Default,
    Transparent,
    Color([u8; 3]),
    /// `/backgrounds/<name>.png`.
    Image(String),
}

impl Background {
    pub fn parse(value: &str) -> Result<Background, String> {
        let v = value.trim();
        if v.is_empty() || v == "default" {
            return Ok(Background::Default);
        }
        if v == "transparent" {
            return Ok(Background::Transparent);
        }
        if let Some(hex) = v.strip_prefix('#') {
            let ok = hex.len() == 6 && hex.chars().all(|c| c.is_ascii_hexdigit());
            if !ok {
                return Err(format!("background `{v}`: expected #rrggbb"));
            }
            let byte = |i: usize| u8::from_str_radix(&hex[i..i + 2], 16).expect("hex digits");
            return Ok(Background::Color([byte(0), byte(2), byte(4)]));
        }
        let ok = v
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
        if !ok {
            return Err(format!(
                "background `{v}`: expected a name (letters, digits, - and _), #rrggbb or transparent"
            ));
        }
        Ok(Background::Image(v.to_string()))
    }

    /// The CSS `background` of the page.
    pub fn css(&self) -> String {
        match self {
            Background::Default => {
                "radial-gradient(ellipse at 50% 35%, #4a5568 0%, #1a202c 75%)".into()
            }
            Background::Transparent => "transparent".into(),
            Background::Color([r, g, b]) => format!("#{r:02x}{g:02x}{b:02x}"),
            Background::Image(name) => {
                format!("#1a202c url(/backgrounds/{name}.png) center / cover no-repeat")
            }
        }
    }
}

/// Whether a WebGL renderer string names a rasterizer running on the CPU. The canvas is not
/// multisampled there unless `?antialias=1`: 4× MSAA costs about half of every frame.
pub fn is_software_renderer(renderer: &str) -> bool {
    let r = renderer.to_ascii_lowercase();
    [
        "swiftshader",
        "llvmpipe",
        "softpipe",
        "software",
        "basic render",
    ]
    .iter()
    .any(|name| r.contains(name))
}

/// Everything the URL asks for.
#[derive(Debug, Clone, PartialEq)]
pub struct PageParams {
    pub channel: String,
    /// `?ws=URL`: the websocket avatars follow instead of `channel`.
    pub ws: Option<String>,
    pub avatars: Vec<AvatarSpec>,
    /// No `?avatar`: the default avatar is shown (with its config when the relay has it).
    pub default_avatar: bool,
    pub background: Background,
    pub gui: bool,
    /// Interpolate between frames (`?smooth=0` shows each frame as it arrives).
    pub smoothing: bool,
    /// `?antialias=0|1` (MSAA); `None`: on, except on [software renderers](is_software_renderer).
    pub antialias: Option<bool>,
    /// `?budget=MiB`: the most memory one avatar may take once decoded.
    pub load_budget_bytes: u64,
    /// `?vrm=0` draws VRMs as plain glTF (no MToon, no spring bones): for comparisons.
    pub vrm_rendering: bool,
    /// `?lod=0` draws every triangle (no levels of detail): for comparisons.
    pub levels_of_detail: bool,
    /// `?vertexlight=0` lights every surface per pixel, however small it is drawn: for
    /// comparisons.
    pub vertex_lighting: bool,
    /// Problems with the parameters, shown on the page.
    pub errors: Vec<String>,
}

impl PageParams {
    /// What an avatar follows unless it names its own feed: `?ws=`, else `?channel=`.
    pub fn default_feed(&self) -> Feed {
        default_feed(self.ws.as_deref(), &self.channel)
    }
}

fn default_feed(ws: Option<&str>, channel: &str) -> Feed {
    match ws {
        Some(url) => Feed::Url(url.to_string()),
        None => Feed::Channel(channel.to_string()),
    }
}

/// `URL@channel` or `URL@ws://…` → the avatar URL and its own feed, if it names one. `@`
/// only separates when what follows is a channel name or a websocket URL (URLs may hold `@`).
fn split_feed(item: &str) -> (&str, Option<Result<Feed, String>>) {
    for scheme in ["@ws://", "@wss://"] {
        if let Some(at) = item.find(scheme)
            && at > 0
        {
            let feed = parse_ws_url(&item[at + 1..]).map(Feed::Url);
            return (&item[..at], Some(feed));
        }
    }
    match item.rsplit_once('@') {
        Some((url, c)) if !url.is_empty() && valid_channel_name(c) => {
            (url, Some(Ok(Feed::Channel(c.to_string()))))
        }
        _ => (item, None),
    }
}

fn values<'a>(pairs: &'a [(String, String)], key: &'a str) -> impl Iterator<Item = &'a String> {
    pairs.iter().filter(move |(k, _)| k == key).map(|(_, v)| v)
}

/// Parses `(key, value)` pairs as the page's `location.search` gives them (already decoded).
///
/// `ws` (a websocket URL) replaces the relay channel for every avatar that names none.
/// `avatar` is repeatable and may be a comma list; each item is `URL`, `URL@channel` or
/// `URL@ws://…`.
/// `config` is repeatable too: the n-th config belongs to the n-th avatar, a single config to
/// all of them.
pub fn parse(pairs: &[(String, String)]) -> PageParams {
    let mut errors = Vec::new();
    let get = |key: &'static str| values(pairs, key);
    let mut channel = DEFAULT_CHANNEL.to_string();
    if let Some(c) = get("channel").last() {
        if valid_channel_name(c) {
            channel = c.clone();
        } else {
            errors.push(format!(
                "channel `{c}`: use letters, digits, - _ . (at most {} bytes)",
                kamen_protocol::MAX_NAME_LEN
            ));
        }
    }
    let ws = get("ws")
        .last()
        .and_then(|w| parse_ws_url(w).map_err(|e| errors.push(e)).ok());
    let default_feed = default_feed(ws.as_deref(), &channel);
    let mut avatars = Vec::new();
    for item in get("avatar").flat_map(|v| v.split(',')) {
        let item = item.trim();
        if item.is_empty() {
            continue;
        }
        let (url, own) = split_feed(item);
        let feed = match own {
            Some(Ok(feed)) => feed,
            Some(Err(e)) => {
                errors.push(format!("avatar `{item}`: {e}"));
                default_feed.clone()
            }
            None => default_feed.clone(),
        };
        avatars.push(AvatarSpec {
            url: url.to_string(),
            feed,
            config: None,
        });
    }
    let default_avatar = avatars.is_empty();
    if default_avatar {
        avatars.push(AvatarSpec {
            url: DEFAULT_AVATAR.into(),
            feed: default_feed,
            config: None,
        });
    }
    let configs: Vec<String> = get("config")
        .flat_map(|v| v.split(','))
        .map(|c| c.trim().to_string())
        .filter(|c| !c.is_empty())
        .collect();
    match configs.len() {
        0 => {}
        1 => avatars
            .iter_mut()
            .for_each(|a| a.config = Some(configs[0].clone())),
        n if n == avatars.len() => {
            for (a, c) in avatars.iter_mut().zip(configs) {
                a.config = Some(c);
            }
        }
        n => errors.push(format!(
            "{n} configs for {} avatars: give one config for all, or one per avatar",
            avatars.len()
        )),
    }
    let background = match get("background").last() {
        Some(b) => Background::parse(b).unwrap_or_else(|e| {
            errors.push(e);
            Background::Default
        }),
        None => Background::Default,
    };
    let load_budget_bytes = match get("budget").last() {
        None => kamen_avatar::DEFAULT_BUDGET_BYTES,
        Some(v) => match v.trim().parse::<u64>() {
            Ok(mib @ 16..=MAX_BUDGET_MIB) => mib << 20,
            _ => {
                errors.push(format!(
                    "budget `{v}`: expected MiB from 16 to {MAX_BUDGET_MIB} (default {})",
                    kamen_avatar::DEFAULT_BUDGET_BYTES >> 20
                ));
                kamen_avatar::DEFAULT_BUDGET_BYTES
            }
        },
    };
    let flag = |key: &'static str| {
        get(key)
            .last()
            .map(|v| !matches!(v.as_str(), "0" | "false" | "no" | "off"))
    };
    PageParams {
        channel,
        ws,
        avatars,
        default_avatar,
        background,
        gui: flag("gui").unwrap_or(true),
        smoothing: flag("smooth").unwrap_or(true),
        antialias: flag("antialias"),
        load_budget_bytes,
        vrm_rendering: flag("vrm").unwrap_or(true),
        levels_of_detail: flag("lod").unwrap_or(true),
        vertex_lighting: flag("vertexlight").unwrap_or(true),
        errors,
    }
}

/// The largest `?budget=`: a wasm32 page has 4 GiB of memory in all.
const MAX_BUDGET_MIB: u64 = 3072;

#[cfg(test)]
mod tests {
    use super::*;

    fn p(query: &[(&str, &str)]) -> PageParams {
        let pairs: Vec<(String, String)> = query
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        parse(&pairs)
    }

    #[test]
    fn the_load_budget_is_in_mib_and_bounded() {
        assert_eq!(p(&[]).load_budget_bytes, 512 << 20);
        assert_eq!(p(&[("budget", "64")]).load_budget_bytes, 64 << 20);
        for bad in ["0", "4", "99999", "lots", "-5"] {
            let page = p(&[("budget", bad)]);
            assert_eq!(page.load_budget_bytes, 512 << 20, "{bad}");
            assert!(
                page.errors[0].starts_with(&format!("budget `{bad}`")),
                "{bad}"
            );
        }
    }

    #[test]
    fn vrm_rendering_is_on_unless_turned_off() {
        assert!(p(&[]).vrm_rendering);
        assert!(!p(&[("vrm", "0")]).vrm_rendering);
        assert!(p(&[("vrm", "1")]).vrm_rendering);
        assert!(p(&[]).levels_of_detail);
        assert!(!p(&[("lod", "0")]).levels_of_detail);
        assert!(p(&[]).vertex_lighting);
        assert!(!p(&[("vertexlight", "0")]).vertex_lighting);
    }

    #[test]
    fn defaults() {
        let page = p(&[]);
        assert_eq!(page.channel, "default");
        assert_eq!(page.default_feed(), Feed::Channel("default".into()));
        assert!(page.default_avatar);
        assert_eq!(page.avatars[0].url, DEFAULT_AVATAR);
        assert_eq!(page.background, Background::Default);
        assert!(page.gui && page.smoothing && page.errors.is_empty());
    }

    #[test]
    fn several_avatars_with_own_channels_and_configs() {
        let page = p(&[
            ("channel", "studio"),
            ("avatar", "/avatars/a.glb,/avatars/b.vrm@guest"),
            ("avatar", "https://u@host/c.glb"),
            ("config", "/configs/a.json"),
        ]);
        let got: Vec<(&str, &str)> = page
            .avatars
            .iter()
            .map(|a| (a.url.as_str(), a.feed.name()))
            .collect();
        assert_eq!(
            got,
            [
                ("/avatars/a.glb", "studio"),
                ("/avatars/b.vrm", "guest"),
                // `host/c.glb` is no channel name: the `@` belongs to the URL.
                ("https://u@host/c.glb", "studio"),
            ]
        );
        assert!(
            page.avatars
                .iter()
                .all(|a| a.config.as_deref() == Some("/configs/a.json"))
        );
        assert!(!page.default_avatar);
    }

    #[test]
    fn configs_per_avatar_and_mismatch() {
        let page = p(&[("avatar", "a.glb,b.glb"), ("config", "a.json,b.json")]);
        assert_eq!(page.avatars[1].config.as_deref(), Some("b.json"));
        let page = p(&[("avatar", "a.glb,b.glb,c.glb"), ("config", "a.json,b.json")]);
        assert!(page.errors[0].contains("2 configs for 3 avatars"));
    }

    #[test]
    fn backgrounds_gui_and_errors() {
        assert_eq!(
            Background::parse("#0a0B0c"),
            Ok(Background::Color([10, 11, 12]))
        );
        assert_eq!(
            Background::parse("transparent"),
            Ok(Background::Transparent)
        );
        assert_eq!(
            Background::parse("studio-1"),
            Ok(Background::Image("studio-1".into()))
        );
        assert!(Background::parse("#12345").is_err());
        assert!(Background::parse("../etc").is_err());
        assert_eq!(Background::Color([255, 0, 16]).css(), "#ff0010");
        let page = p(&[("gui", "0"), ("smooth", "off"), ("channel", "bad channel!")]);
        assert!(!page.gui && !page.smoothing);
        assert_eq!(page.channel, "default");
        assert!(page.errors[0].contains("bad channel!"));
    }

    #[test]
    fn ws_replaces_the_channel_and_avatars_may_name_their_own() {
        let page = p(&[
            ("ws", "ws://127.0.0.1:8765/"),
            (
                "avatar",
                "/avatars/a.glb,/avatars/b.glb@studio,/avatars/c.glb@wss://[::1]:9000/thesis",
            ),
        ]);
        assert!(page.errors.is_empty(), "{:?}", page.errors);
        let url = |u: &str| Feed::Url(u.into());
        assert_eq!(page.default_feed(), url("ws://127.0.0.1:8765/"));
        let feeds: Vec<&Feed> = page.avatars.iter().map(|a| &a.feed).collect();
        assert_eq!(
            feeds,
            [
                &url("ws://127.0.0.1:8765/"),
                &Feed::Channel("studio".into()),
                &url("wss://[::1]:9000/thesis"),
            ]
        );
        assert_eq!(page.avatars[2].url, "/avatars/c.glb");
        // The default avatar follows it too.
        let page = p(&[("ws", "wss://host.lan")]);
        assert_eq!(page.avatars[0].feed, url("wss://host.lan"));
    }

    #[test]
    fn bad_ws_urls_are_reported_and_the_channel_is_kept() {
        for bad in [
            "http://host:8765/",
            "host:8765",
            "ws://",
            "ws://:8765/",
            "ws://host:99999/",
            "ws://host:port/",
            "ws://ho st/",
            "ws://[::1/",
        ] {
            let page = p(&[("ws", bad), ("channel", "studio")]);
            assert_eq!(page.ws, None, "{bad}");
            assert_eq!(
                page.avatars[0].feed,
                Feed::Channel("studio".into()),
                "{bad}"
            );
            assert!(
                page.errors.len() == 1 && page.errors[0].contains("ws://"),
                "{bad}: {:?}",
                page.errors
            );
        }
        let page = p(&[("avatar", "/a.glb@ws://bad host/")]);
        assert!(page.errors[0].starts_with("avatar `/a.glb@ws://bad host/`"));
        assert_eq!(page.avatars[0].feed, Feed::Channel("default".into()));
    }

    #[test]
    fn software_renderers_and_the_antialias_choice() {
        let swiftshader = "ANGLE (Google, Vulkan 1.3.0 (SwiftShader Device (Subzero) (0x0000C0DE)), SwiftShader driver)";
        let llvmpipe = "llvmpipe (LLVM 15.0.6, 256 bits)";
        let gpu =
            "ANGLE (NVIDIA, NVIDIA GeForce RTX 3060 (0x00002503) Direct3D11 vs_5_0 ps_5_0, D3D11)";
        assert!(is_software_renderer(swiftshader) && is_software_renderer(llvmpipe));
        assert!(!is_software_renderer(gpu));
        assert_eq!(p(&[("antialias", "1")]).antialias, Some(true));
        assert_eq!(p(&[("antialias", "off")]).antialias, Some(false));
        assert_eq!(p(&[]).antialias, None);
    }
}
