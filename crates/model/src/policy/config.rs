//! The policy's own `config.json` (`"type": "internvla_a1_5"`, official_model.md §1.1), keyed as
//! the official code writes it and tolerant of every training-only field.

use crate::config::{parse_json, TextModelConfig};
use crate::{Error, Result};
use serde::Deserialize;
use std::path::Path;

fn d_expert_hidden() -> usize {
    1024
}
fn d_expert_inter() -> usize {
    3072
}
fn d_chunk() -> usize {
    50
}
fn d_dim() -> usize {
    32
}
fn d_steps() -> usize {
    10
}
fn d_min_period() -> f64 {
    4e-3
}
fn d_max_period() -> f64 {
    4.0
}
fn d_learnable() -> usize {
    50
}
fn d_true() -> bool {
    true
}
fn d_dtype() -> String {
    "bfloat16".into()
}
fn d_vlm() -> String {
    "Qwen/Qwen3.5-2B".into()
}
fn d_action_min() -> u32 {
    248077
}
fn d_action_max() -> u32 {
    250124
}

/// `InternVLAA15Config` as saved in a checkpoint's config.json.
#[derive(Clone, Debug, Deserialize)]
pub struct A15Config {
    /// Must be `internvla_a1_5`.
    #[serde(rename = "type")]
    pub kind: String,
    /// Where the VLM config/tokenizer/preprocessor live (a hub id in official bundles).
    #[serde(default = "d_vlm")]
    pub vlm_model_name_or_path: String,
    /// Expert width (1024).
    #[serde(default = "d_expert_hidden")]
    pub action_expert_hidden_size: usize,
    /// Expert MLP width (3072).
    #[serde(default = "d_expert_inter")]
    pub action_expert_intermediate_size: usize,
    /// Construction dtype; `bfloat16` leaves the rotary frequencies bf16-rounded.
    #[serde(default = "d_dtype")]
    pub dtype: String,
    /// Actions per chunk (50).
    #[serde(default = "d_chunk")]
    pub chunk_size: usize,
    /// Steps executed per chunk.
    #[serde(default = "d_chunk")]
    pub n_action_steps: usize,
    /// Padded state width (32).
    #[serde(default = "d_dim")]
    pub max_state_dim: usize,
    /// Padded action width (32).
    #[serde(default = "d_dim")]
    pub max_action_dim: usize,
    /// Euler steps (10).
    #[serde(default = "d_steps")]
    pub num_inference_steps: usize,
    /// Shortest time-embedding period.
    #[serde(default = "d_min_period")]
    pub min_period: f64,
    /// Longest time-embedding period.
    #[serde(default = "d_max_period")]
    pub max_period: f64,
    /// Foresight tokens (50).
    #[serde(default = "d_learnable")]
    pub num_learnable_tokens: usize,
    /// State written into the prompt as bins (always true in released bundles).
    #[serde(default = "d_true")]
    pub tokenize_state: bool,
    /// First FAST action token id.
    #[serde(default = "d_action_min")]
    pub action_token_min: u32,
    /// Last FAST action token id.
    #[serde(default = "d_action_max")]
    pub action_token_max: u32,
}

impl A15Config {
    /// Reads `config.json` from a bundle directory (or the file itself).
    pub fn from_path(path: impl AsRef<Path>) -> Result<Self> {
        let (text, origin) = crate::config::read_config_json(path.as_ref())?;
        Self::from_json(&text, &origin)
    }

    /// Parses and checks the policy config.
    pub fn from_json(text: &str, origin: &str) -> Result<Self> {
        let c: A15Config = parse_json(text, origin)?;
        let bad = |msg: String| Error::Config {
            path: origin.into(),
            msg,
        };
        if c.kind != "internvla_a1_5" {
            return Err(bad(format!(
                "type is \"{}\", expected \"internvla_a1_5\"",
                c.kind
            )));
        }
        if !c.tokenize_state {
            return Err(bad("tokenize_state = false (a continuous state token) is not supported: released A1.5 bundles tokenize the state".into()));
        }
        crate::config::require_positive(
            origin,
            &[
                ("chunk_size", c.chunk_size),
                ("max_action_dim", c.max_action_dim),
                ("max_state_dim", c.max_state_dim),
                ("num_inference_steps", c.num_inference_steps),
                ("num_learnable_tokens", c.num_learnable_tokens),
                ("action_expert_hidden_size", c.action_expert_hidden_size),
            ],
        )?;
        if !c.action_expert_hidden_size.is_multiple_of(2) {
            return Err(bad(format!(
                "action_expert_hidden_size {} must be even (sin/cos time embedding)",
                c.action_expert_hidden_size
            )));
        }
        Ok(c)
    }

    /// True when the policy was constructed in bf16 (rotary frequencies bf16-rounded).
    pub fn constructed_in_bf16(&self) -> bool {
        matches!(self.dtype.as_str(), "bfloat16" | "bf16")
    }

    /// The expert's text config: the VLM's with hidden/intermediate sizes overridden and no
    /// embeddings (official_model.md §1.4: head counts, head dims, layer types and rope copied).
    pub fn expert_config(&self, vlm: &TextModelConfig) -> TextModelConfig {
        TextModelConfig {
            hidden_size: self.action_expert_hidden_size,
            intermediate_size: self.action_expert_intermediate_size,
            tie_word_embeddings: false,
            ..vlm.clone()
        }
    }
}
