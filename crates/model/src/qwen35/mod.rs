//! Qwen3.5 (dense) as transformers 5.23.0 computes it: the hybrid text stack
//! ([`Qwen35TextModel`]), its cache, and the causal LM with tied or untied head
//! ([`Qwen35ForCausalLM`]) that reads both `Qwen3_5ForCausalLM` checkpoints (`model.*`) and the
//! text path of `Qwen3_5ForConditionalGeneration` ones (`model.language_model.*`).

mod attention;
mod cache;
mod gdn;
mod mlp;

mod text;

pub use attention::{AttentionInputs, AttentionScope, GatedAttention};
pub use cache::{HybridCache, LayerCache};
pub use gdn::GatedDeltaNet;
pub use mlp::Mlp;

pub use text::{DecoderLayer, ForwardContext, Qwen35TextModel, TextModelOptions};

use crate::config::{Qwen35Config, TextModelConfig};
use crate::weights::{LoadReport, SafetensorsStore, WeightDTypePolicy, WeightLoader};
use crate::{Device, Error, Positions, Result, Taps, Tensor};
use std::path::Path;
use std::sync::Arc;

/// Checkpoint tensors a text-only model leaves unread on purpose.
pub const IGNORED_FOR_TEXT: &[&str] = &["mtp.*", "model.visual.*", "model.mtp.*"];

/// The text model plus its LM head.
#[derive(Clone, Debug)]
pub struct Qwen35ForCausalLM {
    /// The stack.
    pub model: Qwen35TextModel,
    /// [vocab, hidden]: `lm_head.weight`, or the embedding when tied.
    pub lm_head: Tensor,
}

/// Options for loading a checkpoint.
#[derive(Clone, Copy, Debug, Default)]
pub struct LoadOptions {
    /// Weight storage.
    pub dtype: WeightDTypePolicy,
    /// Numerics of the forward pass.
    pub text: TextModelOptions,
}

impl Qwen35ForCausalLM {
    /// Loads a Hugging Face Qwen3.5 checkpoint directory (config.json + safetensors, single or
    /// sharded). Fails with the whole load report if anything does not match.
    pub fn from_dir(
        dir: impl AsRef<Path>,
        device: &Device,
        options: LoadOptions,
    ) -> Result<(Self, LoadReport)> {
        let dir = dir.as_ref();
        let cfg = Qwen35Config::from_path(dir)?;
        let text_cfg = cfg.text(&dir.join("config.json").display().to_string())?;
        let store = Arc::new(SafetensorsStore::open(dir)?);
        Self::from_store(store, &text_cfg, device, options)
    }

    /// Loads from an opened store with a resolved config.
    pub fn from_store(
        store: Arc<SafetensorsStore>,
        cfg: &TextModelConfig,
        device: &Device,
        options: LoadOptions,
    ) -> Result<(Self, LoadReport)> {
        let loader = WeightLoader::new(store.clone(), *device, options.dtype);
        let root = loader.root();
        // VLM checkpoints nest the text stack under model.language_model; CausalLM under model.
        let prefix = if store
            .names()
            .any(|n| n.starts_with("model.language_model."))
        {
            "model.language_model"
        } else {
            "model"
        };
        let model = Qwen35TextModel::load(
            &root.pp(prefix),
            cfg,
            &["embed_tokens.weight"],
            options.text,
        )?;
        let mut allow: Vec<&str> = IGNORED_FOR_TEXT.to_vec();
        let lm_head = if cfg.tie_word_embeddings {
            // A tied checkpoint may still carry a copy of the head; it is not read.
            allow.push("lm_head.weight");
            model
                .embeddings()
                .cloned()
                .ok_or_else(|| Error::Msg("tied head without embeddings".into()))?
        } else {
            root.get("lm_head.weight", &[cfg.vocab_size, cfg.hidden_size])?
        };
        let report = loader.finish_strict(&allow)?;
        Ok((Qwen35ForCausalLM { model, lm_head }, report))
    }

    /// Logits [L, vocab] of hidden states [L, hidden].
    pub fn logits(&self, hidden: &Tensor) -> Result<Tensor> {
        hidden.linear(&self.lm_head, None)
    }

    /// Runs token ids after whatever the cache holds (text positions continue from
    /// `cache.next_position()`), returning logits [L, vocab].
    pub fn forward_ids(
        &self,
        ids: &[u32],
        cache: Option<&mut HybridCache>,
        taps: Option<&mut Taps>,
    ) -> Result<Tensor> {
        let embeds = self.model.embed(ids)?;
        let start = cache.as_ref().map(|c| c.next_position()).unwrap_or(0);
        let positions = Positions::text(start, ids.len());
        let mut ctx = ForwardContext::causal(&positions, cache).with_taps(taps);
        let hidden = self.model.forward(&embeds, &mut ctx)?;
        let logits = self.logits(&hidden)?;
        if let Some(t) = ctx.taps.as_deref_mut() {
            t.record("logits", &logits);
        }
        Ok(logits)
    }
}
