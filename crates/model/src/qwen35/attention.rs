//! Gated full attention (`layers.N.self_attn`, qwen35.md §4):
//!
//! 1. q_proj(x) per head = [query (hd) | gate (hd)] (interleaved per head, not two flat halves)
//! 2. q = q_norm(query), k = k_norm(k_proj(x)) (zero-centered RMSNorms), v = v_proj(x)
//! 3. partial RoPE on the first rotary_dim dims of q and k
//! 4. GQA softmax(q kᵀ / √hd) v over [cache ; new], masked by the [`AttentionScope`] (causal for
//!    the language model)
//! 5. o_proj(out ⊙ sigmoid(gate))
//!
//! The projections and the output are separate methods so the MoT expert can attend over the
//! VLM's cached K/V with its own mask.

use super::cache::HybridCache;
use crate::config::TextModelConfig;
use crate::nn::{Linear, RmsNorm};
use crate::weights::WeightHandle;
use crate::{AttentionMask, Result, Tensor};

/// Which keys the new tokens' queries see in the full-attention layers: the cached ones (a
/// prefix, if any) and some of the new ones.
#[derive(Clone, Copy, Debug, Default)]
pub enum AttentionScope<'a> {
    /// The language model: every cached key, and the new keys up to the query's own.
    #[default]
    Causal,
    /// Every cached and every new key (the expert's foresight or action block, which sees the
    /// prefix and itself bidirectionally).
    Full,
    /// An explicit visibility [new, cached + new], 1 visible, 0 hidden (the official block-causal
    /// suffix mask, where foresight rows do not see action rows).
    Explicit(&'a Tensor),
}

impl<'a> AttentionScope<'a> {
    /// The attention mask for `queries` new tokens over `keys` keys (cached + new).
    pub(crate) fn mask(self, queries: usize, keys: usize) -> AttentionMask<'a> {
        match self {
            AttentionScope::Causal => AttentionMask::Causal {
                offset: keys - queries,
            },
            AttentionScope::Full => AttentionMask::None,
            AttentionScope::Explicit(visible) => AttentionMask::Visible(visible),
        }
    }
}

/// `self_attn` of one layer.
#[derive(Clone, Debug)]
pub struct GatedAttention {
    q_proj: Linear,
    k_proj: Linear,
    v_proj: Linear,
    o_proj: Linear,
    q_norm: RmsNorm,
    k_norm: RmsNorm,
    heads: usize,
    kv_heads: usize,
    head_dim: usize,
    rotary_dim: usize,
}

/// Queries, keys, values (normed and rotated) and the output gate of one call.
pub struct AttentionInputs {
    /// [L, heads, head_dim].
    pub query: Tensor,
    /// [L, kv_heads, head_dim].
    pub key: Tensor,
    /// [L, kv_heads, head_dim].
    pub value: Tensor,
    /// [L, heads · head_dim], before the sigmoid.
    pub gate: Tensor,
}

impl GatedAttention {
    /// Loads under `w` (= `layers.N.self_attn`).
    pub fn load(w: &WeightHandle<'_>, cfg: &TextModelConfig) -> Result<Self> {
        let (h, heads, kv, hd) = (
            cfg.hidden_size,
            cfg.num_attention_heads,
            cfg.num_key_value_heads,
            cfg.head_dim,
        );
        let bias = cfg.attention_bias;
        Ok(GatedAttention {
            q_proj: Linear::load(&w.pp("q_proj"), 2 * heads * hd, h, bias)?,
            k_proj: Linear::load(&w.pp("k_proj"), kv * hd, h, bias)?,
            v_proj: Linear::load(&w.pp("v_proj"), kv * hd, h, bias)?,
            o_proj: Linear::load(&w.pp("o_proj"), h, heads * hd, bias)?,
            q_norm: RmsNorm::zero_centered(&w.pp("q_norm"), hd, cfg.rms_norm_eps)?,
            k_norm: RmsNorm::zero_centered(&w.pp("k_norm"), hd, cfg.rms_norm_eps)?,
            heads,
            kv_heads: kv,
            head_dim: hd,
            rotary_dim: cfg.rotary_dim,
        })
    }

    /// Steps 1–3: projections, q/k norms, RoPE with the tables of these tokens.
    pub fn project(&self, x: &Tensor, cos: &Tensor, sin: &Tensor) -> Result<AttentionInputs> {
        let len = x.dim(0)?;
        let hd = self.head_dim;
        let qg = self.q_proj.forward(x)?.reshape([len, self.heads, 2 * hd])?;
        let query = qg.narrow(2, 0, hd)?;
        let gate = qg.narrow(2, hd, hd)?.reshape([len, self.heads * hd])?;
        let query = self
            .q_norm
            .forward(&query)?
            .rope(cos, sin, self.rotary_dim)?;
        let key = self.k_proj.forward(x)?.reshape([len, self.kv_heads, hd])?;
        let key = self.k_norm.forward(&key)?.rope(cos, sin, self.rotary_dim)?;
        let value = self.v_proj.forward(x)?.reshape([len, self.kv_heads, hd])?;
        Ok(AttentionInputs {
            query,
            key,
            value,
            gate,
        })
    }

    /// Steps 4–5 over the given keys/values: attention, sigmoid gate, o_proj.
    pub fn attend(
        &self,
        query: &Tensor,
        key: &Tensor,
        value: &Tensor,
        gate: &Tensor,
        mask: AttentionMask<'_>,
    ) -> Result<Tensor> {
        let len = query.dim(0)?;
        let scale = 1.0 / (self.head_dim as f32).sqrt();
        let out = Tensor::attention(query, key, value, mask, scale)?
            .reshape([len, self.heads * self.head_dim])?;
        self.o_proj.forward(&out.mul(&gate.sigmoid()?)?)
    }

    /// Self-attention of x [L, hidden] after the cached tokens of `layer` (if any), the new
    /// tokens' K/V appended to the cache; `scope` says which keys each query sees.
    pub fn forward(
        &self,
        x: &Tensor,
        cos: &Tensor,
        sin: &Tensor,
        cache: Option<(&mut HybridCache, usize)>,
        scope: AttentionScope<'_>,
    ) -> Result<Tensor> {
        let AttentionInputs {
            query,
            key,
            value,
            gate,
        } = self.project(x, cos, sin)?;
        let len = query.dim(0)?;
        let (key, value) = match cache {
            Some((c, layer)) => c.append_kv(layer, key, value)?,
            None => (key, value),
        };
        let mask = scope.mask(len, key.dim(0)?);
        self.attend(&query, &key, &value, &gate, mask)
    }
}
