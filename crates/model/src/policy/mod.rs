//! The InternVLA-A1.5 policy forward (official_model.md §0, §3, §4): the Qwen3.5 VLM runs the
//! prefix once and keeps the K/V of its full-attention layers; the unified expert reads 50
//! foresight tokens and 50 noisy action tokens against that prefix; 10 Euler steps turn noise
//! into a normalized 50×32 action chunk.

mod config;
mod expert;
mod heads;
mod sampler;

pub use config::A15Config;
pub use expert::{suffix_visibility, ForesightCache, PrefixKv, UnifiedExpert};
pub use heads::ActionHeads;
pub use sampler::{seeded_noise, step_times, ForesightMode, SamplerOptions, TimeSchedule};

use crate::config::{LayerType, TextModelConfig};
use crate::qwen35::{
    ForwardContext, Positions, Qwen35TextModel, RopeFrequencies, Taps, TextModelOptions,
};
use crate::weights::{LoadReport, SafetensorsStore, WeightDTypePolicy, WeightLoader};
use crate::{DeltaRuleMode, Device, Error, Result, Tensor};
use std::sync::Arc;

/// Checkpoint prefix of the VLM inside a policy bundle.
pub const VLM_PREFIX: &str = "model.qwen3_5_with_expert.qwen3_5";
/// Checkpoint prefix of the expert.
pub const EXPERT_PREFIX: &str = "model.qwen3_5_with_expert.action_expert";
/// Tensors a bundle may carry that inference never reads (the WAN video branch, MTP heads).
pub const IGNORED_FOR_ACTIONS: &[&str] = &[
    "model.learnable_to_wan_proj.*",
    "model._wan_grid_sizes",
    "model.qwen3_5_with_expert.qwen3_5.mtp.*",
    "mtp.*",
];

/// How a policy is loaded and computed.
#[derive(Clone, Copy, Debug)]
pub struct A15Options {
    /// Weight storage: f32 everywhere (the parity target) or bf16-stored matrices, f32 compute.
    pub dtype: WeightDTypePolicy,
    /// Rotary frequency rounding; None follows the bundle (bf16-rounded when its config says
    /// it was constructed in bfloat16, as the official code leaves them).
    pub rope: Option<RopeFrequencies>,
    /// Gated DeltaNet evaluation for multi-token calls.
    pub delta_rule: DeltaRuleMode,
}

impl Default for A15Options {
    fn default() -> Self {
        A15Options {
            dtype: WeightDTypePolicy::F32,
            rope: None,
            delta_rule: DeltaRuleMode::Chunked(64),
        }
    }
}

/// VLM text stack + expert + heads of one policy.
#[derive(Clone, Debug)]
pub struct A15Model {
    /// The policy config.
    pub config: A15Config,
    /// The VLM's text stack (its embedding is the tied `lm_head`).
    pub vlm_text: Qwen35TextModel,
    /// The unified expert.
    pub expert: UnifiedExpert,
    /// Foresight tokens, time MLP, in/out projections.
    pub heads: ActionHeads,
}

/// What one sampling run records: named tensors when asked, and always the wall time of each
/// Euler step (ms), of the foresight pass (ms, when cached).
#[derive(Default, Debug)]
pub struct SampleContext<'a> {
    /// `suffix.foresight`, and per step k `step.k.t`, `step.k.x`, `step.k.velocity`,
    /// `step.k.time_embedding`.
    pub taps: Option<&'a mut Taps>,
    /// Milliseconds per Euler step.
    pub step_ms: Vec<f64>,
    /// Milliseconds of the foresight pass (0 when recomputed every step).
    pub foresight_ms: f64,
}

impl A15Model {
    /// Loads the VLM text stack, the expert and the heads from a bundle's safetensors. Vision
    /// tensors (`…qwen3_5.model.visual.*`) are left for the vision tower's own loader.
    pub fn load(
        store: Arc<SafetensorsStore>,
        config: A15Config,
        vlm: &TextModelConfig,
        device: &Device,
        options: A15Options,
    ) -> Result<(Self, LoadReport)> {
        let loader = WeightLoader::new(store.clone(), *device, options.dtype);
        let (model, mut allow) = Self::load_from(&loader, config, vlm, options)?;
        allow.push("model.qwen3_5_with_expert.qwen3_5.model.visual.*");
        let report = loader.finish_strict(&allow)?;
        Ok((model, report))
    }

