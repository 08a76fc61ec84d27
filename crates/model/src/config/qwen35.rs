//! `qwen3_5` (top level), `qwen3_5_text` and `qwen3_5_vision` configs, as transformers 5.23.0
//! reads them (spec: qwen35.md §1).
//!
//! Choice: the dimension fields (vocab, hidden, layers, heads, head dims) are required. transformers
//! has 9B-sized defaults for them, but `save_pretrained` always writes them, so a config without
//! one is broken and is refused with the field's name rather than silently built at 9B size.
//! Everything else takes transformers' default.

use crate::{Error, Result};
use serde::Deserialize;
use std::path::Path;

fn default_eps() -> f64 {
    1e-6
}
fn default_conv_kernel() -> usize {
    4
}
fn default_act() -> String {
    "silu".into()
}
fn default_interval() -> usize {
    4
}

/// `rope_parameters` (or the legacy `rope_scaling`) of a text config.
#[derive(Clone, Debug, Default, Deserialize)]
pub struct RopeParameters {
    /// `default` for Qwen3.5 (any other type is refused).
    #[serde(default)]
    pub rope_type: Option<String>,
    /// Base of the inverse frequencies.
    #[serde(default)]
    pub rope_theta: Option<f64>,
    /// Fraction of head_dim that is rotated.
    #[serde(default)]
    pub partial_rotary_factor: Option<f64>,
    /// Frequencies per axis (T, H, W); sums to rotary_dim/2.
    #[serde(default)]
    pub mrope_section: Option<Vec<usize>>,
    /// Always true in Qwen3.5 (only the interleaved layout exists).
    #[serde(default)]
    pub mrope_interleaved: Option<bool>,
}

/// Mixer of one decoder layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LayerType {
    /// Gated DeltaNet (`linear_attn`).
    LinearAttention,
    /// Gated full attention (`self_attn`).
    FullAttention,
}

/// `qwen3_5_text`: the text stack, keyed like config.json.
#[derive(Clone, Debug, Deserialize)]
pub struct Qwen35TextConfig {
    /// Rows of embed_tokens / lm_head.
    pub vocab_size: usize,
    /// Model width.
    pub hidden_size: usize,
    /// SwiGLU width.
    pub intermediate_size: usize,
    /// Decoder layers.
    pub num_hidden_layers: usize,
    /// Per-layer mixer; derived from `full_attention_interval` when absent.
    #[serde(default)]
    pub layer_types: Option<Vec<LayerType>>,
    /// Every n-th layer is full attention when `layer_types` is absent.
    #[serde(default = "default_interval")]
    pub full_attention_interval: usize,
    /// Full-attention query heads.
    pub num_attention_heads: usize,
    /// Full-attention K/V heads (GQA).
    pub num_key_value_heads: usize,
    /// Full-attention head dim (explicit, not hidden/heads).
    pub head_dim: usize,
    /// Gated DeltaNet key heads (Hk).
    pub linear_num_key_heads: usize,
    /// Gated DeltaNet value heads (Hv, a multiple of Hk).
    pub linear_num_value_heads: usize,
    /// Dk.
    pub linear_key_head_dim: usize,
    /// Dv.
    pub linear_value_head_dim: usize,
    /// Short-convolution kernel K.
    #[serde(default = "default_conv_kernel")]
    pub linear_conv_kernel_dim: usize,
    /// MLP and conv activation (only silu exists in Qwen3.5).
    #[serde(default = "default_act")]
    pub hidden_act: String,
    /// Epsilon of every RMSNorm.
    #[serde(default = "default_eps")]
    pub rms_norm_eps: f64,
    /// Biases on q/k/v/o.
    #[serde(default)]
    pub attention_bias: bool,
    /// lm_head shares embed_tokens.
    #[serde(default)]
    pub tie_word_embeddings: Option<bool>,
    /// Rotary parameters (preferred over the legacy top-level keys).
    #[serde(default)]
    pub rope_parameters: Option<RopeParameters>,
    /// Legacy name of `rope_parameters`.
    #[serde(default)]
    pub rope_scaling: Option<RopeParameters>,
    /// Legacy top-level theta.
    #[serde(default)]
    pub rope_theta: Option<f64>,
    /// Legacy top-level rotary fraction.
    #[serde(default)]
    pub partial_rotary_factor: Option<f64>,
}

