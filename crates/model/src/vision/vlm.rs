//! `Qwen3_5ForConditionalGeneration` on images (qwen35.md §7.3): the multimodal prefix.
//!
//! 1. check the prompt layout against the images (one `<|vision_start|>` n×`<|image_pad|>`
//!    `<|vision_end|>` block per image, n = its token count)
//! 2. vision tower over all images' patch rows → merger outputs, images in order
//! 3. token embeddings with the pad rows replaced, in order, by those outputs
//! 4. 3-row mRoPE positions from `get_rope_index`; the rope delta goes into the cache for decoding
//! 5. the text stack and the LM head

use super::image_layout::{ImageLayout, ImageTokenIds};
use super::preprocess::ImagePatches;
use super::rope_index::{rope_index, RopeIndex};
use super::tower::VisionTower;
use crate::config::Qwen35Config;
use crate::qwen35::{ForwardContext, HybridCache, LoadOptions, Qwen35ForCausalLM, Qwen35TextModel};
use crate::weights::{LoadReport, SafetensorsStore, WeightLoader};
use crate::{Device, Error, Positions, Result, Taps, Tensor};
use std::path::Path;
use std::sync::Arc;

/// Checkpoint tensors the VLM leaves unread on purpose (multi-token prediction heads).
pub const IGNORED_FOR_VLM: &[&str] = &["mtp.*", "model.mtp.*"];

/// The Qwen3.5 vision-language model: text stack + head, vision tower, special token ids.
#[derive(Clone, Debug)]
pub struct Qwen35Vlm {
    /// The text stack and its LM head.
    pub lm: Qwen35ForCausalLM,
    /// `model.visual`.
    pub visual: VisionTower,
    /// Image token ids from config.json.
    pub tokens: ImageTokenIds,
}

/// What a multimodal prefill returns.
#[derive(Debug)]
pub struct MultimodalPrefill {
    /// [L, vocab].
    pub logits: Tensor,
    /// The positions used and the rope delta (also stored in the cache, when one was given).
    pub rope: RopeIndex,
}

impl Qwen35Vlm {
    /// Loads a `Qwen3_5ForConditionalGeneration` checkpoint directory. Fails with the whole load
    /// report if anything does not match (only `mtp.*` may be left unread).
    pub fn from_dir(
        dir: impl AsRef<Path>,
        device: &Device,
        options: LoadOptions,
    ) -> Result<(Self, LoadReport)> {
        let dir = dir.as_ref();
        let origin = dir.join("config.json").display().to_string();
        let cfg = Qwen35Config::from_path(dir)?;
        let store = Arc::new(SafetensorsStore::open(dir)?);
        Self::from_store(store, &cfg, &origin, device, options)
    }

    /// Loads from an opened store; `origin` names the config in errors.
    pub fn from_store(
        store: Arc<SafetensorsStore>,
        cfg: &Qwen35Config,
        origin: &str,
        device: &Device,
        options: LoadOptions,
    ) -> Result<(Self, LoadReport)> {
        let vision_cfg = cfg.vision_config.as_ref().ok_or_else(|| Error::Config {
            path: origin.into(),
            msg: "no vision_config: this is a text-only checkpoint, images cannot be used".into(),
        })?;
        let text_cfg = cfg.text(origin)?;
        if vision_cfg.out_hidden_size != text_cfg.hidden_size {
            return Err(Error::Config {
                path: origin.into(),
                msg: format!(
                    "vision_config.out_hidden_size {} must equal text hidden_size {}",
                    vision_cfg.out_hidden_size, text_cfg.hidden_size
                ),
            });
        }
        let loader = WeightLoader::new(store, *device, options.dtype);
        let root = loader.root();
        let model = Qwen35TextModel::load(
            &root.pp("model.language_model"),
            &text_cfg,
            &["embed_tokens.weight"],
            options.text,
        )?;
        let visual = VisionTower::load(&root.pp("model.visual"), vision_cfg)?;
        let mut allow = IGNORED_FOR_VLM.to_vec();
        let lm_head = if text_cfg.tie_word_embeddings {
            allow.push("lm_head.weight");
            model
                .embeddings()
                .cloned()
                .ok_or_else(|| Error::Msg("tied head without embeddings".into()))?
        } else {
            root.get(
                "lm_head.weight",
                &[text_cfg.vocab_size, text_cfg.hidden_size],
            )?
        };
        let report = loader.finish_strict(&allow)?;
        let tokens = ImageTokenIds {
            image_pad: cfg.image_token_id,
            video_pad: cfg.video_token_id,
            vision_start: cfg.vision_start_token_id,
            vision_end: cfg.vision_end_token_id,
        };
        Ok((
            Qwen35Vlm {
                lm: Qwen35ForCausalLM { model, lm_head },
                visual,
                tokens,
            },
            report,
        ))
    }

    /// Merged tokens per image, in order (what the prompt must hold between start and end).
    pub fn tokens_per_image(&self, images: &[ImagePatches]) -> Vec<usize> {
        images
            .iter()
            .map(|i| self.visual.tokens(i.grid_thw))
            .collect()
    }

