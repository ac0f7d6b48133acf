//! The relay's `/api/avatars` listing.

/// A config the relay lists with an avatar (`name` is its file name without `.json`).
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
pub struct CatalogConfig {
    pub name: String,
    pub url: String,
}

/// An avatar the relay serves (`name` is its file name without the extension), with the
/// configs named after it (`<name>.json`, `<name>.<anything>.json`).
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
pub struct CatalogEntry {
    pub name: String,
    pub url: String,
    #[serde(default)]
    pub configs: Vec<CatalogConfig>,
}

impl CatalogEntry {
    /// The config to use with it: `<name>.json` (kamen's format by convention), else the
    /// first listed.
    pub fn config(&self) -> Option<String> {
        self.configs
            .iter()
            .find(|c| c.name == self.name)
            .or(self.configs.first())
            .map(|c| c.url.clone())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entries(json: &str) -> Vec<CatalogEntry> {
        serde_json::from_str(json).unwrap()
    }

    #[test]
    fn the_config_named_as_the_avatar_comes_first() {
        // As the relay lists them, sorted by file name: `valid.plain.beta.json` comes first.
        let list = entries(
            r#"[{"name":"valid.plain","url":"/avatars/valid.plain.glb","configs":[
                  {"name":"valid.plain.beta","url":"/configs/valid.plain.beta.json"},
                  {"name":"valid.plain","url":"/configs/valid.plain.json"}]},
                {"name":"robot","url":"/avatars/robot.glb","configs":[
                  {"name":"robot.thesis","url":"/configs/robot.thesis.json"}]},
                {"name":"bare","url":"/avatars/bare.vrm"}]"#,
        );
        let configs: Vec<Option<String>> = list.iter().map(CatalogEntry::config).collect();
        assert_eq!(
            configs,
            [
                Some("/configs/valid.plain.json".to_string()),
                Some("/configs/robot.thesis.json".to_string()),
                None,
            ]
        );
    }
}
