//! Safety gates between the model and the robot, configured in the embodiment's `[safety]`
//! table and applied inside [`Policy::infer_with`](crate::Policy::infer_with), the one inference
//! path of `act`, `infer`, `serve` and Python, so nothing reaches a robot around them.
//!
//! ```toml
//! [safety]
//! urdf = "panda.urdf"            # relative to the embodiment file (`serve --urdf` overrides)
//! joints = ["panda_joint1", "panda_joint2", "panda_joint3", "panda_joint4",
//!           "panda_joint5", "panda_joint6", "panda_joint7", ""]   # URDF joint per action dim
//! end_effector = "panda_hand"    # link whose position is reported and checked (joint mode: FK)
//! control_hz = 15.0              # dt between actions, for velocity limits
//! joint_position = "clip"        # URDF lower/upper                 clip | reject | off
//! joint_velocity = "clip"        # URDF velocity × dt per step      clip | reject | off
//! max_step = { max = 0.2, gate = "reject" }   # |a[t] − a[t−1]| per dim (a[−1] = state)
//! max_age_ms = 250               # observation staleness (status stale, no actions)
//! workspace = { min = [0.2, -0.6, 0.0], max = [0.9, 0.6, 1.0], gate = "reject" }
//! ```
//!
//! Gates run in this order on the post-processed chunk: non-finite values (always reject),
//! joint position, joint velocity, maximum step, workspace box. Each violation (one value or
//! one action row outside a bound) is counted per gate. A clipping gate moves the value onto the
//! bound and makes the status `clipped`; a rejecting gate makes it `rejected` and the chunk then
//! carries no actions. In end-effector control mode the workspace box applies to the action's
//! first three dims (x, y, z); in joint mode to the FK of the chain to `end_effector`.

mod config;
mod kinematics;
mod report;
mod urdf;

pub use config::{GateMode, SafetyConfig, StepGate, StepLimit, WorkspaceGate};
pub use kinematics::{joint_transform, Chain};
pub use report::{ChunkStatus, GateReport, Violations};
pub use urdf::{JointInfo, RobotDescription};

use crate::error::{Result, RuntimeError};
use internvla_model::policy::ControlMode;
use std::path::Path;

/// Counts one violation and notes what the gate's mode makes of it.
fn count(mode: GateMode, n: &mut u32, clipped: &mut bool, rejected: &mut bool) {
    *n += 1;
    match mode {
        GateMode::Clip => *clipped = true,
        GateMode::Reject => *rejected = true,
        GateMode::Off => {}
    }
}

/// A limit on one action dim.
#[derive(Clone, Debug)]
struct DimLimits {
    position: Option<(f64, f64)>,
    velocity: Option<f64>,
    step: Option<f64>,
}

/// The resolved gates of one embodiment.
#[derive(Clone, Debug)]
pub struct SafetyGates {
    dims: Vec<DimLimits>,
    position: GateMode,
    velocity: GateMode,
    step: GateMode,
    dt: Option<f64>,
    max_age_ns: Option<u64>,
    workspace: Option<WorkspaceGate>,
    chain: Option<Chain>,
    end_effector_mode: bool,
}

