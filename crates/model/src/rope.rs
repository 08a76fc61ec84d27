//! Interleaved multimodal RoPE (qwen35.md §6). Each token has three position ids (T, H, W); each
//! of the rotary_dim/2 frequencies reads one axis: H for j ≡ 1 (mod 3) below 3·s_H, W for
//! j ≡ 2 (mod 3) below 3·s_W, T otherwise. Text tokens have T = H = W, which is plain NeoX RoPE.

use crate::{Device, Error, Result, Tensor};

/// Three rows of position ids (T, H, W), one entry per token.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Positions {
    /// Temporal axis.
    pub t: Vec<i64>,
    /// Height axis.
    pub h: Vec<i64>,
    /// Width axis.
    pub w: Vec<i64>,
}

impl Positions {
    /// Text positions start..start+len on all three axes.
    pub fn text(start: i64, len: usize) -> Self {
        let v: Vec<i64> = (0..len as i64).map(|i| start + i).collect();
        Positions {
            t: v.clone(),
            h: v.clone(),
            w: v,
        }
    }

    /// Number of tokens.
    pub fn len(&self) -> usize {
        self.t.len()
    }

    /// True for no tokens.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }

    /// The largest id over all axes (the next text token goes at max + 1).
    pub fn max(&self) -> Option<i64> {
        self.t.iter().chain(&self.h).chain(&self.w).copied().max()
    }
}

/// How the inverse frequencies are rounded.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum RopeFrequencies {
    /// f32 inverse frequencies, as a model built in float32 has them.
    #[default]
    Exact,
    /// Rounded to bf16, as the official A1.5 construction leaves them after `module.to(bfloat16)`
    /// casts the non-persistent `inv_freq` buffers (official_model.md §10.1).
    Bf16Rounded,
}

/// cos/sin tables for one stack's rotary dims.
#[derive(Clone, Debug)]
pub struct MultimodalRope {
    inv_freq: Vec<f32>,
    rotary_dim: usize,
    /// Axis (0 = T, 1 = H, 2 = W) read by each frequency.
    axis_of_freq: Vec<usize>,
}

impl MultimodalRope {
    /// Frequencies θ^(−2j/rotary_dim) for j < rotary_dim/2, with the interleaved axis map.
    pub fn new(
        theta: f64,
        rotary_dim: usize,
        mrope_section: [usize; 3],
        rounding: RopeFrequencies,
    ) -> Self {
        let half = rotary_dim / 2;
        let inv_freq = (0..half)
            .map(|j| {
                // transformers computes this in f32: 1 / θ^(2j/d).
                let exponent = (2 * j) as f32 / rotary_dim as f32;
                let f = 1.0 / (theta as f32).powf(exponent);
                match rounding {
                    RopeFrequencies::Exact => f,
                    RopeFrequencies::Bf16Rounded => half::bf16::from_f32(f).to_f32(),
                }
            })
            .collect();
        let axis_of_freq = (0..half)
            .map(|j| {
                if j % 3 == 1 && j < 3 * mrope_section[1] {
                    1
                } else if j % 3 == 2 && j < 3 * mrope_section[2] {
                    2
                } else {
                    0
                }
            })
            .collect();
        MultimodalRope {
            inv_freq,
            rotary_dim,
            axis_of_freq,
        }
    }

    /// Rotated dims per head.
    pub fn rotary_dim(&self) -> usize {
        self.rotary_dim
    }

    /// The inverse frequencies.
    pub fn inv_freq(&self) -> &[f32] {
        &self.inv_freq
    }

    /// (cos, sin), each [tokens, rotary_dim] with the two halves equal, for these positions.
    pub fn cos_sin(&self, positions: &Positions, device: &Device) -> Result<(Tensor, Tensor)> {
        let n = positions.len();
        if positions.h.len() != n || positions.w.len() != n {
            return Err(Error::Shape(format!(
                "position rows have different lengths: T {}, H {}, W {}",
                n,
                positions.h.len(),
                positions.w.len()
            )));
        }
        let half = self.rotary_dim / 2;
        let mut cos = vec![0.0f32; n * self.rotary_dim];
        let mut sin = vec![0.0f32; n * self.rotary_dim];
        for i in 0..n {
            let axes = [positions.t[i], positions.h[i], positions.w[i]];
            for j in 0..half {
                // Angle in f32 as torch forms it (position × inv_freq), cos/sin evaluated exactly.
                let angle = (axes[self.axis_of_freq[j]] as f32 * self.inv_freq[j]) as f64;
                let (s, c) = angle.sin_cos();
                let row = i * self.rotary_dim;
                cos[row + j] = c as f32;
                cos[row + j + half] = c as f32;
                sin[row + j] = s as f32;
                sin[row + j + half] = s as f32;
            }
        }
        Ok((
            Tensor::from_f32(cos, [n, self.rotary_dim], device)?,
            Tensor::from_f32(sin, [n, self.rotary_dim], device)?,
        ))
    }
}
