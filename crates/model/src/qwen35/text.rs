//! The Qwen3.5 text stack (qwen35.md §5): embeddings → pre-norm decoder layers, each
//! h += Mixer(RMSNorm_in(h)); h += MLP(RMSNorm_post(h)) with Mixer = Gated DeltaNet or gated full
//! attention by `layer_types` → final zero-centered RMSNorm.

use super::attention::GatedAttention;
use super::cache::HybridCache;
use super::gdn::GatedDeltaNet;
use super::mlp::Mlp;
use super::rope::{MultimodalRope, Positions, RopeFrequencies};
use crate::config::{LayerType, TextModelConfig};
use crate::nn::RmsNorm;
use crate::weights::WeightHandle;
use crate::{DeltaRuleMode, Device, Result, Tensor};

/// Named intermediate tensors (`embed`, `layer.3.mixer`, `layer.3`, `norm`, `logits`), kept
/// when a caller asks, so a comparison can name the first layer that diverges.
#[derive(Default, Debug)]
pub struct Taps {
    /// (name, tensor) in the order recorded.
    pub entries: Vec<(String, Tensor)>,
}

impl Taps {
    /// Records a tensor under a name.
    pub fn record(&mut self, name: impl Into<String>, t: &Tensor) {
        self.entries.push((name.into(), t.clone()));
    }
    /// The tensor recorded under `name`.
    pub fn get(&self, name: &str) -> Option<&Tensor> {
        self.entries.iter().find(|(n, _)| n == name).map(|(_, t)| t)
    }
}

/// Options of the text model's numerics.
#[derive(Clone, Copy, Debug)]
pub struct TextModelOptions {
    /// How multi-token Gated DeltaNet calls are evaluated (single tokens always recur).
    pub delta_rule: DeltaRuleMode,
    /// Rounding of the rotary inverse frequencies.
    pub rope_frequencies: RopeFrequencies,
}

impl Default for TextModelOptions {
    fn default() -> Self {
        TextModelOptions {
            delta_rule: DeltaRuleMode::Chunked(64),
            rope_frequencies: RopeFrequencies::Exact,
        }
    }
}

/// Everything one forward call carries through the layers.
pub struct ForwardContext<'a> {
    /// Position ids of the new tokens.
    pub positions: &'a Positions,
    /// The cache to continue from and update.
    pub cache: Option<&'a mut HybridCache>,
    /// Where to record intermediate tensors.
    pub taps: Option<&'a mut Taps>,
}

impl ForwardContext<'_> {
    fn tap(&mut self, name: impl FnOnce() -> String, t: &Tensor) {
        if let Some(taps) = self.taps.as_deref_mut() {
            taps.record(name(), t);
        }
    }
}

/// The token mixer of one layer.
#[derive(Clone, Debug)]
pub enum Mixer {
    /// `linear_attn`.
    GatedDeltaNet(GatedDeltaNet),
    /// `self_attn`.
    Attention(GatedAttention),
}

/// One pre-norm decoder layer.
#[derive(Clone, Debug)]
pub struct DecoderLayer {
    /// `input_layernorm` (zero-centered).
    pub input_layernorm: RmsNorm,
    /// The mixer.
    pub mixer: Mixer,
    /// `post_attention_layernorm` (zero-centered).
    pub post_attention_layernorm: RmsNorm,
    /// `mlp`.
    pub mlp: Mlp,
}

impl DecoderLayer {
    /// Loads `layers.N` under `w`.
    pub fn load(w: &WeightHandle<'_>, cfg: &TextModelConfig, kind: LayerType) -> Result<Self> {
        let (h, eps) = (cfg.hidden_size, cfg.rms_norm_eps);
        let mixer = match kind {
            LayerType::LinearAttention => {
                Mixer::GatedDeltaNet(GatedDeltaNet::load(&w.pp("linear_attn"), cfg)?)
            }
            LayerType::FullAttention => {
                Mixer::Attention(GatedAttention::load(&w.pp("self_attn"), cfg)?)
            }
        };
        Ok(DecoderLayer {
            input_layernorm: RmsNorm::zero_centered(&w.pp("input_layernorm"), h, eps)?,
            mixer,
            post_attention_layernorm: RmsNorm::zero_centered(
                &w.pp("post_attention_layernorm"),
                h,
                eps,
            )?,
            mlp: Mlp::load(&w.pp("mlp"), h, cfg.intermediate_size)?,
        })
    }