fn default_vision_depth() -> usize {
    27
}
fn default_vision_hidden() -> usize {
    1152
}
fn default_vision_inter() -> usize {
    4304
}
fn default_vision_heads() -> usize {
    16
}
fn default_vision_act() -> String {
    "gelu_pytorch_tanh".into()
}
fn default_in_channels() -> usize {
    3
}
fn default_patch() -> usize {
    16
}
fn default_two() -> usize {
    2
}
fn default_out_hidden() -> usize {
    3584
}
fn default_pos() -> usize {
    2304
}

/// `qwen3_5_vision`: the ViT, keyed like config.json (aliases as transformers accepts them).
#[derive(Clone, Debug, Deserialize)]
pub struct Qwen35VisionConfig {
    /// Blocks.
    #[serde(default = "default_vision_depth", alias = "num_hidden_layers")]
    pub depth: usize,
    /// ViT width.
    #[serde(default = "default_vision_hidden")]
    pub hidden_size: usize,
    /// ViT MLP width.
    #[serde(default = "default_vision_inter")]
    pub intermediate_size: usize,
    /// Attention heads.
    #[serde(default = "default_vision_heads", alias = "num_attention_heads")]
    pub num_heads: usize,
    /// Block MLP activation.
    #[serde(default = "default_vision_act")]
    pub hidden_act: String,
    /// Image channels.
    #[serde(default = "default_in_channels")]
    pub in_channels: usize,
    /// Patch side in pixels.
    #[serde(default = "default_patch")]
    pub patch_size: usize,
    /// Frames per temporal patch (images are duplicated).
    #[serde(default = "default_two")]
    pub temporal_patch_size: usize,
    /// Merge block side (2×2 patches → one LLM token).
    #[serde(default = "default_two")]
    pub spatial_merge_size: usize,
    /// Merger output width (= text hidden_size).
    #[serde(default = "default_out_hidden")]
    pub out_hidden_size: usize,
    /// Rows of the learned position table (a square grid).
    #[serde(default = "default_pos")]
    pub num_position_embeddings: usize,
    /// `{rope_type: "axial", rope_theta}` of the 2D vision rotary (theta defaults to 10000).
    #[serde(default)]
    pub rope_parameters: Option<RopeParameters>,
}

impl Qwen35VisionConfig {
    /// Base of the vision rotary frequencies.
    pub fn rope_theta(&self) -> f64 {
        self.rope_parameters
            .as_ref()
            .and_then(|r| r.rope_theta)
            .unwrap_or(10_000.0)
    }
}

fn default_image_token() -> u32 {
    248056
}
fn default_video_token() -> u32 {
    248057
}
fn default_vision_start() -> u32 {
    248053
}
fn default_vision_end() -> u32 {
    248054
}

/// `qwen3_5`: the VLM config. A flat `qwen3_5_text` file (a `Qwen3_5ForCausalLM` checkpoint) is
/// read as a text config with no vision tower.
#[derive(Clone, Debug, Deserialize)]
pub struct Qwen35Config {
    /// `qwen3_5` or `qwen3_5_text`.
    #[serde(default)]
    pub model_type: Option<String>,
    /// The text stack.
    pub text_config: Qwen35TextConfig,
    /// The vision tower (absent for a text-only checkpoint).
    #[serde(default)]
    pub vision_config: Option<Qwen35VisionConfig>,
    /// `<|image_pad|>`.
    #[serde(default = "default_image_token")]
    pub image_token_id: u32,
    /// `<|video_pad|>`.
    #[serde(default = "default_video_token")]
    pub video_token_id: u32,
    /// `<|vision_start|>`.
    #[serde(default = "default_vision_start")]
    pub vision_start_token_id: u32,
    /// `<|vision_end|>`.
    #[serde(default = "default_vision_end")]
    pub vision_end_token_id: u32,
    /// Top-level tie flag (takes precedence over the text config's).
    #[serde(default)]
    pub tie_word_embeddings: Option<bool>,
}

impl Qwen35Config {
    /// Reads `config.json` from a checkpoint directory (or the file itself).
    pub fn from_path(path: impl AsRef<Path>) -> Result<Self> {
        let (text, origin) = crate::config::read_config_json(path.as_ref())?;
        Self::from_json(&text, &origin)
    }

