//! Gated DeltaNet token mixer (`layers.N.linear_attn`, qwen35.md §3), the Qwen3.5 layout with
//! separate `in_proj_qkv / z / b / a`:
//!
//! 1. [q | k | v] = in_proj_qkv(x) → causal depthwise conv (kernel K, no bias) → SiLU
//! 2. q, k ← l2norm per head (eps 1e-6 on the sum); q ← q / √Dk
//! 3. β = sigmoid(in_proj_b(x)); g = −exp(A_log) · softplus(in_proj_a(x) + dt_bias)
//! 4. o = gated delta rule (value head h reads key head h / (Hv/Hk)), state Dk × Dv in f32
//! 5. out_proj(rms_norm(o) · w · silu(in_proj_z(x)))  — plain w, not 1 + w

use super::cache::LayerCache;
use crate::config::TextModelConfig;
use crate::nn::Linear;
use crate::weights::WeightHandle;
use crate::{DeltaRuleMode, Result, Tensor};

/// `linear_attn` of one layer.
#[derive(Clone, Debug)]
pub struct GatedDeltaNet {
    in_proj_qkv: Linear,
    in_proj_z: Linear,
    in_proj_b: Linear,
    in_proj_a: Linear,
    /// [conv_dim, K] (the checkpoint's [conv_dim, 1, K] squeezed).
    conv_weight: Tensor,
    /// −exp(A_log) [Hv], precomputed at load.
    neg_decay_rate: Tensor,
    dt_bias: Tensor,
    norm_weight: Tensor,
    out_proj: Linear,
    k_heads: usize,
    v_heads: usize,
    k_dim: usize,
    v_dim: usize,
    eps: f32,
}

impl GatedDeltaNet {
    /// Loads under `w` (= `layers.N.linear_attn`).
    pub fn load(w: &WeightHandle<'_>, cfg: &TextModelConfig) -> Result<Self> {
        let (hk, hv, dk, dv) = (
            cfg.linear_num_key_heads,
            cfg.linear_num_value_heads,
            cfg.linear_key_head_dim,
            cfg.linear_value_head_dim,
        );
        let (key_dim, value_dim) = (hk * dk, hv * dv);
        let conv_dim = 2 * key_dim + value_dim;
        let h = cfg.hidden_size;
        let kernel = cfg.conv_kernel;
        let conv_weight = w
            .pp("conv1d")
            .get_f32("weight", &[conv_dim, 1, kernel])?
            .reshape([conv_dim, kernel])?;
        let neg_decay_rate = w.get_f32("A_log", &[hv])?.exp()?.neg()?;
        Ok(GatedDeltaNet {
            in_proj_qkv: Linear::load(&w.pp("in_proj_qkv"), conv_dim, h, false)?,
            in_proj_z: Linear::load(&w.pp("in_proj_z"), value_dim, h, false)?,
            in_proj_b: Linear::load(&w.pp("in_proj_b"), hv, h, false)?,
            in_proj_a: Linear::load(&w.pp("in_proj_a"), hv, h, false)?,
            conv_weight,
            neg_decay_rate,
            dt_bias: w.get_f32("dt_bias", &[hv])?,
            norm_weight: w.pp("norm").get_f32("weight", &[dv])?,
            out_proj: Linear::load(&w.pp("out_proj"), h, value_dim, false)?,
            k_heads: hk,
            v_heads: hv,
            k_dim: dk,
            v_dim: dv,
            eps: cfg.rms_norm_eps,
        })
    }

    /// x [L, hidden] (already input-normed) → [L, hidden]. With a cache the conv and recurrent
    /// states continue from it and are replaced by the new ones. Single tokens always use the
    /// recurrence; longer inputs use `mode`.
    pub fn forward(
        &self,
        x: &Tensor,
        cache: Option<&mut Option<LayerCache>>,
        mode: DeltaRuleMode,
    ) -> Result<Tensor> {
        let len = x.dim(0)?;
        let (key_dim, value_dim) = (self.k_heads * self.k_dim, self.v_heads * self.v_dim);
        let previous = match cache.as_deref() {
            Some(Some(LayerCache::Linear {
                conv_state,
                recurrent_state,
            })) => Some((conv_state.clone(), recurrent_state.clone())),
            _ => None,
        };
        // 1. Projections; the short conv runs over [q | k | v] only.
        let mixed = self.in_proj_qkv.forward(x)?;
        let z = self.in_proj_z.forward(x)?;
        let b = self.in_proj_b.forward(x)?;
        let a = self.in_proj_a.forward(x)?;
        let (conv, conv_state) =
            mixed.causal_conv1d_silu(&self.conv_weight, previous.as_ref().map(|p| &p.0))?;
        // 2. Split heads; L2-normalise q and k, scale q.
        let q = conv
            .narrow(1, 0, key_dim)?
            .reshape([len, self.k_heads, self.k_dim])?
            .l2_norm(1e-6)?;
        let q = q.affine(1.0 / (self.k_dim as f32).sqrt(), 0.0)?;
        let k = conv
            .narrow(1, key_dim, key_dim)?
            .reshape([len, self.k_heads, self.k_dim])?
            .l2_norm(1e-6)?;
        let v = conv
            .narrow(1, 2 * key_dim, value_dim)?
            .reshape([len, self.v_heads, self.v_dim])?;
        // 3. Write strength and log-decay per value head.
        let beta = b.sigmoid()?;
        let g = a
            .add(&self.dt_bias)?
            .softplus()?
            .mul(&self.neg_decay_rate)?;
        // 4. The delta rule.
        let mode = if len == 1 {
            DeltaRuleMode::Recurrent
        } else {
            mode
        };
        let (o, state) =
            Tensor::gated_delta_rule(&q, &k, &v, &g, &beta, previous.as_ref().map(|p| &p.1), mode)?;
        if let Some(slot) = cache {
            *slot = Some(LayerCache::Linear {
                conv_state,
                recurrent_state: state,
            });
        }
        // 5. Gated RMSNorm per value head, then out_proj.
        let rows = len * self.v_heads;
        let o = o.reshape([rows, self.v_dim])?.gated_rms_norm(
            &z.reshape([rows, self.v_dim])?,
            &self.norm_weight,
            self.eps,
        )?;
        self.out_proj.forward(&o.reshape([len, value_dim])?)
    }
}
