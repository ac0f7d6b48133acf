//! The page's URL parameters, parsed without the browser so they unit-test natively.

use kamen_protocol::valid_channel_name;

/// The channel used when the URL names none.
pub const DEFAULT_CHANNEL: &str = "default";
/// The avatar shown when the URL names none (made by kamen's avatar generator).
pub const DEFAULT_AVATAR: &str = "/avatars/kamen.glb";
/// Its config, used when the relay has it.
pub const DEFAULT_CONFIG: &str = "/configs/kamen.json";

/// One avatar to show, with the channel it follows.
#[derive(Debug, Clone, PartialEq)]
pub struct AvatarSpec {
    pub url: String,
    pub channel: String,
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

/// Everything the URL asks for.
#[derive(Debug, Clone, PartialEq)]
pub struct PageParams {
    pub channel: String,
    pub avatars: Vec<AvatarSpec>,
    /// No `?avatar`: the default avatar is shown (with its config when the relay has it).
    pub default_avatar: bool,
    pub background: Background,
    pub gui: bool,
    /// Interpolate between frames (`?smooth=0` shows each frame as it arrives).
    pub smoothing: bool,
    /// Problems with the parameters, shown on the page.
    pub errors: Vec<String>,
}

fn values<'a>(pairs: &'a [(String, String)], key: &'a str) -> impl Iterator<Item = &'a String> {
    pairs.iter().filter(move |(k, _)| k == key).map(|(_, v)| v)
}

/// Parses `(key, value)` pairs as the page's `location.search` gives them (already decoded).
///
/// `avatar` is repeatable and may be a comma list; each item is `URL` or `URL@channel`.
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
    let mut avatars = Vec::new();
    for item in get("avatar").flat_map(|v| v.split(',')) {
        let item = item.trim();
        if item.is_empty() {
            continue;
        }
        // `@` only separates a channel when what follows is a channel name (URLs may hold `@`).
        let (url, own) = match item.rsplit_once('@') {
            Some((url, c)) if !url.is_empty() && valid_channel_name(c) => (url, Some(c)),
            _ => (item, None),
        };
        avatars.push(AvatarSpec {
            url: url.to_string(),
            channel: own.map_or_else(|| channel.clone(), str::to_string),
            config: None,
        });
    }
    let default_avatar = avatars.is_empty();
    if default_avatar {
        avatars.push(AvatarSpec {
            url: DEFAULT_AVATAR.into(),
            channel: channel.clone(),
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
    let flag = |key: &'static str| {
        get(key)
            .last()
            .map(|v| !matches!(v.as_str(), "0" | "false" | "no" | "off"))
    };
    PageParams {
        channel,
        avatars,
        default_avatar,
        background,
        gui: flag("gui").unwrap_or(true),
        smoothing: flag("smooth").unwrap_or(true),
        errors,
    }
}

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
    fn defaults() {
        let page = p(&[]);
        assert_eq!(page.channel, "default");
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
            .map(|a| (a.url.as_str(), a.channel.as_str()))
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
}
