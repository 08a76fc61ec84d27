//! The Policy API: `Policy::load(bundle, options)`, then `policy.infer(&observation)` for each
//! control step. Replay, the live service and Python all go through [`Policy::infer_with`], so
//! what is tested offline is what runs on the robot.
//!
//! One step (ARCHITECTURE.md, data flow):
//! 1. check the observation against the embodiment (cameras, state width, finiteness, mode)
//! 2. images: resize-with-pad 224 → Qwen processor on floats → patches, views in slot order
//! 3. prompt: normalized padded state → bins → chat template → ids with image pads expanded
//! 4. vision tower → features scattered into the pad rows; 3-row mRoPE positions
//! 5. prefix through the VLM once → full-attention K/V
//! 6. expert + 10 Euler steps from the noise → normalized actions [50, 32]
//! 7. un-reorder, unnormalize, delta → absolute, clip → raw actions [50, D]

use crate::bundle::Bundle;
use crate::embodiment::{Embodiment, CONTROL_MODES, MAX_VIEWS};
use crate::error::{Result, RuntimeError};
use crate::observation::{ActionChunk, ChunkHeader, Noise, Observation};
use crate::process::StateActionMap;
use internvla_model::policy::{seeded_noise, A15Model, A15Options, SampleContext, SamplerOptions};
use internvla_model::qwen35::{Positions, RopeFrequencies};
use internvla_model::tokenize::prompt::{A15Prompt, PromptBuilder};
use internvla_model::vision::{
    rope_index, ImageLayout, ImagePatches, ImageTokenIds, Preprocessor, PreprocessorConfig,
    RgbImage, VisionTower,
};
use internvla_model::weights::{WeightDTypePolicy, WeightLoader};
use internvla_model::{Device, Tensor};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

/// The side of the square each view is padded to before the Qwen processor (the official
/// `ResizeImagesWithPadFn(224, 224)`).
pub const PAD_TO: usize = 224;

/// How a policy is loaded and run.
#[derive(Clone, Debug)]
pub struct PolicyOptions {
    /// Where it computes.
    pub device: Device,
    /// f32 everywhere (parity target) or bf16-stored matrices with f32 compute.
    pub dtype: WeightDTypePolicy,
    /// Rotary rounding; None = the bundle's construction dtype decides (official default).
    pub rope: Option<RopeFrequencies>,
    /// Step times and foresight reuse.
    pub sampler: SamplerOptions,
    /// Overrides the bundle's embodiment.
    pub embodiment: Option<Embodiment>,
    /// Control rate of the robot (Hz), for the chunk header's dt.
    pub control_hz: Option<f64>,
}

impl Default for PolicyOptions {
    fn default() -> Self {
        PolicyOptions {
            device: Device::Cpu,
            dtype: WeightDTypePolicy::F32,
            rope: None,
            sampler: SamplerOptions::default(),
            embodiment: None,
            control_hz: None,
        }
    }
}

/// What the model sees of one observation.
#[derive(Clone, Debug)]
pub struct PreparedObservation {
    /// Prompt token ids, image pads expanded.
    pub ids: Vec<u32>,
    /// Patch rows per view, in slot order.
    pub patches: Vec<ImagePatches>,
    /// Where each view's pad tokens are.
    pub layout: ImageLayout,
    /// 3-row mRoPE positions.
    pub positions: Positions,
    /// Normalized state padded to the model width (what the bins were made from).
    pub prompt_state: Vec<f32>,
}

/// The pieces a [`Policy`] is made of, for callers that build them without a bundle (synthetic
/// weights at real shapes for benchmarks, tests).
pub struct PolicyParts {
    /// VLM text stack, expert and heads.
    pub model: A15Model,
    /// The vision tower.
    pub visual: VisionTower,
    /// The Qwen image processor.
    pub preprocessor: Preprocessor,
    /// Tokenizer + chat template, image tokens per view set.
    pub prompts: PromptBuilder,
    /// Image special token ids.
    pub tokens: ImageTokenIds,
    /// The embodiment's numeric map.
    pub map: StateActionMap,
    /// Run options.
    pub options: PolicyOptions,
    /// Identifies the weights in chunk headers.
    pub bundle_hash: String,
}