    /// Parses config JSON; `origin` names the source in errors.
    pub fn from_json(text: &str, origin: &str) -> Result<Self> {
        let value: serde_json::Value = super::parse_json(text, origin)?;
        let cfg = if value.get("text_config").is_some() {
            super::parse_json::<Qwen35Config>(text, origin)?
        } else {
            let text_config: Qwen35TextConfig = super::parse_json(text, origin)?;
            Qwen35Config {
                model_type: value
                    .get("model_type")
                    .and_then(|v| v.as_str())
                    .map(str::to_string),
                tie_word_embeddings: text_config.tie_word_embeddings,
                text_config,
                vision_config: None,
                image_token_id: default_image_token(),
                video_token_id: default_video_token(),
                vision_start_token_id: default_vision_start(),
                vision_end_token_id: default_vision_end(),
            }
        };
        if let Some(mt) = &cfg.model_type {
            if !matches!(
                mt.as_str(),
                "qwen3_5" | "qwen3_5_text" | "qwen3_6" | "qwen3_6_text"
            ) {
                return Err(Error::Config {
                    path: origin.into(),
                    msg: format!(
                        "model_type is \"{mt}\", expected \"qwen3_5\" or \"qwen3_5_text\""
                    ),
                });
            }
        }
        Ok(cfg)
    }

    /// Whether lm_head is tied to embed_tokens (top-level flag first, then the text config's).
    pub fn tied_embeddings(&self) -> bool {
        self.tie_word_embeddings
            .or(self.text_config.tie_word_embeddings)
            .unwrap_or(false)
    }

    /// The checked text-model config.
    pub fn text(&self, origin: &str) -> Result<TextModelConfig> {
        TextModelConfig::resolve(&self.text_config, self.tied_embeddings(), origin)
    }
}

/// The text stack's checked, derived configuration.
#[derive(Clone, Debug, PartialEq)]
pub struct TextModelConfig {
    /// Rows of the embedding.
    pub vocab_size: usize,
    /// Model width.
    pub hidden_size: usize,
    /// SwiGLU width.
    pub intermediate_size: usize,
    /// One entry per layer.
    pub layer_types: Vec<LayerType>,
    /// Full-attention query heads.
    pub num_attention_heads: usize,
    /// Full-attention K/V heads.
    pub num_key_value_heads: usize,
    /// Full-attention head dim.
    pub head_dim: usize,
    /// Dims of each head that are rotated.
    pub rotary_dim: usize,
    /// RoPE base.
    pub rope_theta: f64,
    /// Frequencies per axis (T, H, W), interleaved.
    pub mrope_section: [usize; 3],
    /// Gated DeltaNet key heads.
    pub linear_num_key_heads: usize,
    /// Gated DeltaNet value heads.
    pub linear_num_value_heads: usize,
    /// Dk.
    pub linear_key_head_dim: usize,
    /// Dv.
    pub linear_value_head_dim: usize,
    /// Short conv kernel.
    pub conv_kernel: usize,
    /// RMSNorm epsilon.
    pub rms_norm_eps: f32,
    /// q/k/v/o biases.
    pub attention_bias: bool,
    /// lm_head = embed_tokens.
    pub tie_word_embeddings: bool,
}

