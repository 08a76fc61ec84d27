//! An embodiment: how one robot's observations map onto the model and back, in one declarative
//! TOML file (cameras → view slots, state/action feature order and their slots in the 32-wide
//! model vectors, stats key, control mode, delta mask, grippers, normalization).
//!
//! ```toml
//! name = "aloha"
//! robot = "aloha"                 # key into stats.json
//! control_mode = "joint"          # the <mode> text in the prompt
//! normalization = "mean_std"      # mean_std | min_max | q01_q99
//! cameras = ["cam_high", "cam_left_wrist", "cam_right_wrist"]
//! [state]
//! features = ["observation.state"]
//! reorder = [0, 1, 2, 3, 4, 5, 7, 8, 9, 10, 11, 12, 13, 15]
//! [action]
//! features = ["action"]
//! reorder = [0, 1, 2, 3, 4, 5, 7, 8, 9, 10, 11, 12, 13, 15]
//! delta = [true, true, true, true, true, true, false, true, true, true, true, true, true, false]
//! gripper = [6, 13]
//! clip_to_stats = false
//! ```
//!
//! `internvla embodiment init --bundle DIR [--robot KEY]` prints a commented starting file built
//! from the bundle's `stats.json` ([`Embodiment::starting_toml`]); only the cameras must be
//! filled in before it is accepted.

use crate::error::{Result, RuntimeError};
use crate::normalize::NormalizationMode;
use std::path::Path;

mod starting;

pub use internvla_model::policy::{ControlMode, MAX_VIEWS};

/// The state side.
#[derive(Clone, Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StateSpec {
    /// stats.json feature keys, concatenated in this order.
    pub features: Vec<String>,
    /// Model slot of each raw dim (identity when absent).
    #[serde(default)]
    pub reorder: Option<Vec<usize>>,
    /// Raw width; derived from `reorder` or the stats when absent.
    #[serde(default)]
    pub dim: Option<usize>,
}

/// The action side.
#[derive(Clone, Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActionSpec {
    /// stats.json feature keys, concatenated in this order.
    pub features: Vec<String>,
    /// Model slot of each raw dim (identity when absent).
    #[serde(default)]
    pub reorder: Option<Vec<usize>>,
    /// Raw width; derived from `reorder`, `delta` or the stats when absent.
    #[serde(default)]
    pub dim: Option<usize>,
    /// Per raw dim: predicted as a delta from the state at chunk start (absolute when absent).
    #[serde(default)]
    pub delta: Option<Vec<bool>>,
    /// Raw dims that are grippers: always absolute, clipped to [0, 1].
    #[serde(default)]
    pub gripper: Vec<usize>,
    /// Clip unnormalized actions to the stats' [min, max].
    #[serde(default)]
    pub clip_to_stats: bool,
}

/// One embodiment.
#[derive(Clone, Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Embodiment {
    /// A name for logs.
    pub name: String,
    /// The stats.json robot key.
    pub robot: String,
    /// The prompt's control mode.
    #[serde(default)]
    pub control_mode: ControlMode,
    /// Normalization of state and actions.
    #[serde(default)]
    pub normalization: NormalizationMode,
    /// Camera names in slot order (≤ 3).
    pub cameras: Vec<String>,
    /// State mapping.
    pub state: StateSpec,
    /// Action mapping.
    pub action: ActionSpec,
    /// Where an MCAP episode holds the cameras, state, actions and instruction
    /// ([`crate::episode::map`]).
    #[serde(default)]
    pub mcap: Option<crate::episode::McapMap>,
    /// Safety gates between the model and the robot ([`crate::safety`]).
    #[serde(default)]
    pub safety: Option<crate::safety::SafetyConfig>,
}

impl Embodiment {
    /// Reads and checks an embodiment TOML file.
    pub fn from_path(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| RuntimeError::io(path, e))?;
        let mut e = Self::from_toml(&text, &path.display().to_string())?;
        // A relative URDF path is the embodiment file's neighbour, wherever it is run from.
        if let Some(urdf) = e.safety.as_mut().and_then(|s| s.urdf.as_mut()) {
            if urdf.is_relative() {
                *urdf = path.parent().unwrap_or(Path::new(".")).join(&*urdf);
            }
        }
        Ok(e)
    }

    /// Parses and checks TOML text; `origin` names it in errors.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self> {
        let e: Embodiment = toml::from_str(text).map_err(|e| RuntimeError::Embodiment {
            origin: origin.into(),
            msg: e.to_string(),
        })?;
        e.check(origin)?;
        Ok(e)
    }

    fn check(&self, origin: &str) -> Result<()> {
        let bad = |msg: String| {
            Err(RuntimeError::Embodiment {
                origin: origin.into(),
                msg,
            })
        };
        if self.cameras.is_empty() {
            return bad("cameras is empty: at least one view is needed".into());
        }
        if let Some(map) = &self.mcap {
            map.check(&self.cameras).or_else(bad)?;
        }
        if self.cameras.len() > MAX_VIEWS {
            return bad(format!(
                "{} cameras given ({}), the model has {MAX_VIEWS} view slots",
                self.cameras.len(),
                self.cameras.join(", ")
            ));
        }
        for (side, reorder) in [
            ("state", &self.state.reorder),
            ("action", &self.action.reorder),
        ] {
            if let Some(r) = reorder {
                let mut seen = [false; 32];
                for &slot in r {
                    if slot >= 32 {
                        return bad(format!(
                            "{side}.reorder slot {slot} is outside the 32 model slots"
                        ));
                    }
                    if std::mem::replace(&mut seen[slot], true) {
                        return bad(format!("{side}.reorder uses slot {slot} twice"));
                    }
                }
            }
        }
        if let (Some(d), Some(r)) = (&self.action.delta, &self.action.reorder) {
            if d.len() != r.len() {
                return bad(format!(
                    "action.delta has {} entries but action.reorder has {}",
                    d.len(),
                    r.len()
                ));
            }
        }
        Ok(())
    }

    /// Raw state width, given the stats' width when nothing else says it.
    pub fn state_dim(&self, stats_dim: usize) -> usize {
        self.state
            .dim
            .or(self.state.reorder.as_ref().map(Vec::len))
            .unwrap_or(stats_dim)
    }

    /// Raw action width.
    pub fn action_dim(&self, stats_dim: usize) -> usize {
        self.action
            .dim
            .or(self.action.reorder.as_ref().map(Vec::len))
            .or(self.action.delta.as_ref().map(Vec::len))
            .unwrap_or(stats_dim)
    }

    /// The view slot of a camera name, or an error listing the known names.
    pub fn slot_of(&self, camera: &str) -> Result<usize> {
        self.cameras
            .iter()
            .position(|c| c == camera)
            .ok_or_else(|| {
                RuntimeError::Observation(format!(
                    "unknown camera \"{camera}\"; this embodiment ({}) has: {}",
                    self.name,
                    self.cameras.join(", ")
                ))
            })
    }
}

/// Gathers raw values back out of model slots.
pub fn from_slots(slots: &[f32], reorder: Option<&[usize]>, dim: usize) -> Vec<f32> {
    (0..dim)
        .map(|i| {
            slots
                .get(reorder.map_or(i, |r| r[i]))
                .copied()
                .unwrap_or(0.0)
        })
        .collect()
}