    /// Runs a prompt whose image blocks are laid out for `images` (see
    /// [`super::image_layout::expand_image_pads`]). With a cache, it must be empty; it is filled
    /// and gets the rope delta, so decode steps continue at `seq_len + rope_delta`.
    /// Taps: the vision ones, then `embed`, `layer.N.mixer`, `layer.N`, `norm`, `logits`.
    pub fn prefill(
        &self,
        ids: &[u32],
        images: &[ImagePatches],
        mut cache: Option<&mut HybridCache>,
        mut taps: Option<&mut Taps>,
    ) -> Result<MultimodalPrefill> {
        if let Some(c) = cache.as_deref() {
            if c.seq_len != 0 {
                return Err(Error::Input(format!(
                    "a multimodal prefill needs an empty cache, this one holds {} tokens",
                    c.seq_len
                )));
            }
        }
        // 1., 4. layout and mRoPE positions.
        let prompt = MultimodalPrompt::scan(ids, self.tokens, images, &self.visual)?;
        // 2.-3. tower, then scatter into the pad rows.
        let embeds = multimodal_embeddings(
            &self.lm.model,
            &self.visual,
            &prompt.ids,
            &prompt.layout,
            images,
            taps.as_deref_mut(),
        )?;
        // 5. text stack + head.
        let mut ctx = ForwardContext::causal(&prompt.positions, cache.as_deref_mut())
            .with_taps(taps.as_deref_mut());
        let hidden = self.lm.model.forward(&embeds, &mut ctx)?;
        let logits = self.lm.logits(&hidden)?;
        if let Some(t) = taps {
            t.record("logits", &logits);
        }
        if let Some(c) = cache {
            c.rope_delta = prompt.rope_delta;
        }
        Ok(MultimodalPrefill {
            logits,
            rope: RopeIndex {
                positions: [prompt.positions.t, prompt.positions.h, prompt.positions.w],
                rope_delta: prompt.rope_delta,
            },
        })
    }
}

/// A prompt's token ids with where its images go: one `<|vision_start|>` n×`<|image_pad|>`
/// `<|vision_end|>` block per image (n = its merged token count) and the 3-row mRoPE positions
/// (`get_rope_index`).
#[derive(Clone, Debug)]
pub struct MultimodalPrompt {
    /// Token ids, image pads expanded.
    pub ids: Vec<u32>,
    /// Where each image's pad rows are.
    pub layout: ImageLayout,
    /// 3-row mRoPE positions.
    pub positions: Positions,
    /// max(position) + 1 − len: where decoding continues.
    pub rope_delta: i64,
}

impl MultimodalPrompt {
    /// Checks `ids` against `images` (patch width, block sizes) and computes the positions.
    pub fn scan(
        ids: &[u32],
        tokens: ImageTokenIds,
        images: &[ImagePatches],
        visual: &VisionTower,
    ) -> Result<Self> {
        let vision = visual.config();
        for img in images {
            if img.patch_dim != visual.patch_dim()
                || img.pixel_values.len() != img.rows() * img.patch_dim
            {
                return Err(Error::Input(format!(
                    "image {}: patch rows of {} values (grid {:?}) do not fit the tower, which takes {} (3·{}·{}²)",
                    img.label,
                    img.patch_dim,
                    img.grid_thw,
                    visual.patch_dim(),
                    vision.temporal_patch_size,
                    vision.patch_size
                )));
            }
        }
        let merge = vision.spatial_merge_size;
        let grids: Vec<[usize; 3]> = images.iter().map(|i| i.grid_thw).collect();
        let labels: Vec<&str> = images.iter().map(|i| i.label.as_str()).collect();
        let layout = ImageLayout::scan(ids, tokens, &grids, &labels, merge)?;
        let rope = rope_index(ids, tokens.image_pad, &grids, merge)?;
        let [t, h, w] = rope.positions;
        Ok(MultimodalPrompt {
            ids: ids.to_vec(),
            layout,
            positions: Positions { t, h, w },
            rope_delta: rope.rope_delta,
        })
    }
}

/// The input embeddings of a multimodal prompt (qwen35.md §7.3): the token embeddings with each
/// image's pad rows replaced, in order, by the vision tower's merger outputs for it. Shared by
/// [`Qwen35Vlm::prefill`] and the A1.5 policy prefix.
pub fn multimodal_embeddings(
    text: &Qwen35TextModel,
    visual: &VisionTower,
    ids: &[u32],
    layout: &ImageLayout,
    images: &[ImagePatches],
    taps: Option<&mut Taps>,
) -> Result<Tensor> {
    let embeds = text.embed(ids)?;
    if images.is_empty() {
        return Ok(embeds);
    }
    let rows: usize = images.iter().map(|i| i.rows()).sum();
    let mut pixels = Vec::with_capacity(rows * visual.patch_dim());
    for image in images {
        pixels.extend_from_slice(&image.pixel_values);
    }
    let pixels = Tensor::from_f32(pixels, [rows, visual.patch_dim()], &text.device())?;
    let grids: Vec<[usize; 3]> = images.iter().map(|i| i.grid_thw).collect();
    let features = visual.forward(&pixels, &grids, taps)?;
    let pad_rows: Vec<usize> = layout
        .blocks
        .iter()
        .flat_map(|&(start, n)| start..start + n)
        .collect();
    embeds.scatter_rows(&pad_rows, &features)
}