/// A loaded policy.
pub struct Policy {
    model: A15Model,
    visual: VisionTower,
    preprocessor: Preprocessor,
    prompts: PromptBuilder,
    tokens: ImageTokenIds,
    map: StateActionMap,
    options: PolicyOptions,
    bundle_hash: String,
    sequence: AtomicU64,
}

impl Policy {
    /// Loads a bundle: weights (strict load report), tokenizer and template, preprocessor and
    /// the embodiment (the options' or the bundle's), checked against the statistics.
    pub fn load(bundle: &Bundle, options: PolicyOptions) -> Result<Self> {
        let embodiment = options
            .embodiment
            .clone()
            .or_else(|| bundle.embodiment.clone())
            .ok_or_else(|| RuntimeError::Bundle {
                path: bundle.dir.display().to_string(),
                msg: "no embodiment: the bundle carries no embodiment.toml and none was given"
                    .into(),
            })?;
        let cfg = &bundle.config;
        let map = StateActionMap::new(
            embodiment,
            &bundle.stats,
            cfg.max_state_dim,
            cfg.max_action_dim,
        )?;
        let origin = bundle.vlm_dir.join("config.json").display().to_string();
        let text_cfg = bundle.vlm_config.text(&origin)?;
        let vision_cfg =
            bundle
                .vlm_config
                .vision_config
                .clone()
                .ok_or_else(|| RuntimeError::Bundle {
                    path: origin.clone(),
                    msg: "no vision_config".into(),
                })?;
        let a15 = A15Options {
            dtype: options.dtype,
            rope: options.rope,
            ..Default::default()
        };
        let loader = WeightLoader::new(bundle.store.clone(), options.device, options.dtype);
        let (model, allow) = A15Model::load_from(&loader, cfg.clone(), &text_cfg, a15)?;
        let rope = options.rope.unwrap_or(if cfg.constructed_in_bf16() {
            RopeFrequencies::Bf16Rounded
        } else {
            RopeFrequencies::Exact
        });
        let visual = VisionTower::load(
            &loader
                .root()
                .pp(internvla_model::policy::VLM_PREFIX)
                .pp("model.visual"),
            &vision_cfg,
        )?
        .with_rope_frequencies(rope);
        loader.finish_strict(&allow)?;
        let preprocessor = Preprocessor::new(PreprocessorConfig::from_file(
            bundle.vlm_dir.join("preprocessor_config.json"),
        )?)?;
        let (th, tw) = preprocessor.target_size("a 224×224 view", PAD_TO, PAD_TO)?;
        let p = vision_cfg.patch_size;
        let per_view = visual.tokens([1, th / p, tw / p]);
        let prompts = PromptBuilder::from_dir(&bundle.vlm_dir)?.with_image_tokens(per_view);
        if prompts.image_pad_id() != bundle.vlm_config.image_token_id {
            return Err(RuntimeError::Bundle {
                path: bundle.vlm_dir.display().to_string(),
                msg: format!(
                    "tokenizer's <|image_pad|> is id {} but config.json says image_token_id {}",
                    prompts.image_pad_id(),
                    bundle.vlm_config.image_token_id
                ),
            });
        }
        let vc = &bundle.vlm_config;
        let tokens = ImageTokenIds {
            image_pad: vc.image_token_id,
            video_pad: vc.video_token_id,
            vision_start: vc.vision_start_token_id,
            vision_end: vc.vision_end_token_id,
        };
        Ok(Policy::from_parts(PolicyParts {
            model,
            visual,
            preprocessor,
            prompts,
            tokens,
            map,
            options,
            bundle_hash: bundle.hash.clone(),
        }))
    }

