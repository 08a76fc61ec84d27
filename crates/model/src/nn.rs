//! Building blocks shared by every stack: `Linear`, zero-centered and plain `RmsNorm`,
//! `LayerNorm`. Each loads from a [`WeightHandle`] positioned at its module, so the names are the
//! checkpoint's.

use crate::weights::{WeightDTypePolicy, WeightHandle};
use crate::{Result, Tensor};

/// y = x Wᵀ (+ b), W stored [out, in] as torch does.
#[derive(Clone, Debug)]
pub struct Linear {
    /// [out, in].
    pub weight: Tensor,
    /// [out], when the layer has one.
    pub bias: Option<Tensor>,
}

impl Linear {
    /// Loads `weight` (and `bias` when `with_bias`) under `w`. The weight goes through its
    /// backend's linear-weight hook once here (on the CPU: repacked where the packed GEMM beats
    /// faer for this shape, and its row-major copy dropped).
    pub fn load(
        w: &WeightHandle<'_>,
        out_features: usize,
        in_features: usize,
        with_bias: bool,
    ) -> Result<Self> {
        let weight = w.get("weight", &[out_features, in_features])?;
        let weight = match w.dtype_policy() {
            WeightDTypePolicy::Bf16Fast => weight.prepare_linear_weight_bf16()?,
            _ => weight.prepare_linear_weight()?,
        };
        let bias = if with_bias {
            Some(w.get_f32("bias", &[out_features])?)
        } else {
            None
        };
        Ok(Linear { weight, bias })
    }

    /// Applies the layer to x [..., in].
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        x.linear(&self.weight, self.bias.as_ref())
    }
}

/// RMSNorm over the last dim: x·rsqrt(mean(x²)+eps)·w.
#[derive(Clone, Debug)]
pub struct RmsNorm {
    /// The effective multiplier (for a zero-centered norm, already 1 + stored weight).
    pub weight: Tensor,
    /// Epsilon.
    pub eps: f32,
}

impl RmsNorm {
    /// Qwen3.5's zero-centered RMSNorm, whose stored weight w multiplies as (1 + w). This is the
    /// one place the +1 happens: at load, so the kernel is a plain RMSNorm.
    pub fn zero_centered(w: &WeightHandle<'_>, dim: usize, eps: f32) -> Result<Self> {
        let weight = w.get_f32("weight", &[dim])?.affine(1.0, 1.0)?;
        Ok(RmsNorm { weight, eps })
    }

    /// An RMSNorm whose stored weight multiplies as is.
    pub fn plain(w: &WeightHandle<'_>, dim: usize, eps: f32) -> Result<Self> {
        Ok(RmsNorm {
            weight: w.get_f32("weight", &[dim])?,
            eps,
        })
    }

    /// Normalises x [..., dim].
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        x.rms_norm(&self.weight, self.eps)
    }
}

/// LayerNorm with weight and bias over the last dim.
#[derive(Clone, Debug)]
pub struct LayerNorm {
    /// [dim].
    pub weight: Tensor,
    /// [dim].
    pub bias: Tensor,
    /// Epsilon.
    pub eps: f32,
}

impl LayerNorm {
    /// Loads `weight` and `bias` under `w`.
    pub fn load(w: &WeightHandle<'_>, dim: usize, eps: f32) -> Result<Self> {
        Ok(LayerNorm {
            weight: w.get_f32("weight", &[dim])?,
            bias: w.get_f32("bias", &[dim])?,
            eps,
        })
    }

    /// Normalises x [..., dim].
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        x.layer_norm(&self.weight, &self.bias, self.eps)
    }
}
