//! Configs as serde structs keyed exactly like the checkpoint's `config.json`, tolerant of
//! unknown keys. Raw structs mirror the file; `resolve` turns them into checked, derived values
//! (layer types, rotary dims) with errors that name the field.

mod qwen35;

pub use qwen35::{
    LayerType, Qwen35Config, Qwen35TextConfig, Qwen35VisionConfig, RopeParameters, TextModelConfig,
};

use crate::{Error, Result};
use std::path::Path;

/// Reads and parses a JSON config, naming the file and the field in errors.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse_json(&text, &path.display().to_string())
}

/// Parses JSON text; `origin` names the source in errors.
pub fn parse_json<T: serde::de::DeserializeOwned>(text: &str, origin: &str) -> Result<T> {
    serde_json::from_str(text).map_err(|e| Error::Config {
        path: origin.to_string(),
        msg: e.to_string(),
    })
}

/// The text of `config.json` in `path` (a directory) or of the file `path`, and its path for
/// error messages.
pub(crate) fn read_config_json(path: &Path) -> Result<(String, String)> {
    let file = if path.is_dir() {
        path.join("config.json")
    } else {
        path.to_path_buf()
    };
    let text = std::fs::read_to_string(&file).map_err(|e| Error::io(&file, e))?;
    Ok((text, file.display().to_string()))
}

/// Fails with "`name` must be positive, got 0" for the first zero among `fields`.
pub(crate) fn require_positive(origin: &str, fields: &[(&str, usize)]) -> Result<()> {
    match fields.iter().find(|(_, v)| *v == 0) {
        Some((name, _)) => Err(Error::Config {
            path: origin.to_string(),
            msg: format!("{name} must be positive, got 0"),
        }),
        None => Ok(()),
    }
}