    /// A policy from already-built parts.
    pub fn from_parts(p: PolicyParts) -> Self {
        Policy {
            model: p.model,
            visual: p.visual,
            preprocessor: p.preprocessor,
            prompts: p.prompts,
            tokens: p.tokens,
            map: p.map,
            options: p.options,
            bundle_hash: p.bundle_hash,
            sequence: AtomicU64::new(0),
        }
    }

    /// The embodiment in use.
    pub fn embodiment(&self) -> &Embodiment {
        &self.map.embodiment
    }

    /// Raw state width the policy expects.
    pub fn state_dim(&self) -> usize {
        self.map.state_dim
    }

    /// Raw action width it returns.
    pub fn action_dim(&self) -> usize {
        self.map.action_dim
    }

    /// Actions per chunk.
    pub fn horizon(&self) -> usize {
        self.model.config.chunk_size
    }

    /// One control step with noise drawn from seed = the chunk's sequence number.
    pub fn infer(&self, obs: &Observation) -> Result<ActionChunk> {
        let seq = self.sequence.load(Ordering::Relaxed);
        self.infer_with(obs, &Noise::Seed(seq))
    }

    /// Steps 1–3 for one observation: checks, image patches in slot order, prompt ids, image
    /// layout and positions. Public so callers (and tests) can inspect exactly what the model
    /// will see.
    pub fn prepare(&self, obs: &Observation) -> Result<PreparedObservation> {
        let emb = &self.map.embodiment;
        if obs.views.len() > MAX_VIEWS {
            return Err(RuntimeError::Observation(format!(
                "{} views given, the model has {MAX_VIEWS} slots",
                obs.views.len()
            )));
        }
        if obs.views.is_empty() {
            return Err(RuntimeError::Observation(format!(
                "no camera view given; this embodiment has: {}",
                emb.cameras.join(", ")
            )));
        }
        let mut slotted: Vec<(usize, &(String, RgbImage))> = Vec::new();
        for view in &obs.views {
            let slot = emb.slot_of(&view.0)?;
            if slotted.iter().any(|(s, _)| *s == slot) {
                return Err(RuntimeError::Observation(format!(
                    "camera \"{}\" is given twice",
                    view.0
                )));
            }
            slotted.push((slot, view));
        }
        slotted.sort_by_key(|(s, _)| *s);
        let mode = obs
            .control_mode
            .clone()
            .unwrap_or_else(|| emb.control_mode.clone());
        if !CONTROL_MODES.contains(&mode.as_str()) {
            return Err(RuntimeError::Observation(format!(
                "unknown control mode \"{mode}\"; known: {}",
                CONTROL_MODES.join(", ")
            )));
        }
        let state = self.map.prompt_state(&obs.state)?;
        let patches = slotted
            .iter()
            .map(|(_, (_, img))| self.preprocessor.preprocess_official(img, PAD_TO, PAD_TO))
            .collect::<std::result::Result<Vec<_>, _>>()?;
        let mut mask = vec![false; MAX_VIEWS];
        for (s, _) in &slotted {
            mask[*s] = true;
        }
        let prompt = A15Prompt::new(obs.task.clone(), state.clone())
            .with_mode(mode)
            .with_view_mask(mask);
        let ids = self.prompts.eval(&prompt)?.input_ids;
        let grids: Vec<[usize; 3]> = patches.iter().map(|p| p.grid_thw).collect();
        let labels: Vec<&str> = slotted.iter().map(|(_, (name, _))| name.as_str()).collect();
        let merge = self.visual.config().spatial_merge_size;
        let layout = ImageLayout::scan(&ids, self.tokens, &grids, &labels, merge)?;
        let rope = rope_index(&ids, self.tokens.image_pad, &grids, merge)?;
        let [t, h, w] = rope.positions;
        Ok(PreparedObservation {
            ids,
            patches,
            layout,
            positions: Positions { t, h, w },
            prompt_state: state,
        })
    }