impl SafetyGates {
    /// Resolves the `[safety]` table: reads the URDF (`urdf` overrides the table's), maps each
    /// action dim to its joint's limits, builds the FK chain. `origin` names the embodiment in
    /// errors; `control_hz` is the policy's rate when the table gives none.
    pub fn new(
        config: &SafetyConfig,
        urdf: Option<&Path>,
        action_dim: usize,
        control_mode: ControlMode,
        control_hz: Option<f64>,
        origin: &str,
    ) -> Result<Self> {
        let bad = |msg: String| RuntimeError::Safety {
            origin: origin.into(),
            msg,
        };
        let urdf_path = urdf.map(Path::to_path_buf).or_else(|| config.urdf.clone());
        let robot = urdf_path
            .as_deref()
            .map(RobotDescription::from_path)
            .transpose()?;
        let end_effector_mode = control_mode == ControlMode::EndEffector;
        let mut dims = vec![
            DimLimits {
                position: None,
                velocity: None,
                step: None,
            };
            action_dim
        ];
        if let Some(robot) = &robot {
            if config.joints.len() != action_dim && !end_effector_mode {
                return Err(bad(format!(
                    "safety.joints has {} entries for {action_dim} action dims (\"\" for a dim that is no URDF joint)",
                    config.joints.len()
                )));
            }
            for (d, name) in config.joints.iter().enumerate().take(action_dim) {
                if name.is_empty() {
                    continue;
                }
                let j = robot.joint(name)?;
                dims[d].position = j.position;
                dims[d].velocity = j.velocity;
            }
        } else if !config.joints.is_empty() {
            return Err(bad(
                "safety.joints is given but no URDF (safety.urdf or --urdf)".into(),
            ));
        }
        let dt = config.control_hz.or(control_hz).map(|hz| 1.0 / hz);
        if let Some(step) = &config.max_step {
            match &step.max {
                StepLimit::All(m) => dims.iter_mut().for_each(|d| d.step = Some(*m)),
                StepLimit::PerDim(v) => {
                    if v.len() != action_dim {
                        return Err(bad(format!(
                            "safety.max_step.max has {} values for {action_dim} action dims",
                            v.len()
                        )));
                    }
                    dims.iter_mut().zip(v).for_each(|(d, m)| d.step = Some(*m));
                }
            }
        }
        let has_urdf = robot.is_some();
        let position = config.joint_position.unwrap_or(if has_urdf {
            GateMode::Clip
        } else {
            GateMode::Off
        });
        let velocity = config
            .joint_velocity
            .unwrap_or(if has_urdf && dt.is_some() {
                GateMode::Clip
            } else {
                GateMode::Off
            });
        if velocity != GateMode::Off && dt.is_none() {
            return Err(bad(
                "safety.joint_velocity needs a control rate: safety.control_hz".into(),
            ));
        }
        if velocity != GateMode::Off && !has_urdf {
            return Err(bad("safety.joint_velocity needs a URDF".into()));
        }
        let chain = match (&robot, &config.end_effector) {
            (Some(robot), Some(link)) if !end_effector_mode => {
                let joints = robot.chain_to(link)?;
                let chain = Chain::new(joints, |j| config.joints.iter().position(|n| n == &j.name));
                let unmapped = chain.unmapped();
                if !unmapped.is_empty() {
                    return Err(bad(format!(
                        "the chain to \"{link}\" has joints no action dim feeds: {} (list them in safety.joints)",
                        unmapped.join(", ")
                    )));
                }
                Some(chain)
            }
            (None, Some(_)) if !end_effector_mode => {
                return Err(bad("safety.end_effector needs a URDF".into()))
            }
            _ => None,
        };
        if let Some(w) = &config.workspace {
            if w.gate != GateMode::Off {
                if !end_effector_mode && chain.is_none() {
                    return Err(bad(
                        "safety.workspace in joint mode needs a URDF and safety.end_effector (FK)"
                            .into(),
                    ));
                }
                if w.gate == GateMode::Clip && !end_effector_mode {
                    return Err(bad("safety.workspace gate = \"clip\" needs end-effector control (joints cannot be clipped into a box); use \"reject\"".into()));
                }
                if (0..3).any(|i| w.min[i] > w.max[i]) || (end_effector_mode && action_dim < 3) {
                    return Err(bad("safety.workspace: min must not exceed max, and end-effector actions need x, y, z".into()));
                }
            }
        }
        Ok(SafetyGates {
            dims,
            position,
            velocity,
            step: config.max_step.as_ref().map_or(GateMode::Off, |s| s.gate),
            dt,
            max_age_ns: config.max_age_ms.map(|ms| (ms * 1e6) as u64),
            workspace: config.workspace.clone().filter(|w| w.gate != GateMode::Off),
            chain,
            end_effector_mode,
        })
    }

    /// Only the always-on gate (non-finite values): for embodiments without `[safety]`.
    pub fn nonfinite_only(action_dim: usize) -> Self {
        SafetyGates {
            dims: vec![
                DimLimits {
                    position: None,
                    velocity: None,
                    step: None,
                };
                action_dim
            ],
            position: GateMode::Off,
            velocity: GateMode::Off,
            step: GateMode::Off,
            dt: None,
            max_age_ns: None,
            workspace: None,
            chain: None,
            end_effector_mode: false,
        }
    }

    /// Seconds between actions, when `safety.control_hz` (or the policy's rate) gives it.
    pub fn dt(&self) -> Option<f64> {
        self.dt
    }

