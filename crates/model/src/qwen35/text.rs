//! The Qwen3.5 text stack (qwen35.md §5): embeddings → pre-norm decoder layers, each
//! h += Mixer(RMSNorm_in(h)); h += MLP(RMSNorm_post(h)) with Mixer = Gated DeltaNet or gated full
//! attention by `layer_types` → final zero-centered RMSNorm.
//!
//! One layer loop serves the language model and the A1.5 action expert (official_model.md §3):
//! the expert is the same stack without embeddings, continuing a [`HybridCache`] that holds the
//! VLM prefix's K/V, with the attention scope chosen by the [`ForwardContext`].

use super::attention::{AttentionScope, GatedAttention};
use super::cache::HybridCache;
use super::gdn::GatedDeltaNet;
use super::mlp::Mlp;
use crate::config::{LayerType, TextModelConfig};
use crate::nn::RmsNorm;
use crate::rope::{MultimodalRope, Positions, RopeFrequencies};
use crate::weights::WeightHandle;
use crate::{DeltaRuleMode, Device, Result, Taps, Tensor};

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
    /// What the attention layers' queries see.
    pub scope: AttentionScope<'a>,
}

impl<'a> ForwardContext<'a> {
    /// A causal pass (the language model's).
    pub fn causal(positions: &'a Positions, cache: Option<&'a mut HybridCache>) -> Self {
        ForwardContext {
            positions,
            cache,
            taps: None,
            scope: AttentionScope::Causal,
        }
    }

    /// Records intermediate tensors into `taps`.
    pub fn with_taps(mut self, taps: Option<&'a mut Taps>) -> Self {
        self.taps = taps;
        self
    }

    /// Sets what the attention layers see.
    pub fn with_scope(mut self, scope: AttentionScope<'a>) -> Self {
        self.scope = scope;
        self
    }

    fn tap(&mut self, name: impl FnOnce() -> String, t: &Tensor) {
        if let Some(taps) = self.taps.as_deref_mut() {
            taps.record(name(), t);
        }
    }
}

/// The token mixer of one layer.
#[derive(Clone, Debug)]
enum Mixer {
    /// `linear_attn`.
    GatedDeltaNet(GatedDeltaNet),
    /// `self_attn`.
    Attention(GatedAttention),
}

/// One pre-norm decoder layer.
#[derive(Clone, Debug)]
pub struct DecoderLayer {
    /// `input_layernorm` (zero-centered).
    input_layernorm: RmsNorm,
    /// The mixer.
    mixer: Mixer,
    /// `post_attention_layernorm` (zero-centered).
    post_attention_layernorm: RmsNorm,
    /// `mlp`.
    mlp: Mlp,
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
    fn mlp_residual(&self, h: &Tensor) -> Result<Tensor> {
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
    embed_tokens: Option<Tensor>,
    /// The decoder layers.
    layers: Vec<DecoderLayer>,
    /// Final `norm` (zero-centered).
    norm: RmsNorm,
    /// Rotary tables.
    rope: MultimodalRope,
    /// The config it was built from.
    config: TextModelConfig,
    /// Numerics options.
    options: TextModelOptions,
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

    /// The config it was built from.
    pub fn config(&self) -> &TextModelConfig {
        &self.config
    }

    /// The embedding table [vocab, hidden], when the stack has one.
    pub fn embeddings(&self) -> Option<&Tensor> {
        self.embed_tokens.as_ref()
    }

    /// The same stack reading `embed` [vocab, hidden] as its embedding (a tied table loaded
    /// under another name).
    pub fn with_embeddings(mut self, embed: Tensor) -> Self {
        self.embed_tokens = Some(embed);
        self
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
                Mixer::Attention(attn) => attn.forward(
                    &x,
                    &cos,
                    &sin,
                    ctx.cache.as_deref_mut().map(|c| (c, i)),
                    ctx.scope,
                )?,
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