    /// One control step with the given noise.
    pub fn infer_with(&self, obs: &Observation, noise: &Noise) -> Result<ActionChunk> {
        let total = Instant::now();
        let mut timings = BTreeMap::new();
        let mut lap = |name: &str, since: &mut Instant| {
            timings.insert(name.to_string(), since.elapsed().as_secs_f64() * 1e3);
            *since = Instant::now();
        };
        let device = self.model.device();
        let cfg = &self.model.config;
        let noise = match noise {
            Noise::Seed(s) => seeded_noise(*s, cfg.chunk_size, cfg.max_action_dim, &device)?,
            Noise::Injected(v) => {
                if v.len() != cfg.chunk_size * cfg.max_action_dim {
                    return Err(RuntimeError::Observation(format!(
                        "noise has {} values, expected {}×{}",
                        v.len(),
                        cfg.chunk_size,
                        cfg.max_action_dim
                    )));
                }
                if v.iter().any(|x| !x.is_finite()) {
                    return Err(RuntimeError::Observation(
                        "noise holds NaN or infinite values".into(),
                    ));
                }
                Tensor::from_f32(v.clone(), [cfg.chunk_size, cfg.max_action_dim], &device)?
            }
        };
        // 1.–3. Checks, patches, prompt: nothing is computed for a bad observation.
        let mut clock = Instant::now();
        let PreparedObservation {
            ids,
            patches,
            layout,
            positions,
            ..
        } = self.prepare(obs)?;
        lap("preprocess", &mut clock);
        // 4. Vision features into the pad rows.
        let grids: Vec<[usize; 3]> = patches.iter().map(|p| p.grid_thw).collect();
        let rows: usize = patches.iter().map(|p| p.rows()).sum();
        let pixels: Vec<f32> = patches
            .iter()
            .flat_map(|p| p.pixel_values.iter().copied())
            .collect();
        let pixels = Tensor::from_f32(pixels, [rows, self.visual.patch_dim()], &device)?;
        let features = self.visual.forward(&pixels, &grids, None)?;
        lap("vision", &mut clock);
        let pad_rows: Vec<usize> = layout.blocks.iter().flat_map(|&(s, n)| s..s + n).collect();
        let embeds = self
            .model
            .vlm_text
            .embed(&ids)?
            .scatter_rows(&pad_rows, &features)?;
        // 5. Prefix.
        let prefix = self.model.prefix(&embeds, &positions, None)?;
        lap("prefix", &mut clock);
        // 6. Denoise.
        let mut ctx = SampleContext::default();
        let actions_model = self
            .model
            .sample(&prefix, &noise, &self.options.sampler, &mut ctx)?
            .to_vec_f32()?;
        timings.insert("foresight".into(), ctx.foresight_ms);
        for (k, ms) in ctx.step_ms.iter().enumerate() {
            timings.insert(format!("step_{k}"), *ms);
        }
        clock = Instant::now();
        // 7. Back to the robot's space.
        let actions = self.map.actions_out(&actions_model, &obs.state)?;
        timings.insert("post".into(), clock.elapsed().as_secs_f64() * 1e3);
        timings.insert("total".into(), total.elapsed().as_secs_f64() * 1e3);
        let sequence = self.sequence.fetch_add(1, Ordering::Relaxed);
        Ok(ActionChunk {
            actions,
            action_dim: self.map.action_dim,
            actions_model,
            model_action_dim: cfg.max_action_dim,
            header: ChunkHeader {
                sequence,
                observation_stamp_ns: obs.stamp_ns,
                dt: self.options.control_hz.map(|hz| 1.0 / hz),
                horizon: cfg.chunk_size,
                bundle_hash: self.bundle_hash.clone(),
                timings_ms: timings,
            },
        })
    }
}
