//! The numeric map between a robot and the model (official_model.md §5): raw state →
//! normalized, padded state (for the prompt bins, in the raw order); model actions [chunk, 32]
//! (normalized, reordered) → raw actions [chunk, D]: un-reorder, unnormalize, optional clip to
//! the stats range, delta dims re-absolutized with the state at chunk start (grippers stay
//! absolute), grippers clipped to [0, 1].

use crate::embodiment::{from_slots, Embodiment};
use crate::error::{Result, RuntimeError};
use crate::normalize::Normalizer;
use crate::stats::Stats;

/// State and action maps of one embodiment with its statistics.
#[derive(Clone, Debug)]
pub struct StateActionMap {
    /// The embodiment.
    pub embodiment: Embodiment,
    state_norm: Normalizer,
    action_norm: Normalizer,
    /// Raw state width.
    pub state_dim: usize,
    /// Raw action width.
    pub action_dim: usize,
    /// Model state width (32).
    pub model_state_dim: usize,
    /// Model action width (32).
    pub model_action_dim: usize,
    delta: Vec<bool>,
}

impl StateActionMap {
    /// Resolves the embodiment against the statistics and the model widths.
    pub fn new(
        embodiment: Embodiment,
        stats: &Stats,
        model_state_dim: usize,
        model_action_dim: usize,
    ) -> Result<Self> {
        let e = &embodiment;
        let s_stats = stats.concat(&e.robot, &e.state.features)?;
        let a_stats = stats.concat(&e.robot, &e.action.features)?;
        let width = |f: &crate::stats::FeatureStats| {
            f.mean
                .as_ref()
                .or(f.min.as_ref())
                .or(f.q01.as_ref())
                .map_or(0, Vec::len)
        };
        let state_dim = e.state_dim(width(&s_stats));
        let action_dim = e.action_dim(width(&a_stats));
        let bad = |msg: String| RuntimeError::Embodiment {
            origin: e.name.clone(),
            msg,
        };
        if state_dim > model_state_dim || action_dim > model_action_dim {
            return Err(bad(format!("state dim {state_dim} / action dim {action_dim} exceed the model's {model_state_dim} / {model_action_dim}")));
        }
        let state_norm = Normalizer::new(
            e.normalization,
            &s_stats,
            state_dim,
            &format!("{}/{}", e.robot, e.state.features.join("+")),
        )?;
        let action_norm = Normalizer::new(
            e.normalization,
            &a_stats,
            action_dim,
            &format!("{}/{}", e.robot, e.action.features.join("+")),
        )?;
        let mut delta = e
            .action
            .delta
            .clone()
            .unwrap_or_else(|| vec![false; action_dim]);
        if delta.len() != action_dim {
            return Err(bad(format!(
                "action.delta has {} entries for {action_dim} action dims",
                delta.len()
            )));
        }
        for &g in &e.action.gripper {
            if g >= action_dim {
                return Err(bad(format!(
                    "gripper dim {g} is outside the {action_dim} action dims"
                )));
            }
            delta[g] = false;
        }
        if delta.iter().any(|&d| d) && state_dim != action_dim {
            return Err(bad(format!("delta actions need the state and action dims to match, got {state_dim} and {action_dim}")));
        }
        Ok(StateActionMap {
            embodiment,
            state_norm,
            action_norm,
            state_dim,
            action_dim,
            model_state_dim,
            model_action_dim,
            delta,
        })
    }

    /// Checks a raw state: width and finiteness.
    pub fn check_state(&self, state: &[f32]) -> Result<()> {
        if state.len() != self.state_dim {
            return Err(RuntimeError::Observation(format!(
                "state has {} values, embodiment {} expects {} ({})",
                state.len(),
                self.embodiment.name,
                self.state_dim,
                self.embodiment.state.features.join(" + ")
            )));
        }
        if let Some((i, v)) = state.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(RuntimeError::Observation(format!(
                "state[{i}] is {v}: NaN or infinite values are refused"
            )));
        }
        Ok(())
    }

    /// Normalized state padded to the model width, in the raw order (what the prompt bins see).
    pub fn prompt_state(&self, state: &[f32]) -> Result<Vec<f32>> {
        self.check_state(state)?;
        let mut s = self.state_norm.normalize(state);
        s.resize(self.model_state_dim, 0.0);
        Ok(s)
    }

    /// Raw actions [chunk × action_dim] from model actions [chunk × model_action_dim].
    pub fn actions_out(&self, model_actions: &[f32], state: &[f32]) -> Result<Vec<f32>> {
        Ok(self.actions_out_counted(model_actions, state)?.0)
    }

    /// [`StateActionMap::actions_out`] and how many values the stats range or the gripper range
    /// clipped.
    pub fn actions_out_counted(
        &self,
        model_actions: &[f32],
        state: &[f32],
    ) -> Result<(Vec<f32>, usize)> {
        self.check_state(state)?;
        let mut clipped = 0;
        let mut clamp = |v: &mut f32, lo: f32, hi: f32| {
            let c = v.clamp(lo, hi);
            if c != *v {
                clipped += 1;
            }
            *v = c;
        };
        let w = self.model_action_dim;
        let reorder = self.embodiment.action.reorder.as_deref();
        let mut out = Vec::with_capacity(model_actions.len() / w * self.action_dim);
        for row in model_actions.chunks(w) {
            let mut a = self
                .action_norm
                .unnormalize(&from_slots(row, reorder, self.action_dim));
            if self.embodiment.action.clip_to_stats {
                if let Some((lo, hi)) = &self.action_norm.range {
                    for (i, v) in a.iter_mut().enumerate() {
                        clamp(v, lo[i] as f32, hi[i] as f32);
                    }
                }
            }
            for (i, v) in a.iter_mut().enumerate() {
                if self.delta[i] {
                    *v += state[i];
                }
            }
            for &g in &self.embodiment.action.gripper {
                clamp(&mut a[g], 0.0, 1.0);
            }
            out.extend(a);
        }
        Ok((out, clipped))
    }
}
