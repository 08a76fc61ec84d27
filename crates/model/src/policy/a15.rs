//! [`A15Policy`]: the whole InternVLA-A1.5 forward behind one type (official_model.md §0–§4).
//!
//! 1. `prepare`: each view resize-with-pad 224 → Qwen processor → patches; the prompt (chat
//!    template, image pads, `Task: …; Control Mode: <…>; State: bins`) → ids; layout and 3-row
//!    mRoPE positions
//! 2. vision tower → merger outputs scattered into the pad rows of the token embeddings
//! 3. prefix through the VLM once → a [`HybridCache`] holding its full-attention K/V
//! 4. expert over 50 foresight tokens after the prefix (cached once, or with every step)
//! 5. 10 Euler steps from the noise: v = action_out_proj(expert(action tokens(x_t, t)))
//!
//! The caller (the runtime) maps cameras to slots and normalizes the state before, and turns the
//! normalized [50, 32] chunk into robot actions after.

use super::assets::{PolicyWeights, VlmAssets};
use super::config::A15Config;
use super::error::PolicyResult;
use super::expert::{suffix_positions, suffix_visibility, UnifiedExpert};
use super::heads::ActionHeads;
use super::inputs::{ControlMode, PolicyInputs, View, MAX_VIEWS};
use super::sampler::{step_times, ForesightMode, SamplerOptions};
use crate::config::{LayerType, TextModelConfig};
use crate::qwen35::{
    AttentionScope, ForwardContext, HybridCache, Qwen35TextModel, TextModelOptions,
};
use crate::tokenize::prompt::{A15Prompt, PromptBuilder};
use crate::vision::{
    multimodal_embeddings, resize_with_pad, ImageTokenIds, MultimodalPrompt, Preprocessor,
    RgbImage, VisionTower,
};
use crate::weights::{LoadReport, WeightDTypePolicy, WeightLoader};
use crate::{DeltaRuleMode, Device, Error, Positions, Result, RopeFrequencies, Taps, Tensor};
use std::time::Instant;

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
/// The side of the square each view is padded to before the Qwen processor (the official
/// `ResizeImagesWithPadFn(224, 224)`).
pub const PAD_TO: usize = 224;

/// How a policy is loaded and computed.
#[derive(Clone, Copy, Debug)]
pub struct A15Options {
    /// Where it computes.
    pub device: Device,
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
            device: Device::Cpu,
            dtype: WeightDTypePolicy::F32,
            rope: None,
            delta_rule: DeltaRuleMode::Chunked(64),
        }
    }
}

/// Wall time of each stage of [`A15Policy::sample`] (ms).
#[derive(Clone, Debug, Default)]
pub struct StageTimings {
    /// Vision tower and the scatter into the prompt embeddings.
    pub vision_ms: f64,
    /// The VLM prefix.
    pub prefix_ms: f64,
    /// The foresight pass (0 when recomputed with every step).
    pub foresight_ms: f64,
    /// Each Euler step.
    pub step_ms: Vec<f64>,
}

/// The VLM prefix after one pass: its cache (the full-attention K/V the expert attends to) and
/// its positions (the suffix continues after their maximum).
#[derive(Clone, Debug)]
pub struct Prefix {
    cache: HybridCache,
    positions: Positions,
}

impl Prefix {
    /// The VLM's cache after the prefix.
    pub fn cache(&self) -> &HybridCache {
        &self.cache
    }

    /// Prefix tokens.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// True for an empty prefix.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }
}

/// A loaded A1.5 policy: VLM text stack and vision tower, expert, heads, image processor,
/// prompt builder.
pub struct A15Policy {
    config: A15Config,
    vlm: Qwen35TextModel,
    visual: VisionTower,
    expert: UnifiedExpert,
    heads: ActionHeads,
    preprocessor: Preprocessor,
    prompts: PromptBuilder,
    image_tokens: ImageTokenIds,
    device: Device,
}