    /// Loads through an existing loader (the caller adds the vision tower and finishes the
    /// report); returns the model and the allow-list of unread tensors.
    pub fn load_from(
        loader: &WeightLoader,
        config: A15Config,
        vlm: &TextModelConfig,
        options: A15Options,
    ) -> Result<(Self, Vec<&'static str>)> {
        let rope = options.rope.unwrap_or(if config.constructed_in_bf16() {
            RopeFrequencies::Bf16Rounded
        } else {
            RopeFrequencies::Exact
        });
        let text_options = TextModelOptions {
            delta_rule: options.delta_rule,
            rope_frequencies: rope,
        };
        let root = loader.root();
        check_expert_heads(loader.store(), vlm, &config)?;
        // The tied embedding: `save_model` keeps the lexicographically smallest name of shared
        // tensors, `…qwen3_5.lm_head.weight`; other writers keep `embed_tokens`.
        let vlm_root = root.pp(VLM_PREFIX);
        let embed_names = ["lm_head.weight", "model.language_model.embed_tokens.weight"];
        // The A1.5 vocabulary extension (2048 action tokens) resizes the embedding past the
        // config's vocab_size: the row count comes from the tensor.
        let rows = embed_names
            .iter()
            .find_map(|n| loader.store().record(&vlm_root.path(n)))
            .and_then(|r| r.shape.first().copied())
            .unwrap_or(vlm.vocab_size);
        if rows < vlm.vocab_size {
            return Err(Error::Config {
                path: "vlm config.json".into(),
                msg: format!(
                    "the checkpoint's embedding has {rows} rows, fewer than the VLM vocab_size {}",
                    vlm.vocab_size
                ),
            });
        }
        let vlm = &TextModelConfig {
            vocab_size: rows,
            ..vlm.clone()
        };
        let embed = vlm_root.get_alias(&embed_names, &[vlm.vocab_size, vlm.hidden_size])?;
        let mut vlm_text =
            Qwen35TextModel::load(&vlm_root.pp("model.language_model"), vlm, &[], text_options)?;
        vlm_text.embed_tokens = Some(embed);
        let expert_cfg = config.expert_config(vlm);
        let expert = UnifiedExpert {
            stack: Qwen35TextModel::load(&root.pp(EXPERT_PREFIX), &expert_cfg, &[], text_options)?,
        };
        let heads = ActionHeads::load(&root.pp("model"), &config)?;
        // Whichever embedding name was not read is the other half of the tie.
        let allow = [
            IGNORED_FOR_ACTIONS,
            &[
                "model.qwen3_5_with_expert.qwen3_5.lm_head.weight",
                "model.qwen3_5_with_expert.qwen3_5.model.language_model.embed_tokens.weight",
            ],
        ]
        .concat();
        Ok((
            A15Model {
                config,
                vlm_text,
                expert,
                heads,
            },
            allow,
        ))
    }

    /// Device of the weights.
    pub fn device(&self) -> Device {
        self.vlm_text.device()
    }

    /// Runs the prefix (input embeddings with image features already in place, and their 3-row
    /// positions) through the VLM once and keeps the full-attention layers' K/V.
    pub fn prefix(
        &self,
        embeds: &Tensor,
        positions: &Positions,
        taps: Option<&mut Taps>,
    ) -> Result<PrefixKv> {
        let mut cache = self.vlm_text.new_cache();
        let mut ctx = ForwardContext {
            positions,
            cache: Some(&mut cache),
            taps,
        };
        self.vlm_text.forward(embeds, &mut ctx)?;
        let layers = (0..self.vlm_text.layers.len())
            .map(|i| cache.key_value(i).map(|(k, v)| (k.clone(), v.clone())))
            .collect();
        let max = |row: &[i64]| row.iter().copied().max().unwrap_or(-1) + 1;
        Ok(PrefixKv {
            layers,
            len: positions.len(),
            next_position: [max(&positions.t), max(&positions.h), max(&positions.w)],
        })
    }

