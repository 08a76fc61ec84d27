//! The action heads around the expert (official_model.md §2.2 heads, §4 suffix embedding):
//!
//! - foresight tokens: `learnable_tokens_in_proj(learnable_tokens)`, [50, He], constant per policy
//! - time embedding: te(t) = [sin(2πt/p) ‖ cos(2πt/p)], p = min·(max/min)^frac over He/2
//!   frequencies, computed in f64 and cast (pi0's `create_sinusoidal_pos_embedding`)
//! - action tokens: `time_mlp_out(silu(time_mlp_in([action_in_proj(x_t) ‖ te(t)])))`, [50, He]
//! - velocity: `action_out_proj(h)` on the expert's last 50 normed outputs, [50, 32]

use super::config::A15Config;
use crate::nn::Linear;
use crate::weights::WeightHandle;
use crate::{Device, Result, Tensor};

/// The heads under `model.` in the checkpoint.
#[derive(Clone, Debug)]
pub(crate) struct ActionHeads {
    action_in_proj: Linear,
    action_out_proj: Linear,
    action_time_mlp_in: Linear,
    action_time_mlp_out: Linear,
    /// `learnable_tokens_in_proj(learnable_tokens)`: the foresight tokens, computed once at load.
    foresight_tokens: Tensor,
    expert_hidden: usize,
    min_period: f64,
    max_period: f64,
}

impl ActionHeads {
    /// Loads under `w` (= `model`).
    pub fn load(w: &WeightHandle<'_>, cfg: &A15Config) -> Result<Self> {
        let he = cfg.action_expert_hidden_size;
        let a = cfg.max_action_dim;
        let learnable = w.get_f32("learnable_tokens", &[cfg.num_learnable_tokens, he])?;
        let in_proj = Linear::load(&w.pp("learnable_tokens_in_proj"), he, he, true)?;
        Ok(ActionHeads {
            action_in_proj: Linear::load(&w.pp("action_in_proj"), he, a, true)?,
            action_out_proj: Linear::load(&w.pp("action_out_proj"), a, he, true)?,
            action_time_mlp_in: Linear::load(&w.pp("action_time_mlp_in"), he, 2 * he, true)?,
            action_time_mlp_out: Linear::load(&w.pp("action_time_mlp_out"), he, he, true)?,
            foresight_tokens: in_proj.forward(&learnable)?,
            expert_hidden: he,
            min_period: cfg.min_period,
            max_period: cfg.max_period,
        })
    }

    /// `learnable_tokens_in_proj(learnable_tokens)` [50, He]: the foresight tokens.
    pub fn foresight_tokens(&self) -> &Tensor {
        &self.foresight_tokens
    }

    /// te(t) [He]: sin block then cos block, in f64, cast to f32.
    pub fn time_embedding(&self, t: f32, device: &Device) -> Result<Tensor> {
        let half = self.expert_hidden / 2;
        let t = t as f64;
        let mut te = vec![0.0f32; 2 * half];
        for i in 0..half {
            let frac = if half > 1 {
                i as f64 / (half - 1) as f64
            } else {
                0.0
            };
            let period = self.min_period * (self.max_period / self.min_period).powf(frac);
            let arg = t * (1.0 / period * 2.0 * std::f64::consts::PI);
            te[i] = arg.sin() as f32;
            te[half + i] = arg.cos() as f32;
        }
        Tensor::from_f32(te, [2 * half], device)
    }

    /// The action tokens [chunk, He] for noisy actions x_t [chunk, 32] at time t.
    pub fn action_tokens(&self, x_t: &Tensor, time_embedding: &Tensor) -> Result<Tensor> {
        let chunk = x_t.dim(0)?;
        let actions = self.action_in_proj.forward(x_t)?;
        let te =
            Tensor::cat(&vec![time_embedding; chunk], 0)?.reshape([chunk, self.expert_hidden])?;
        let joint = Tensor::cat(&[&actions, &te], 1)?;
        let hidden = self.action_time_mlp_in.forward(&joint)?.silu()?;
        self.action_time_mlp_out.forward(&hidden)
    }

    /// v [chunk, 32] from the expert's normed outputs of the action tokens.
    pub fn velocity(&self, expert_out: &Tensor) -> Result<Tensor> {
        self.action_out_proj.forward(expert_out)
    }
}