impl A15Policy {
    /// Loads everything the model needs from the weights and the VLM assets, strictly: the load
    /// report must be clean (only the video branch and MTP heads may be left unread).
    pub fn load(
        config: A15Config,
        vlm: &VlmAssets,
        weights: &PolicyWeights,
        options: A15Options,
    ) -> PolicyResult<(Self, LoadReport)> {
        let origin = vlm.origin();
        let vlm_cfg = vlm.config();
        let text_cfg = vlm_cfg.text(&origin)?;
        let vision_cfg = vlm_cfg.vision_config.clone().ok_or_else(|| Error::Config {
            path: origin.clone(),
            msg: "no vision_config".into(),
        })?;
        let rope = options.rope.unwrap_or(if config.constructed_in_bf16() {
            RopeFrequencies::Bf16Rounded
        } else {
            RopeFrequencies::Exact
        });
        let text_options = TextModelOptions {
            delta_rule: options.delta_rule,
            rope_frequencies: rope,
        };
        // 1. weights: VLM text stack (tied embedding), vision tower, expert, heads.
        let loader = weights.loader(options.device, options.dtype);
        check_expert_heads(&loader, &text_cfg, &config)?;
        let root = loader.root();
        let vlm_root = root.pp(VLM_PREFIX);
        let (text, text_cfg) = load_vlm_text(&loader, &text_cfg, text_options)?;
        let visual = VisionTower::load(&vlm_root.pp("model.visual"), &vision_cfg)?
            .with_rope_frequencies(rope);
        let expert_cfg = config.expert_config(&text_cfg);
        let expert = UnifiedExpert::new(Qwen35TextModel::load(
            &root.pp(EXPERT_PREFIX),
            &expert_cfg,
            &[],
            text_options,
        )?);
        let heads = ActionHeads::load(&root.pp("model"), &config)?;
        // Whichever embedding name was not read is the other half of the tie.
        let tie = [
            "model.qwen3_5_with_expert.qwen3_5.lm_head.weight",
            "model.qwen3_5_with_expert.qwen3_5.model.language_model.embed_tokens.weight",
        ];
        let report = loader.finish_strict(&[IGNORED_FOR_ACTIONS, &tie].concat())?;
        // 2. image processor: its patches must be the tower's.
        let preprocessor = Preprocessor::new(vlm.preprocessor()?)?;
        let pc = preprocessor.config();
        if (pc.patch_size, pc.temporal_patch_size, pc.merge_size)
            != (
                vision_cfg.patch_size,
                vision_cfg.temporal_patch_size,
                vision_cfg.spatial_merge_size,
            )
        {
            return Err(Error::Config {
                path: vlm.dir().join("preprocessor_config.json").display().to_string(),
                msg: format!(
                    "patch_size {}, temporal_patch_size {}, merge_size {} do not match the vision tower's {}, {}, {} ({origin})",
                    pc.patch_size,
                    pc.temporal_patch_size,
                    pc.merge_size,
                    vision_cfg.patch_size,
                    vision_cfg.temporal_patch_size,
                    vision_cfg.spatial_merge_size
                ),
            }
            .into());
        }
        // 3. prompts: image tokens per padded view, special ids consistent with config.json.
        let (th, tw) = preprocessor.target_size("a 224×224 view", PAD_TO, PAD_TO)?;
        let p = vision_cfg.patch_size;
        let per_view = visual.tokens([1, th / p, tw / p]);
        let prompts = PromptBuilder::from_dir(vlm.dir())?.with_image_tokens(per_view);
        if prompts.image_pad_id() != vlm_cfg.image_token_id {
            return Err(Error::Config {
                path: origin,
                msg: format!(
                    "tokenizer's <|image_pad|> is id {} but config.json says image_token_id {}",
                    prompts.image_pad_id(),
                    vlm_cfg.image_token_id
                ),
            }
            .into());
        }
        let image_tokens = ImageTokenIds {
            image_pad: vlm_cfg.image_token_id,
            video_pad: vlm_cfg.video_token_id,
            vision_start: vlm_cfg.vision_start_token_id,
            vision_end: vlm_cfg.vision_end_token_id,
        };
        let policy = A15Policy {
            config,
            vlm: text,
            visual,
            expert,
            heads,
            preprocessor,
            prompts,
            image_tokens,
            device: options.device,
        };
        Ok((policy, report))
    }