impl TextModelConfig {
    /// Checks and derives: layer types, rotary dim, mrope sections, head divisibility.
    pub fn resolve(c: &Qwen35TextConfig, tied: bool, origin: &str) -> Result<Self> {
        let bad = |msg: String| Error::Config {
            path: origin.to_string(),
            msg,
        };
        super::require_positive(
            origin,
            &[
                ("vocab_size", c.vocab_size),
                ("hidden_size", c.hidden_size),
                ("intermediate_size", c.intermediate_size),
                ("num_hidden_layers", c.num_hidden_layers),
                ("num_attention_heads", c.num_attention_heads),
                ("num_key_value_heads", c.num_key_value_heads),
                ("head_dim", c.head_dim),
                ("linear_num_key_heads", c.linear_num_key_heads),
                ("linear_num_value_heads", c.linear_num_value_heads),
                ("linear_key_head_dim", c.linear_key_head_dim),
                ("linear_value_head_dim", c.linear_value_head_dim),
                ("linear_conv_kernel_dim", c.linear_conv_kernel_dim),
            ],
        )?;
        if !c.num_attention_heads.is_multiple_of(c.num_key_value_heads) {
            return Err(bad(format!(
                "num_attention_heads ({}) must be a multiple of num_key_value_heads ({})",
                c.num_attention_heads, c.num_key_value_heads
            )));
        }
        if !c
            .linear_num_value_heads
            .is_multiple_of(c.linear_num_key_heads)
        {
            return Err(bad(format!(
                "linear_num_value_heads ({}) must be a multiple of linear_num_key_heads ({})",
                c.linear_num_value_heads, c.linear_num_key_heads
            )));
        }
        if c.hidden_act != "silu" {
            return Err(bad(format!(
                "hidden_act \"{}\" is not supported: Qwen3.5 uses \"silu\"",
                c.hidden_act
            )));
        }
        let layer_types = match &c.layer_types {
            Some(t) => {
                if t.len() != c.num_hidden_layers {
                    return Err(bad(format!(
                        "layer_types has {} entries but num_hidden_layers is {}",
                        t.len(),
                        c.num_hidden_layers
                    )));
                }
                t.clone()
            }
            None => {
                if c.full_attention_interval == 0 {
                    return Err(bad("full_attention_interval must be positive".into()));
                }
                (0..c.num_hidden_layers)
                    .map(|i| {
                        if (i + 1) % c.full_attention_interval == 0 {
                            LayerType::FullAttention
                        } else {
                            LayerType::LinearAttention
                        }
                    })
                    .collect()
            }
        };
        // rope: rope_parameters > rope_scaling (legacy name) > top-level keys > defaults.
        let rp = c
            .rope_parameters
            .clone()
            .or_else(|| c.rope_scaling.clone())
            .unwrap_or_default();
        if let Some(t) = rp.rope_type.as_deref() {
            if t != "default" && t != "mrope" {
                return Err(bad(format!(
                    "rope_parameters.rope_type \"{t}\" is not supported (expected \"default\")"
                )));
            }
        }
        let rope_theta = rp.rope_theta.or(c.rope_theta).unwrap_or(10000.0);
        let factor = rp
            .partial_rotary_factor
            .or(c.partial_rotary_factor)
            .unwrap_or(0.25);
        let rotary_dim = (c.head_dim as f64 * factor) as usize;
        if rotary_dim == 0 || !rotary_dim.is_multiple_of(2) || rotary_dim > c.head_dim {
            return Err(bad(format!(
                "partial_rotary_factor {factor} × head_dim {} gives rotary dim {rotary_dim}: it must be even, positive and ≤ head_dim",
                c.head_dim
            )));
        }
        let sec = rp.mrope_section.clone().unwrap_or_else(|| vec![11, 11, 10]);
        let mrope_section: [usize; 3] = sec.as_slice().try_into().map_err(|_| {
            bad(format!(
                "rope_parameters.mrope_section must have 3 entries (T, H, W), got {sec:?}"
            ))
        })?;
        if mrope_section.iter().sum::<usize>() != rotary_dim / 2 {
            return Err(bad(format!(
                "rope_parameters.mrope_section {sec:?} sums to {}, expected rotary_dim/2 = {} (head_dim {} × partial_rotary_factor {factor} / 2)",
                mrope_section.iter().sum::<usize>(),
                rotary_dim / 2,
                c.head_dim
            )));
        }
        Ok(TextModelConfig {
            vocab_size: c.vocab_size,
            hidden_size: c.hidden_size,
            intermediate_size: c.intermediate_size,
            layer_types,
            num_attention_heads: c.num_attention_heads,
            num_key_value_heads: c.num_key_value_heads,
            head_dim: c.head_dim,
            rotary_dim,
            rope_theta,
            mrope_section,
            linear_num_key_heads: c.linear_num_key_heads,
            linear_num_value_heads: c.linear_num_value_heads,
            linear_key_head_dim: c.linear_key_head_dim,
            linear_value_head_dim: c.linear_value_head_dim,
            conv_kernel: c.linear_conv_kernel_dim,
            rms_norm_eps: c.rms_norm_eps as f32,
            attention_bias: c.attention_bias,
            tie_word_embeddings: tied,
        })
    }

    /// Number of decoder layers.
    pub fn num_layers(&self) -> usize {
        self.layer_types.len()
    }
}