    /// The staleness gate: Some(age in ms) when an observation stamped `stamp_ns` is too old at
    /// `now_ns` (both UNIX-epoch ns). Without a clock (replay, `act`) nothing is stale.
    pub fn too_old(&self, stamp_ns: Option<u64>, now_ns: Option<u64>) -> Option<f64> {
        let (max, stamp, now) = (self.max_age_ns?, stamp_ns?, now_ns?);
        let age = now.saturating_sub(stamp);
        (age > max).then_some(age as f64 / 1e6)
    }

    /// The end-effector position of one action row, when the gates can compute it.
    pub fn end_effector(&self, row: &[f32]) -> Option<[f64; 3]> {
        if self.end_effector_mode {
            return (row.len() >= 3).then(|| [0, 1, 2].map(|i| f64::from(row[i])));
        }
        let t = self.chain.as_ref()?.base_from_end_effector(row).translation;
        Some([t.x, t.y, t.z])
    }

    /// Applies the gates to raw actions [horizon × dim] (in place) given the state at chunk start.
    pub fn apply(&self, actions: &mut [f32], state: &[f32]) -> GateReport {
        let dim = self.dims.len().max(1);
        let mut report = GateReport::default();
        let (mut clipped, mut rejected) = (false, false);
        // 1. Non-finite values: never clipped (no value to move), always refused.
        let nonfinite = actions.iter().filter(|v| !v.is_finite()).count();
        if nonfinite > 0 {
            report.violations.nonfinite = nonfinite as u32;
            report.status = ChunkStatus::Rejected;
            report
                .reasons
                .push(format!("{nonfinite} action values are NaN or infinite"));
            return report;
        }
        let v = &mut report.violations;
        let start: Option<&[f32]> = (state.len() == dim).then_some(state);
        for (d, lim) in self.dims.iter().enumerate() {
            // 2. Joint position.
            if let (Some((lo, hi)), true) = (lim.position, self.position != GateMode::Off) {
                for row in actions.chunks_mut(dim) {
                    let x = f64::from(row[d]);
                    if x < lo || x > hi {
                        count(
                            self.position,
                            &mut v.joint_position,
                            &mut clipped,
                            &mut rejected,
                        );
                        if self.position == GateMode::Clip {
                            row[d] = x.clamp(lo, hi) as f32;
                        }
                    }
                }
            }
            // 3.–4. Velocity (URDF limit × dt) and maximum step, each step from the previous
            // (possibly clipped) action; the first from the state when it has the action's width.
            let bounds = [
                (
                    lim.velocity.zip(self.dt).map(|(vel, dt)| vel * dt),
                    self.velocity,
                    0,
                ),
                (lim.step, self.step, 1),
            ];
            for (max, mode, which) in bounds {
                let (Some(max), false) = (max, mode == GateMode::Off) else {
                    continue;
                };
                let mut prev = start.map(|s| f64::from(s[d]));
                for row in actions.chunks_mut(dim) {
                    let x = f64::from(row[d]);
                    if let Some(p) = prev {
                        // A hair of slack so a value clipped onto the bound is not counted again.
                        if (x - p).abs() > max * (1.0 + 1e-6) + 1e-9 {
                            let n = if which == 0 {
                                &mut v.joint_velocity
                            } else {
                                &mut v.max_step
                            };
                            count(mode, n, &mut clipped, &mut rejected);
                            if mode == GateMode::Clip {
                                row[d] = (p + (x - p).clamp(-max, max)) as f32;
                            }
                        }
                    }
                    prev = Some(f64::from(row[d]));
                }
            }
        }
        // 5. Workspace box of the end effector.
        if let Some(w) = &self.workspace {
            for row in actions.chunks_mut(dim) {
                let Some(p) = self.end_effector(row) else {
                    continue;
                };
                if (0..3).any(|i| p[i] < w.min[i] || p[i] > w.max[i]) {
                    count(w.gate, &mut v.workspace, &mut clipped, &mut rejected);
                    if w.gate == GateMode::Clip && self.end_effector_mode {
                        for i in 0..3 {
                            row[i] = p[i].clamp(w.min[i], w.max[i]) as f32;
                        }
                    }
                }
            }
        }
        report.end_effector = actions.get(..dim).and_then(|row| self.end_effector(row));
        if rejected {
            report.status = ChunkStatus::Rejected;
            for (name, n) in Violations::NAMES.iter().zip(report.violations.to_array()) {
                if n > 0 {
                    report.reasons.push(format!("{name}: {n} violations"));
                }
            }
        } else if clipped {
            report.status = ChunkStatus::Clipped;
        }
        report
    }
}
