//! `processor_config.json` of a saved FAST tokenizer (`UniversalActionProcessor`).
//!
//! The official hub file holds `scale` 10, `min_token` -354, `vocab_size` 2048 and null
//! `time_horizon` / `action_dim`. transformers builds the processor with its constructor defaults
//! (scale 10, vocab_size 1024, min_token 0) for any missing key; [`ConfigPolicy::OfficialDefaults`]
//! reproduces that and lists the defaulted keys, [`ConfigPolicy::Strict`] refuses a file without
//! `scale` and `min_token` (a silent min_token of 0 shifts every code point).

use std::path::Path;

use serde_json::Value;

use super::super::error::{Result, TokenizeError};
use super::super::text::read_json;

/// The file name inside a FAST tokenizer directory.
pub const PROCESSOR_CONFIG: &str = "processor_config.json";

/// How missing keys of `processor_config.json` are treated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ConfigPolicy {
    /// `scale` and `min_token` must be present; `vocab_size` may be missing (it is informative:
    /// ids are checked against the BPE vocabulary).
    #[default]
    Strict,
    /// Missing keys take the `UniversalActionProcessor` constructor defaults, as transformers does.
    OfficialDefaults,
}

/// The FAST quantization settings.
#[derive(Debug, Clone, PartialEq)]
pub struct FastConfig {
    /// Multiplier applied to DCT coefficients before rounding (10).
    pub scale: f64,
    /// Smallest quantized coefficient; coefficient c becomes code point `c - min_token` (-354).
    pub min_token: i64,
    /// Declared BPE vocabulary size (2048).
    pub vocab_size: usize,
    /// `time_horizon`, null in the official file.
    pub time_horizon: Option<usize>,
    /// `action_dim`, null in the official file.
    pub action_dim: Option<usize>,
    /// Keys that were missing and took the constructor default (`vocab_size` may be listed under
    /// either policy; `scale` / `min_token` only under [`ConfigPolicy::OfficialDefaults`]).
    pub defaulted: Vec<&'static str>,
}

impl FastConfig {
    /// Reads `processor_config.json`.
    pub fn from_file(path: &Path, policy: ConfigPolicy) -> Result<Self> {
        let value = read_json(path)?;
        Self::from_value(&value, path, policy)
    }

    /// Parses an already read JSON object; `path` only names the file in errors.
    pub fn from_value(value: &Value, path: &Path, policy: ConfigPolicy) -> Result<Self> {
        let invalid = |field: &'static str, expected: &'static str, found: &Value| {
            TokenizeError::InvalidField {
                path: path.to_path_buf(),
                field,
                expected,
                found: found.to_string(),
            }
        };
        if !value.is_object() {
            return Err(invalid("(root)", "a JSON object", value));
        }
        let mut defaulted = Vec::new();
        let mut field = |name: &'static str, required: bool| -> Result<Option<&Value>> {
            match value.get(name) {
                Some(Value::Null) | None if required && policy == ConfigPolicy::Strict => {
                    Err(TokenizeError::MissingField {
                        path: path.to_path_buf(),
                        field: name,
                    })
                }
                Some(Value::Null) | None => {
                    if required || name == "vocab_size" {
                        defaulted.push(name);
                    }
                    Ok(None)
                }
                Some(v) => Ok(Some(v)),
            }
        };
        let scale = match field("scale", true)? {
            Some(v) => v
                .as_f64()
                .filter(|s| s.is_finite() && *s > 0.0)
                .ok_or_else(|| invalid("scale", "a positive number", v))?,
            None => 10.0,
        };
        let min_token = match field("min_token", true)? {
            Some(v) => integer(v).ok_or_else(|| invalid("min_token", "an integer", v))?,
            None => 0,
        };
        let vocab_size = match field("vocab_size", false)? {
            Some(v) => v
                .as_u64()
                .ok_or_else(|| invalid("vocab_size", "a non-negative integer", v))?
                as usize,
            None => 1024,
        };
        let size = |name: &'static str| -> Result<Option<usize>> {
            match value.get(name) {
                None | Some(Value::Null) => Ok(None),
                Some(v) => v
                    .as_u64()
                    .filter(|n| *n > 0)
                    .map(|n| Some(n as usize))
                    .ok_or_else(|| invalid(name, "null or a positive integer", v)),
            }
        };
        Ok(Self {
            scale,
            min_token,
            vocab_size,
            time_horizon: size("time_horizon")?,
            action_dim: size("action_dim")?,
            defaulted,
        })
    }

    /// The JSON the official `save_pretrained` writes.
    pub fn to_json(&self) -> Value {
        let scale = if self.scale.fract() == 0.0 && self.scale.abs() < 1e15 {
            Value::from(self.scale as i64)
        } else {
            Value::from(self.scale)
        };
        serde_json::json!({
            "action_dim": self.action_dim,
            "min_token": self.min_token,
            "processor_class": "UniversalActionProcessor",
            "scale": scale,
            "time_horizon": self.time_horizon,
            "vocab_size": self.vocab_size,
        })
    }
}

/// An integer given as `-354` or `-354.0`.
fn integer(v: &Value) -> Option<i64> {
    v.as_i64().or_else(|| {
        v.as_f64()
            .filter(|f| f.fract() == 0.0 && f.abs() < 9.0e15)
            .map(|f| f as i64)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str, policy: ConfigPolicy) -> Result<FastConfig> {
        FastConfig::from_value(
            &serde_json::from_str(text).unwrap(),
            Path::new("processor_config.json"),
            policy,
        )
    }

    #[test]
    fn official_file() {
        let c = parse(r#"{"action_dim": null, "min_token": -354, "scale": 10, "time_horizon": null, "vocab_size": 2048}"#, ConfigPolicy::Strict).unwrap();
        assert_eq!(
            (
                c.scale,
                c.min_token,
                c.vocab_size,
                c.time_horizon,
                c.action_dim
            ),
            (10.0, -354, 2048, None, None)
        );
        assert!(c.defaulted.is_empty());
    }

    #[test]
    fn missing_keys() {
        let err = parse(r#"{"scale": 10}"#, ConfigPolicy::Strict).unwrap_err();
        assert!(
            matches!(
                err,
                TokenizeError::MissingField {
                    field: "min_token",
                    ..
                }
            ),
            "{err}"
        );
        let c = parse(r#"{}"#, ConfigPolicy::OfficialDefaults).unwrap();
        assert_eq!((c.scale, c.min_token, c.vocab_size), (10.0, 0, 1024));
        assert_eq!(c.defaulted, vec!["scale", "min_token", "vocab_size"]);
    }

    #[test]
    fn wrong_types() {
        for text in [
            r#"{"scale": "10", "min_token": 0}"#,
            r#"{"scale": 10, "min_token": 0.5}"#,
            r#"[1]"#,
            r#"{"scale": -1, "min_token": 0}"#,
            r#"{"scale": 10, "min_token": 0, "time_horizon": 0}"#,
        ] {
            assert!(
                matches!(
                    parse(text, ConfigPolicy::OfficialDefaults),
                    Err(TokenizeError::InvalidField { .. })
                ),
                "{text}"
            );
        }
    }
}
