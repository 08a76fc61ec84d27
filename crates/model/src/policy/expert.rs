//! Mixture-of-Transformers suffix pass through the unified expert (official_model.md §3):
//! the expert is a Qwen3.5 text stack of its own (hidden He) whose layers match the VLM's, run
//! by the same layer loop as the language model ([`Qwen35TextModel::forward`]).
//!
//! - Gated DeltaNet layers: the expert's own weights, **zero** initial state, causal over the
//!   suffix [foresight ; actions]; no information from the VLM.
//! - Full-attention layers: the expert's own norms/projections/gate; its queries attend over
//!   [VLM prefix K/V of the same layer ; its own K/V] under one softmax.
//! - Positions: max prefix position (per axis) + 1 + j for suffix token j.
//!
//! Both halves are one [`HybridCache`]: the expert starts from the VLM prefix's attention K/V
//! ([`HybridCache::attention_only`]) and, after the foresight tokens, holds [prefix ; foresight]
//! K/V and the GDN state after the foresight. Foresight rows never see action rows, so that
//! cache does not depend on x_t or t: each Euler step clones it (tensors are shared) and runs
//! only the action tokens. The official form (all suffix tokens every step under the block
//! mask) is kept as the reference ([`ForesightMode::Recompute`](super::ForesightMode)).

use crate::qwen35::{AttentionScope, ForwardContext, HybridCache, Qwen35TextModel};
use crate::{Device, Positions, Result, Tensor};

/// The expert stack (`model.qwen3_5_with_expert.action_expert`): layers and final norm, no
/// embeddings.
#[derive(Clone, Debug)]
pub(crate) struct UnifiedExpert {
    stack: Qwen35TextModel,
}

impl UnifiedExpert {
    /// The expert over a loaded stack.
    pub(crate) fn new(stack: Qwen35TextModel) -> Self {
        UnifiedExpert { stack }
    }

    /// Runs suffix tokens [n, He] at `positions` after what `cache` holds (the VLM prefix's K/V,
    /// possibly followed by the foresight's), appending their K/V and GDN state to it; returns
    /// the normed outputs [n, He].
    pub fn forward(
        &self,
        tokens: &Tensor,
        positions: &Positions,
        cache: &mut HybridCache,
        scope: AttentionScope<'_>,
    ) -> Result<Tensor> {
        let mut ctx = ForwardContext::causal(positions, Some(cache)).with_scope(scope);
        self.stack.forward(tokens, &mut ctx)
    }
}

/// Positions of suffix tokens `start..start + len` after a prefix at `prefix` positions: per
/// axis, max(prefix) + 1 + j.
pub(crate) fn suffix_positions(prefix: &Positions, start: usize, len: usize) -> Positions {
    let row = |axis: &[i64]| {
        let next = axis.iter().copied().max().unwrap_or(-1) + 1;
        (0..len).map(|j| next + (start + j) as i64).collect()
    };
    Positions {
        t: row(&prefix.t),
        h: row(&prefix.h),
        w: row(&prefix.w),
    }
}

/// The official suffix mask [S, P + S] for `foresight` + `actions` tokens after `prefix_len`
/// prefix tokens: every row sees the whole prefix (no FAST tokens at inference); foresight rows
/// see all foresight; action rows see all foresight and all actions.
pub(crate) fn suffix_visibility(
    prefix_len: usize,
    foresight: usize,
    actions: usize,
    device: &Device,
) -> Result<Tensor> {
    let s = foresight + actions;
    let cols = prefix_len + s;
    let mut m = vec![1.0f32; s * cols];
    for row in 0..foresight {
        for col in prefix_len + foresight..cols {
            m[row * cols + col] = 0.0;
        }
    }
    Tensor::from_f32(m, [s, cols], device)
}