    /// Denoises `noise` [chunk, max_action_dim] into normalized actions of the same shape.
    pub fn sample(
        &self,
        prefix: &PrefixKv,
        noise: &Tensor,
        options: &SamplerOptions,
        ctx: &mut SampleContext<'_>,
    ) -> Result<Tensor> {
        let mut taps = ctx.taps.as_deref_mut();
        let cfg = &self.config;
        if noise.dims() != [cfg.chunk_size, cfg.max_action_dim] {
            return Err(Error::Input(format!(
                "noise must be [{}, {}], got {:?}",
                cfg.chunk_size,
                cfg.max_action_dim,
                noise.dims()
            )));
        }
        let device = self.device();
        let foresight = &self.heads.foresight_tokens;
        if let Some(t) = taps.as_deref_mut() {
            t.record("suffix.foresight", foresight);
        }
        let start = std::time::Instant::now();
        let cached = match options.foresight {
            ForesightMode::Cached => Some(self.expert.foresight(foresight, prefix)?),
            ForesightMode::Recompute => None,
        };
        ctx.foresight_ms = if cached.is_some() {
            start.elapsed().as_secs_f64() * 1e3
        } else {
            0.0
        };
        let n_fore = foresight.dim(0)?;
        let visible = suffix_visibility(prefix.len, n_fore, cfg.chunk_size, &device)?;
        let (times, dt) = step_times(cfg.num_inference_steps, options.schedule);
        let mut x = noise.clone();
        for (k, &t) in times.iter().enumerate() {
            let step_start = std::time::Instant::now();
            let te = self.heads.time_embedding(t, &device)?;
            let actions = self.heads.action_tokens(&x, &te)?;
            let out = match &cached {
                Some(c) => self.expert.forward_actions(&actions, prefix, c, None)?,
                None => {
                    let suffix = Tensor::cat(&[foresight, &actions], 0)?;
                    self.expert
                        .forward_suffix(&suffix, prefix, &visible, None)?
                        .narrow(0, n_fore, cfg.chunk_size)?
                }
            };
            let v = self.heads.velocity(&out)?;
            if let Some(tp) = taps.as_deref_mut() {
                tp.record(
                    format!("step.{k}.t"),
                    &Tensor::from_f32(vec![t], [1], &device)?,
                );
                tp.record(format!("step.{k}.time_embedding"), &te);
                tp.record(format!("step.{k}.x"), &x);
                tp.record(format!("step.{k}.velocity"), &v);
            }
            x = x.add(&v.affine(dt, 0.0)?)?;
            ctx.step_ms.push(step_start.elapsed().as_secs_f64() * 1e3);
        }
        Ok(x)
    }
}

/// The expert's attention must have the VLM's K/V layout (heads × head_dim) for the joint
/// softmax; a bundle whose expert was built otherwise is refused before anything is computed.
fn check_expert_heads(
    store: &SafetensorsStore,
    vlm: &TextModelConfig,
    config: &A15Config,
) -> Result<()> {
    let Some(layer) = vlm
        .layer_types
        .iter()
        .position(|t| *t == LayerType::FullAttention)
    else {
        return Ok(());
    };
    let name = format!("{EXPERT_PREFIX}.layers.{layer}.self_attn.k_proj.weight");
    let want = [
        vlm.num_key_value_heads * vlm.head_dim,
        config.action_expert_hidden_size,
    ];
    match store.record(&name) {
        Some(r) if r.shape != want => Err(Error::Config {
            path: "config.json".into(),
            msg: format!(
                "the expert's {name} is {:?} but joint attention with the VLM needs {:?} (VLM num_key_value_heads {} × head_dim {}, expert hidden {}): the expert's heads do not match the VLM",
                r.shape, want, vlm.num_key_value_heads, vlm.head_dim, config.action_expert_hidden_size
            ),
        }),
        _ => Ok(()),
    }
}