    /// The view the model sees of a camera frame: resize-with-pad to 224×224 on floats (the
    /// official chain's first step), back in 8 bits (round(255·v)), for logs and displays.
    pub fn padded_view(image: &RgbImage) -> PolicyResult<RgbImage> {
        let padded = resize_with_pad(&image.to_float(), PAD_TO, PAD_TO)?;
        let (h, w) = (padded.height(), padded.width());
        let plane = h * w;
        let planes = padded.data();
        let mut hwc = vec![0u8; 3 * plane];
        for (i, px) in hwc.chunks_exact_mut(3).enumerate() {
            for (c, v) in px.iter_mut().enumerate() {
                *v = (planes[c * plane + i] * 255.0).round().clamp(0.0, 255.0) as u8;
            }
        }
        Ok(RgbImage::new(image.label(), h, w, hwc)?)
    }

    /// The policy config.
    pub fn config(&self) -> &A15Config {
        &self.config
    }

    /// Device of the weights.
    pub fn device(&self) -> Device {
        self.device
    }

    /// Step 1: what the model sees of one observation. `views` are any subset of the slots
    /// (each at most once), `normalized_state` the state after normalization, at most
    /// `max_state_dim` values (zero-padded here).
    pub fn prepare(
        &self,
        views: &[View<'_>],
        normalized_state: &[f32],
        task: &str,
        mode: ControlMode,
    ) -> PolicyResult<PolicyInputs> {
        if views.is_empty() {
            return Err(Error::Input("no camera view given".into()).into());
        }
        let mut views: Vec<View<'_>> = views.to_vec();
        views.sort_by_key(|v| v.slot);
        let mut valid = vec![false; MAX_VIEWS];
        for v in &views {
            match valid.get_mut(v.slot) {
                Some(seen) if !*seen => *seen = true,
                Some(_) => {
                    return Err(Error::Input(format!("view slot {} is given twice", v.slot)).into())
                }
                None => {
                    return Err(Error::Input(format!(
                        "camera \"{}\" is in view slot {}, the model has {MAX_VIEWS} slots",
                        v.name, v.slot
                    ))
                    .into())
                }
            }
        }
        let width = self.config.max_state_dim;
        if normalized_state.len() > width {
            return Err(Error::Input(format!(
                "the normalized state has {} values, the model takes at most {width}",
                normalized_state.len()
            ))
            .into());
        }
        let mut state = normalized_state.to_vec();
        state.resize(width, 0.0);
        let patches = views
            .iter()
            .map(|v| {
                self.preprocessor
                    .preprocess_official(v.image, PAD_TO, PAD_TO)
            })
            .collect::<Result<Vec<_>, _>>()?;
        let prompt = A15Prompt::new(task, state.clone())
            .with_mode(mode.as_str())
            .with_view_mask(valid)
            .with_max_state_dim(width);
        let ids = self.prompts.eval(&prompt)?.input_ids;
        let scanned = MultimodalPrompt::scan(&ids, self.image_tokens, &patches, &self.visual)?;
        Ok(PolicyInputs {
            ids: scanned.ids,
            patches,
            layout: scanned.layout,
            positions: scanned.positions,
            state,
            slots: views.iter().map(|v| v.slot).collect(),
        })
    }

    /// Steps 2–5: the normalized chunk [chunk_size, max_action_dim] from `noise` of that shape,
    /// and the time each stage took.
    pub fn sample(
        &self,
        inputs: &PolicyInputs,
        noise: &Tensor,
        options: &SamplerOptions,
    ) -> PolicyResult<(Tensor, StageTimings)> {
        self.sample_with_taps(inputs, noise, options, None)
    }

    /// [`A15Policy::sample`] recording named intermediates: the vision tower's (`vision.*`), the
    /// VLM's (`embed`, `layer.N`, `norm`), `prefix.kv.N.key` / `.value` per full-attention layer
    /// ([P, kv_heads, head_dim]), `suffix.foresight`, and per step k `step.k.t`, `step.k.x`,
    /// `step.k.time_embedding`, `step.k.action_tokens`, `step.k.velocity`.
    pub fn sample_with_taps(
        &self,
        inputs: &PolicyInputs,
        noise: &Tensor,
        options: &SamplerOptions,
        mut taps: Option<&mut Taps>,
    ) -> PolicyResult<(Tensor, StageTimings)> {
        self.check_noise(noise)?;
        let mut timings = StageTimings::default();
        let clock = Instant::now();
        let embeds = self.embed(inputs, taps.as_deref_mut())?;
        timings.vision_ms = ms(clock);
        let clock = Instant::now();
        let prefix = self.prefix(&embeds, &inputs.positions, taps.as_deref_mut())?;
        timings.prefix_ms = ms(clock);
        let actions = self.denoise(&prefix, noise, options, &mut timings, taps)?;
        Ok((actions, timings))
    }

    /// The token embeddings of `ids` [L, hidden] without image features (for validation against
    /// a reference that puts its own features into the pad rows).
    pub fn text_embeddings(&self, ids: &[u32]) -> Result<Tensor> {
        self.vlm.embed(ids)
    }

    /// Step 2: prompt embeddings with the vision features in the pad rows [L, hidden].
    pub fn embed(&self, inputs: &PolicyInputs, taps: Option<&mut Taps>) -> Result<Tensor> {
        multimodal_embeddings(
            &self.vlm,
            &self.visual,
            &inputs.ids,
            &inputs.layout,
            &inputs.patches,
            taps,
        )
    }

    /// Step 3: runs the prefix (embeddings [L, hidden] and their 3-row positions) through the VLM
    /// once and keeps its cache.
    pub fn prefix(
        &self,
        embeds: &Tensor,
        positions: &Positions,
        mut taps: Option<&mut Taps>,
    ) -> Result<Prefix> {
        let mut cache = self.vlm.new_cache();
        let mut ctx =
            ForwardContext::causal(positions, Some(&mut cache)).with_taps(taps.as_deref_mut());
        self.vlm.forward(embeds, &mut ctx)?;
        if let Some(t) = taps {
            for i in 0..cache.layers.len() {
                if let Some((key, value)) = cache.key_value(i) {
                    t.record(format!("prefix.kv.{i}.key"), key);
                    t.record(format!("prefix.kv.{i}.value"), value);
                }
            }
        }
        Ok(Prefix {
            cache,
            positions: positions.clone(),
        })
    }

    /// Steps 4–5: denoises `noise` [chunk, max_action_dim] into normalized actions of the same
    /// shape after `prefix`.
    pub fn denoise(
        &self,
        prefix: &Prefix,
        noise: &Tensor,
        options: &SamplerOptions,
        timings: &mut StageTimings,
        mut taps: Option<&mut Taps>,
    ) -> Result<Tensor> {
        self.check_noise(noise)?;
        let cfg = &self.config;
        let foresight = self.heads.foresight_tokens();
        if let Some(t) = taps.as_deref_mut() {
            t.record("suffix.foresight", foresight);
        }
        let n_fore = foresight.dim(0)?;
        let expert_start = prefix.cache.attention_only();
        // 4. Foresight once: afterwards the cache holds [prefix ; foresight] K/V and the GDN
        // state after the foresight.
        let clock = Instant::now();
        let after_foresight = match options.foresight {
            ForesightMode::Cached => {
                let mut cache = expert_start.clone();
                let positions = suffix_positions(&prefix.positions, 0, n_fore);
                self.expert
                    .forward(foresight, &positions, &mut cache, AttentionScope::Full)?;
                timings.foresight_ms = ms(clock);
                Some(cache)
            }
            ForesightMode::Recompute => None,
        };
        let visible = suffix_visibility(prefix.len(), n_fore, cfg.chunk_size, &self.device)?;
        let action_positions = suffix_positions(&prefix.positions, n_fore, cfg.chunk_size);
        let suffix_positions = suffix_positions(&prefix.positions, 0, n_fore + cfg.chunk_size);
        // 5. Euler steps.
        let (times, dt) = step_times(cfg.num_inference_steps, options.schedule);
        let mut x = noise.clone();
        for (k, &t) in times.iter().enumerate() {
            let clock = Instant::now();
            let te = self.heads.time_embedding(t, &self.device)?;
            let actions = self.heads.action_tokens(&x, &te)?;
            let out = match &after_foresight {
                Some(cache) => {
                    let mut cache = cache.clone();
                    self.expert.forward(
                        &actions,
                        &action_positions,
                        &mut cache,
                        AttentionScope::Full,
                    )?
                }
                None => {
                    let mut cache = expert_start.clone();
                    let suffix = Tensor::cat(&[foresight, &actions], 0)?;
                    self.expert
                        .forward(
                            &suffix,
                            &suffix_positions,
                            &mut cache,
                            AttentionScope::Explicit(&visible),
                        )?
                        .narrow(0, n_fore, cfg.chunk_size)?
                }
            };
            let v = self.heads.velocity(&out)?;
            if let Some(tp) = taps.as_deref_mut() {
                tp.record(
                    format!("step.{k}.t"),
                    &Tensor::from_f32(vec![t], [1], &self.device)?,
                );
                tp.record(format!("step.{k}.time_embedding"), &te);
                tp.record(format!("step.{k}.action_tokens"), &actions);
                tp.record(format!("step.{k}.x"), &x);
                tp.record(format!("step.{k}.velocity"), &v);
            }
            x = x.add(&v.affine(dt, 0.0)?)?;
            timings.step_ms.push(ms(clock));
        }
        Ok(x)
    }

    fn check_noise(&self, noise: &Tensor) -> Result<()> {
        let cfg = &self.config;
        if noise.dims() != [cfg.chunk_size, cfg.max_action_dim] {
            return Err(Error::Input(format!(
                "noise must be [{}, {}], got {:?}",
                cfg.chunk_size,
                cfg.max_action_dim,
                noise.dims()
            )));
        }
        Ok(())
    }
}

fn ms(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1e3
}

/// The VLM text stack under [`VLM_PREFIX`], its embedding the tied table, and the config with the
/// table's row count as vocab_size.
fn load_vlm_text(
    loader: &WeightLoader,
    text_cfg: &TextModelConfig,
    options: TextModelOptions,
) -> Result<(Qwen35TextModel, TextModelConfig)> {
    let vlm_root = loader.root().pp(VLM_PREFIX);
    // The tied embedding: `save_model` keeps the lexicographically smallest name of shared
    // tensors, `…qwen3_5.lm_head.weight`; other writers keep `embed_tokens`.
    let embed_names = ["lm_head.weight", "model.language_model.embed_tokens.weight"];
    // The A1.5 vocabulary extension (2048 action tokens) resizes the embedding past the
    // config's vocab_size: the row count comes from the tensor.
    let rows = embed_names
        .iter()
        .find_map(|n| loader.store().record(&vlm_root.path(n)))
        .and_then(|r| r.shape.first().copied())
        .unwrap_or(text_cfg.vocab_size);
    if rows < text_cfg.vocab_size {
        return Err(Error::Config {
            path: "vlm config.json".into(),
            msg: format!(
                "the checkpoint's embedding has {rows} rows, fewer than the VLM vocab_size {}",
                text_cfg.vocab_size
            ),
        });
    }
    let cfg = TextModelConfig {
        vocab_size: rows,
        ..text_cfg.clone()
    };
    let embed = vlm_root.get_alias(&embed_names, &[cfg.vocab_size, cfg.hidden_size])?;
    let text = Qwen35TextModel::load(&vlm_root.pp("model.language_model"), &cfg, &[], options)?
        .with_embeddings(embed);
    Ok((text, cfg))
}

/// The expert's attention must have the VLM's K/V layout (heads × head_dim) for the joint
/// softmax; a bundle whose expert was built otherwise is refused before anything is computed.
fn check_expert_heads(
    loader: &WeightLoader,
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
    match loader.store().record(&name) {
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