    /// The MLP half: h + MLP(RMSNorm_post(h)).
    pub fn mlp_residual(&self, h: &Tensor) -> Result<Tensor> {
        h.add(
            &self
                .mlp
                .forward(&self.post_attention_layernorm.forward(h)?)?,
        )
    }
}

/// `Qwen3_5TextModel`: embeddings (absent for the action expert), layers, final norm.
#[derive(Clone, Debug)]
pub struct Qwen35TextModel {
    /// `embed_tokens.weight` [vocab, hidden], when the stack has embeddings.
    pub embed_tokens: Option<Tensor>,
    /// The decoder layers.
    pub layers: Vec<DecoderLayer>,
    /// Final `norm` (zero-centered).
    pub norm: RmsNorm,
    /// Rotary tables.
    pub rope: MultimodalRope,
    /// The config it was built from.
    pub config: TextModelConfig,
    /// Numerics options.
    pub options: TextModelOptions,
    device: Device,
}

impl Qwen35TextModel {
    /// Loads the stack under `w` (e.g. `model.language_model` or `model`); `embed_names` are
    /// the alternative names of the embedding under `w` (empty for a stack without one).
    pub fn load(
        w: &WeightHandle<'_>,
        cfg: &TextModelConfig,
        embed_names: &[&str],
        options: TextModelOptions,
    ) -> Result<Self> {
        let embed_tokens = if embed_names.is_empty() {
            None
        } else {
            Some(w.get_alias(embed_names, &[cfg.vocab_size, cfg.hidden_size])?)
        };
        let layers = cfg
            .layer_types
            .iter()
            .enumerate()
            .map(|(i, &kind)| DecoderLayer::load(&w.pp("layers").pp(i), cfg, kind))
            .collect::<Result<Vec<_>>>()?;
        Ok(Qwen35TextModel {
            embed_tokens,
            layers,
            norm: RmsNorm::zero_centered(&w.pp("norm"), cfg.hidden_size, cfg.rms_norm_eps)?,
            rope: MultimodalRope::new(
                cfg.rope_theta,
                cfg.rotary_dim,
                cfg.mrope_section,
                options.rope_frequencies,
            ),
            config: cfg.clone(),
            options,
            device: w.device(),
        })
    }

    /// The device the weights live on.
    pub fn device(&self) -> Device {
        self.device
    }

    /// Embedding rows of `ids` [L, hidden]; ids are checked against the vocabulary.
    pub fn embed(&self, ids: &[u32]) -> Result<Tensor> {
        if ids.is_empty() {
            return Err(crate::Error::Input("the token id list is empty".into()));
        }
        match &self.embed_tokens {
            Some(e) => e.embedding(ids),
            None => Err(crate::Error::Msg(
                "this stack has no embeddings (an action expert); pass embeddings".into(),
            )),
        }
    }

    /// Runs the layers over input embeddings [L, hidden] and returns the final-normed hidden
    /// states [L, hidden]. Updates the cache (and its seq_len) when one is given.
    pub fn forward(&self, embeds: &Tensor, ctx: &mut ForwardContext<'_>) -> Result<Tensor> {
        let len = embeds.dim(0)?;
        if ctx.positions.len() != len {
            return Err(crate::Error::Shape(format!(
                "{} position ids for {len} tokens",
                ctx.positions.len()
            )));
        }
        let (cos, sin) = self.rope.cos_sin(ctx.positions, &self.device)?;
        let mut h = embeds.clone();
        ctx.tap(|| "embed".into(), &h);
        for (i, layer) in self.layers.iter().enumerate() {
            let x = layer.input_layernorm.forward(&h)?;
            let mixed = match &layer.mixer {
                Mixer::GatedDeltaNet(gdn) => {
                    let slot = ctx.cache.as_deref_mut().and_then(|c| c.layers.get_mut(i));
                    gdn.forward(&x, slot, self.options.delta_rule)?
                }
                Mixer::Attention(attn) => {
                    attn.forward(&x, &cos, &sin, ctx.cache.as_deref_mut().map(|c| (c, i)))?
                }
            };
            ctx.tap(|| format!("layer.{i}.mixer"), &mixed);
            h = layer.mlp_residual(&h.add(&mixed)?)?;
            ctx.tap(|| format!("layer.{i}"), &h);
        }
        if let Some(c) = ctx.cache.as_deref_mut() {
            c.seq_len += len;
        }
        let out = self.norm.forward(&h)?;
        ctx.tap(|| "norm".into(), &out);
        Ok(out)
    }

    /// An empty cache sized for this stack.
    pub fn new_cache(&self) -> HybridCache {
        HybridCache::new(self.layers.len())
    }
}
