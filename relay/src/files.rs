//! Avatars, configs and backgrounds on disk: the `/api/avatars` and `/api/backgrounds`
//! listings and safe path resolution.

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use percent_encoding::{AsciiSet, NON_ALPHANUMERIC, utf8_percent_encode};
use serde::Serialize;

/// File types listed as avatars (everything in an avatar directory is served, e.g. a
/// `.gltf`'s `.bin` and textures).
const AVATAR_EXTENSIONS: [&str; 3] = ["glb", "gltf", "vrm"];
const CONFIG_EXTENSION: &str = "json";
/// The animator shows `?background=NAME` as `/backgrounds/NAME.png`.
const BACKGROUND_EXTENSION: &str = "png";

/// Characters left as they are in a URL path segment.
const SEGMENT: &AsciiSet = &NON_ALPHANUMERIC
    .remove(b'-')
    .remove(b'_')
    .remove(b'.')
    .remove(b'~');

#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct AvatarEntry {
    pub name: String,
    pub url: String,
    pub configs: Vec<ConfigEntry>,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ConfigEntry {
    pub name: String,
    pub url: String,
}

/// Every avatar file of `avatar_dirs` (a name found in an earlier directory hides later ones),
/// each with its configs: `<stem>.json` and `<stem>.<anything>.json`.
pub fn list_avatars(avatar_dirs: &[PathBuf], configs_dir: &Path) -> Vec<AvatarEntry> {
    let configs = file_names(configs_dir, |ext| ext == CONFIG_EXTENSION);
    let mut seen = HashSet::new();
    let mut avatars = Vec::new();
    for dir in avatar_dirs {
        for file in file_names(dir, |ext| AVATAR_EXTENSIONS.contains(&ext)) {
            if !seen.insert(file.clone()) {
                continue;
            }
            let stem = stem(&file).to_owned();
            let prefix = format!("{stem}.");
            avatars.push(AvatarEntry {
                url: url("avatars", &file),
                configs: configs
                    .iter()
                    .filter(|c| c.starts_with(&prefix))
                    .map(|c| ConfigEntry {
                        name: stem_of_config(c).to_owned(),
                        url: url("configs", c),
                    })
                    .collect(),
                name: stem,
            });
        }
    }
    avatars
}

/// The names (file stems) of the backgrounds in `dir`, sorted.
pub fn list_backgrounds(dir: &Path) -> Vec<String> {
    file_names(dir, |ext| ext == BACKGROUND_EXTENSION)
        .iter()
        .map(|file| stem(file).to_owned())
        .collect()
}

fn stem(file: &str) -> &str {
    file.rsplit_once('.').map_or(file, |(stem, _)| stem)
}

fn stem_of_config(file: &str) -> &str {
    file.strip_suffix(".json").unwrap_or(file)
}

fn url(prefix: &str, file: &str) -> String {
    format!("/{prefix}/{}", utf8_percent_encode(file, SEGMENT))
}

/// Names of the visible regular files (or links to them) in `dir` whose lowercase extension
/// passes `wanted`, sorted. A missing directory has none.
fn file_names(dir: &Path, wanted: impl Fn(&str) -> bool) -> Vec<String> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut names: Vec<String> = entries
        .filter_map(Result::ok)
        .filter(|e| e.path().is_file())
        .filter_map(|e| e.file_name().into_string().ok())
        .filter(|name| !name.starts_with('.'))
        .filter(|name| {
            name.rsplit_once('.')
                .is_some_and(|(_, ext)| wanted(&ext.to_ascii_lowercase()))
        })
        .collect();
    names.sort();
    names
}

/// The file `relative` (a URL path below a served directory, already percent-decoded) in the
/// first of `dirs` that has it. Only plain names are accepted: no `..`, `.`, empty or hidden
/// segments, no backslashes.
pub fn resolve(dirs: &[PathBuf], relative: &str) -> Option<PathBuf> {
    let safe = relative.split('/').all(|segment| {
        !segment.is_empty() && !segment.starts_with('.') && !segment.contains(['\\', '\0'])
    });
    if !safe {
        return None;
    }
    dirs.iter()
        .map(|dir| dir.join(relative))
        .find(|path| path.is_file())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("kamen-files-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn lists_avatars_with_their_configs() {
        let a = temp_dir("a");
        let b = temp_dir("b");
        let configs = temp_dir("configs");
        for f in [
            "kamen.glb",
            "robot one.VRM",
            "notes.txt",
            ".hidden.glb",
            "scene.bin",
        ] {
            std::fs::write(a.join(f), b"x").unwrap();
        }
        std::fs::create_dir(a.join("dir.glb")).unwrap();
        for f in ["kamen.glb", "valid.gltf"] {
            std::fs::write(b.join(f), b"x").unwrap();
        }
        for f in [
            "kamen.json",
            "kamen.thesis.json",
            "kamenx.json",
            "robot one.json",
            "valid.toml",
        ] {
            std::fs::write(configs.join(f), b"{}").unwrap();
        }
        let list = list_avatars(&[a.clone(), b.clone(), temp_dir("missing-later")], &configs);
        let names: Vec<_> = list.iter().map(|e| e.name.as_str()).collect();
        assert_eq!(names, ["kamen", "robot one", "valid"]);
        assert_eq!(list[0].url, "/avatars/kamen.glb");
        assert_eq!(
            list[0].configs,
            [
                ConfigEntry {
                    name: "kamen".into(),
                    url: "/configs/kamen.json".into()
                },
                ConfigEntry {
                    name: "kamen.thesis".into(),
                    url: "/configs/kamen.thesis.json".into()
                },
            ]
        );
        assert_eq!(list[1].url, "/avatars/robot%20one.VRM");
        assert_eq!(list[1].configs[0].url, "/configs/robot%20one.json");
        assert!(list[2].configs.is_empty());
        for dir in [a, b, configs] {
            std::fs::remove_dir_all(dir).unwrap();
        }
    }

    #[test]
    fn resolves_only_plain_paths() {
        let a = temp_dir("resolve-a");
        let b = temp_dir("resolve-b");
        std::fs::create_dir(b.join("textures")).unwrap();
        std::fs::write(b.join("textures/skin.png"), b"x").unwrap();
        std::fs::write(b.join("x.glb"), b"x").unwrap();
        std::fs::write(a.join("x.glb"), b"first").unwrap();
        let dirs = [a.clone(), b.clone()];
        assert_eq!(resolve(&dirs, "x.glb"), Some(a.join("x.glb")));
        assert_eq!(
            resolve(&dirs, "textures/skin.png"),
            Some(b.join("textures/skin.png"))
        );
        for bad in [
            "../x.glb",
            "textures/../x.glb",
            "",
            "textures",
            "/etc/passwd",
            ".x",
            "a\\b",
        ] {
            assert_eq!(resolve(&dirs, bad), None, "{bad:?}");
        }
        for dir in [a, b] {
            std::fs::remove_dir_all(dir).unwrap();
        }
    }
}
