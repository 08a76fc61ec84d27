//! Mixture-of-Transformers suffix pass through the unified expert (official_model.md §3):
//! the expert is a Qwen3.5 text stack of its own (hidden He) whose layers match the VLM's.
//!
//! - Gated DeltaNet layers: the expert's own weights, **zero** initial state, causal over the
//!   suffix [foresight ; actions]; no information from the VLM.
//! - Full-attention layers: the expert's own norms/projections/gate; its queries attend over
//!   [VLM prefix K/V of the same layer ; its own K/V] under one softmax.
//! - Positions: max prefix position (per axis) + 1 + j for suffix token j.
//!
//! Foresight rows never see action rows, so their per-layer K/V and the GDN state after them do
//! not depend on x_t or t: [`ForesightCache`] keeps them per observation and each Euler step runs
//! only the action tokens. [`UnifiedExpert::forward_suffix`] is the official form (all suffix
//! tokens every step under the block mask), kept as the reference.

use crate::qwen35::{LayerCache, Mixer, Positions, Qwen35TextModel, Taps};
use crate::{AttentionMask, Result, Tensor};

/// The 6 full-attention layers' prefix K/V ([P, Hkv, hd], after k_norm and RoPE) and where the
/// suffix positions start.
#[derive(Clone, Debug)]
pub struct PrefixKv {
    /// One entry per layer; Some for full-attention layers.
    pub layers: Vec<Option<(Tensor, Tensor)>>,
    /// Prefix tokens.
    pub len: usize,
    /// max(prefix positions) + 1 per axis (T, H, W).
    pub next_position: [i64; 3],
}

impl PrefixKv {
    /// Positions of suffix tokens `start..start+len`.
    pub fn suffix_positions(&self, start: usize, len: usize) -> Positions {
        let row = |axis: usize| {
            (0..len)
                .map(|j| self.next_position[axis] + (start + j) as i64)
                .collect()
        };
        Positions {
            t: row(0),
            h: row(1),
            w: row(2),
        }
    }
}

/// Per-observation state after the foresight tokens: each GDN layer's conv/recurrent state and
/// each attention layer's K/V over [prefix ; foresight].
#[derive(Clone, Debug)]
pub struct ForesightCache {
    gdn: Vec<Option<LayerCache>>,
    kv: Vec<Option<(Tensor, Tensor)>>,
    foresight_len: usize,
}

/// The expert stack (`model.qwen3_5_with_expert.action_expert`).
#[derive(Clone, Debug)]
pub struct UnifiedExpert {
    /// Layers and final norm (no embeddings).
    pub stack: Qwen35TextModel,
}

/// Where a pass starts from and what it keeps.
struct Pass<'a> {
    /// K/V already there before this pass's tokens, per layer.
    kv_before: &'a [Option<(Tensor, Tensor)>],
    /// GDN state to continue from (None: zero state).
    gdn_start: Option<&'a [Option<LayerCache>]>,
    mask: AttentionMask<'a>,
    /// Record the GDN states and the concatenated K/V here.
    keep: Option<&'a mut ForesightCache>,
}

impl UnifiedExpert {
    fn pass(
        &self,
        tokens: &Tensor,
        positions: &Positions,
        mut p: Pass<'_>,
        mut taps: Option<&mut Taps>,
        tag: &str,
    ) -> Result<Tensor> {
        let stack = &self.stack;
        let (cos, sin) = stack.rope.cos_sin(positions, &stack.device())?;
        let mut h = tokens.clone();
        for (i, layer) in stack.layers.iter().enumerate() {
            let x = layer.input_layernorm.forward(&h)?;
            let mixed = match &layer.mixer {
                Mixer::GatedDeltaNet(gdn) => {
                    let mut slot: Option<LayerCache> =
                        p.gdn_start.and_then(|s| s.get(i).cloned().flatten());
                    let out = gdn.forward(&x, Some(&mut slot), stack.options.delta_rule)?;
                    if let Some(keep) = p.keep.as_deref_mut() {
                        keep.gdn[i] = slot;
                    }
                    out
                }
                Mixer::Attention(attn) => {
                    let inputs = attn.project(&x, &cos, &sin)?;
                    let (key, value) = match p.kv_before.get(i).and_then(|kv| kv.as_ref()) {
                        Some((k0, v0)) => (
                            Tensor::cat(&[k0, &inputs.key], 0)?,
                            Tensor::cat(&[v0, &inputs.value], 0)?,
                        ),
                        None => (inputs.key.clone(), inputs.value.clone()),
                    };
                    let out = attn.attend(&inputs.query, &key, &value, &inputs.gate, p.mask)?;
                    if let Some(keep) = p.keep.as_deref_mut() {
                        keep.kv[i] = Some((key, value));
                    }
                    out
                }
            };
            h = layer.mlp_residual(&h.add(&mixed)?)?;
            if let Some(t) = taps.as_deref_mut() {
                t.record(format!("{tag}.layer.{i}"), &h);
            }
        }
        stack.norm.forward(&h)
    }

    /// The official pass: all suffix tokens [foresight ; actions] from zero GDN state, with the
    /// block-causal mask [S, P + S] (`visible`), returning the normed outputs [S, He].
    pub fn forward_suffix(
        &self,
        suffix: &Tensor,
        prefix: &PrefixKv,
        visible: &Tensor,
        taps: Option<&mut Taps>,
    ) -> Result<Tensor> {
        let positions = prefix.suffix_positions(0, suffix.dim(0)?);
        let pass = Pass {
            kv_before: &prefix.layers,
            gdn_start: None,
            mask: AttentionMask::Visible(visible),
            keep: None,
        };
        self.pass(suffix, &positions, pass, taps, "suffix")
    }

    /// Runs the foresight tokens once (they see the prefix and each other) and keeps what the
    /// action tokens need.
    pub fn foresight(&self, foresight: &Tensor, prefix: &PrefixKv) -> Result<ForesightCache> {
        let n = foresight.dim(0)?;
        let layers = self.stack.layers.len();
        let mut cache = ForesightCache {
            gdn: vec![None; layers],
            kv: vec![None; layers],
            foresight_len: n,
        };
        let positions = prefix.suffix_positions(0, n);
        let pass = Pass {
            kv_before: &prefix.layers,
            gdn_start: None,
            mask: AttentionMask::None,
            keep: Some(&mut cache),
        };
        self.pass(foresight, &positions, pass, None, "foresight")?;
        Ok(cache)
    }

    /// The action tokens of one Euler step after the cached foresight: they see the prefix, the
    /// foresight and each other. Returns their normed outputs [chunk, He].
    pub fn forward_actions(
        &self,
        actions: &Tensor,
        prefix: &PrefixKv,
        cache: &ForesightCache,
        taps: Option<&mut Taps>,
    ) -> Result<Tensor> {
        let positions = prefix.suffix_positions(cache.foresight_len, actions.dim(0)?);
        let pass = Pass {
            kv_before: &cache.kv,
            gdn_start: Some(&cache.gdn),
            mask: AttentionMask::None,
            keep: None,
        };
        self.pass(actions, &positions, pass, taps, "actions")
    }
}

/// The official suffix mask [S, P + S] for `foresight` + `actions` tokens after `prefix_len`
/// prefix tokens: every row sees the whole prefix (no FAST tokens at inference); foresight rows
/// see all foresight; action rows see all foresight and all actions.
pub fn suffix_visibility(
    prefix_len: usize,
    foresight: usize,
    actions: usize,
    device: &crate::Device,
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
