//! A policy bundle as the official code writes it (official_model.md §2.1): `config.json`
//! (`"type": "internvla_a1_5"`), one `model.safetensors` (mixed BF16/F32/I64), `stats.json`,
//! optionally an `embodiment.toml`; plus the VLM assets (Qwen3.5 `config.json`, `tokenizer.json`,
//! chat template, `preprocessor_config.json`) from a directory the user names or found beside
//! the bundle.

use crate::embodiment::Embodiment;
use crate::error::{Result, RuntimeError};
use crate::stats::Stats;
use internvla_model::policy::{A15Config, PolicyWeights, VlmAssets};
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

/// Files the VLM asset directory must hold (the chat template may also live inside
/// `tokenizer_config.json`).
pub const VLM_ASSETS: &[&str] = &["config.json", "tokenizer.json", "preprocessor_config.json"];

/// An opened bundle: configs, statistics, weights (memory-mapped) and where the VLM assets are.
pub struct Bundle {
    /// The bundle directory.
    pub dir: PathBuf,
    /// The policy config.
    pub config: A15Config,
    /// The VLM asset directory and its config.
    pub vlm: VlmAssets,
    /// Normalization statistics.
    pub stats: Stats,
    /// The embodiment the bundle carries, if any.
    pub embodiment: Option<Embodiment>,
    /// The weights (memory-mapped).
    pub weights: PolicyWeights,
    /// SHA-256 over config.json, stats.json, the embodiment and the safetensors header (hex,
    /// first 16 bytes): identifies the bundle without reading gigabytes of weights.
    pub hash: String,
}

fn not_found(path: &Path, msg: impl Into<String>) -> RuntimeError {
    RuntimeError::NotFound {
        what: "bundle",
        path: path.display().to_string(),
        msg: msg.into(),
    }
}

fn read(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| RuntimeError::io(path, e))
}

impl Bundle {
    /// Opens `dir`; the VLM assets come from `vlm_dir`, else `dir/vlm`, else the config's
    /// `vlm_model_name_or_path` when it is a local directory (relative to the bundle or absolute).
    pub fn open(dir: impl AsRef<Path>, vlm_dir: Option<&Path>) -> Result<Self> {
        let dir = dir.as_ref().to_path_buf();
        if !dir.is_dir() {
            return Err(not_found(&dir, "not a directory"));
        }
        let config_path = dir.join("config.json");
        if !config_path.is_file() {
            return Err(not_found(
                &dir,
                "no config.json (the policy config with \"type\": \"internvla_a1_5\")",
            ));
        }
        let config = A15Config::from_path(&config_path)?;
        let vlm_dir = Self::find_vlm(&dir, vlm_dir, &config)?;
        let vlm = VlmAssets::open(&vlm_dir)?;
        let stats_path = dir.join("stats.json");
        if !stats_path.is_file() {
            return Err(not_found(
                &dir,
                "no stats.json (normalization statistics per robot)",
            ));
        }
        let stats_bytes = read(&stats_path)?;
        let stats = Stats::from_json(&String::from_utf8_lossy(&stats_bytes))?;
        let emb_path = dir.join("embodiment.toml");
        let embodiment = if emb_path.is_file() {
            Some(Embodiment::from_path(&emb_path)?)
        } else {
            None
        };
        let weights = dir.join("model.safetensors");
        if !weights.is_file() {
            return Err(not_found(&dir, "no model.safetensors"));
        }
        let weights_path = weights;
        let weights = PolicyWeights::open(&weights_path)?;
        let mut h = Sha256::new();
        h.update(read(&config_path)?);
        h.update(&stats_bytes);
        if emb_path.is_file() {
            h.update(read(&emb_path)?);
        }
        h.update(header_bytes(&weights_path)?);
        let hash: String = h
            .finalize()
            .iter()
            .take(16)
            .map(|b| format!("{b:02x}"))
            .collect();
        Ok(Bundle {
            dir,
            config,
            vlm,
            stats,
            embodiment,
            weights,
            hash,
        })
    }

    fn find_vlm(dir: &Path, given: Option<&Path>, config: &A15Config) -> Result<PathBuf> {
        let mut tried: Vec<PathBuf> = Vec::new();
        let candidates: Vec<PathBuf> = match given {
            Some(p) => vec![p.to_path_buf()],
            None => {
                let named = PathBuf::from(&config.vlm_model_name_or_path);
                let mut v = vec![dir.join("vlm")];
                v.push(if named.is_absolute() {
                    named
                } else {
                    dir.join(named)
                });
                v
            }
        };
        for c in candidates {
            if c.is_dir() {
                let missing: Vec<&str> = VLM_ASSETS
                    .iter()
                    .copied()
                    .filter(|f| !c.join(f).is_file())
                    .collect();
                let has_template = c.join("chat_template.jinja").is_file()
                    || c.join("tokenizer_config.json").is_file();
                if missing.is_empty() && has_template {
                    return Ok(c);
                }
                let mut what: Vec<String> = missing.iter().map(|s| s.to_string()).collect();
                if !has_template {
                    what.push(
                        "chat_template.jinja (or tokenizer_config.json with a chat_template)"
                            .into(),
                    );
                }
                return Err(not_found(
                    &c,
                    format!("VLM asset directory lacks {}", what.join(", ")),
                ));
            }
            tried.push(c);
        }
        let list: Vec<String> = tried.iter().map(|p| p.display().to_string()).collect();
        Err(not_found(
            dir,
            format!(
                "VLM assets (Qwen3.5 config.json, tokenizer.json, chat template, preprocessor_config.json) not found; looked in {}; pass the directory with --vlm",
                list.join(", ")
            ),
        ))
    }
}

/// The 8-byte length and JSON header of a safetensors file.
fn header_bytes(path: &Path) -> Result<Vec<u8>> {
    use std::io::Read;
    let mut f = std::fs::File::open(path).map_err(|e| RuntimeError::io(path, e))?;
    let mut len = [0u8; 8];
    f.read_exact(&mut len)
        .map_err(|e| RuntimeError::io(path, e))?;
    let n = u64::from_le_bytes(len).min(100 << 20) as usize;
    let mut header = vec![0u8; n];
    f.read_exact(&mut header)
        .map_err(|e| RuntimeError::io(path, e))?;
    Ok([len.to_vec(), header].concat())
}
