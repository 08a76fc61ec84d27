//! The hybrid cache: per layer either the Gated DeltaNet state (short-conv inputs + recurrent
//! state) or the full-attention K/V, plus the sequence length and the multimodal rope delta.

use crate::{Result, Tensor};

/// What one layer keeps between calls.
#[derive(Clone, Debug)]
pub enum LayerCache {
    /// Gated DeltaNet layer.
    Linear {
        /// The last `kernel` pre-conv inputs, oldest first: [kernel, conv_dim].
        conv_state: Tensor,
        /// S per value head: [Hv, Dk, Dv], f32.
        recurrent_state: Tensor,
    },
    /// Full-attention layer: K (after k_norm and RoPE) and V, [tokens, kv_heads, head_dim].
    Full {
        /// Keys.
        key: Tensor,
        /// Values.
        value: Tensor,
    },
}

/// Cache of a whole stack.
#[derive(Clone, Debug)]
pub struct HybridCache {
    /// One entry per layer; None until the layer has run.
    pub layers: Vec<Option<LayerCache>>,
    /// Tokens seen so far.
    pub seq_len: usize,
    /// Multimodal prompts: position of the next token = seq_len + rope_delta
    /// (max position + 1 − prompt length, often negative).
    pub rope_delta: i64,
}

impl HybridCache {
    /// An empty cache for `num_layers` layers.
    pub fn new(num_layers: usize) -> Self {
        HybridCache {
            layers: vec![None; num_layers],
            seq_len: 0,
            rope_delta: 0,
        }
    }

    /// The cache a stack with the same layer types starts from when its tokens attend to this
    /// one's (the A1.5 expert over the VLM prefix, official_model.md §3): the full-attention
    /// layers' K/V (shared, not copied) and the token count; no Gated DeltaNet state, so those
    /// layers start from zero.
    pub fn attention_only(&self) -> HybridCache {
        let layers = self
            .layers
            .iter()
            .map(|layer| match layer {
                Some(full @ LayerCache::Full { .. }) => Some(full.clone()),
                _ => None,
            })
            .collect();
        HybridCache {
            layers,
            seq_len: self.seq_len,
            rope_delta: self.rope_delta,
        }
    }

    /// The next text position (seq_len + rope_delta).
    pub fn next_position(&self) -> i64 {
        self.seq_len as i64 + self.rope_delta
    }

    /// K and V of a full-attention layer, if it has run.
    pub fn key_value(&self, layer: usize) -> Option<(&Tensor, &Tensor)> {
        match self.layers.get(layer)? {
            Some(LayerCache::Full { key, value }) => Some((key, value)),
            _ => None,
        }
    }

    /// Appends new K/V rows to a full-attention layer's cache; returns the whole K/V.
    pub(crate) fn append_kv(
        &mut self,
        layer: usize,
        key: Tensor,
        value: Tensor,
    ) -> Result<(Tensor, Tensor)> {
        let (k, v) = match self.layers.get(layer).cloned().flatten() {
            Some(LayerCache::Full { key: k0, value: v0 }) => (
                Tensor::cat(&[&k0, &key], 0)?,
                Tensor::cat(&[&v0, &value], 0)?,
            ),
            _ => (key, value),
        };
        if let Some(slot) = self.layers.get_mut(layer) {
            *slot = Some(LayerCache::Full {
                key: k.clone(),
                value: v.clone(),
            });
        }
        Ok((k, v))
    }
}
