//! The `[safety]` table of an embodiment (see the module note of [`crate::safety`]).

use std::path::PathBuf;

/// What a gate does with a violation.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum GateMode {
    /// Move the value onto the bound (status clipped).
    #[default]
    Clip,
    /// Refuse the chunk (status rejected, no actions).
    Reject,
    /// Not checked.
    Off,
}

/// The maximum-step gate.
#[derive(Clone, Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StepGate {
    /// Largest |a[t] − a[t−1]|: one value for every dim, or one per action dim.
    pub max: StepLimit,
    /// clip | reject | off.
    #[serde(default)]
    pub gate: GateMode,
}

/// One limit or one per dim.
#[derive(Clone, Debug, serde::Deserialize)]
#[serde(untagged)]
pub enum StepLimit {
    /// The same for every dim.
    All(f64),
    /// Per action dim.
    PerDim(Vec<f64>),
}

/// The workspace box of the end effector (base frame, metres).
#[derive(Clone, Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorkspaceGate {
    /// Lower corner (x, y, z).
    pub min: [f64; 3],
    /// Upper corner.
    pub max: [f64; 3],
    /// clip (end-effector mode only) | reject | off.
    #[serde(default = "reject")]
    pub gate: GateMode,
}

fn reject() -> GateMode {
    GateMode::Reject
}

/// The embodiment's `[safety]` table.
#[derive(Clone, Debug, Default, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafetyConfig {
    /// The robot's URDF (relative paths are resolved against the embodiment file's folder).
    #[serde(default)]
    pub urdf: Option<PathBuf>,
    /// The URDF joint of each action dim ("" for dims that are not URDF joints, e.g. a gripper
    /// command in [0, 1]).
    #[serde(default)]
    pub joints: Vec<String>,
    /// Link whose position FK reports and the workspace gate checks.
    #[serde(default)]
    pub end_effector: Option<String>,
    /// Control rate for velocity limits (the policy's `control_hz` when absent).
    #[serde(default)]
    pub control_hz: Option<f64>,
    /// URDF position limits (default clip when a URDF is given).
    #[serde(default)]
    pub joint_position: Option<GateMode>,
    /// URDF velocity limits (default clip when a URDF and a control rate are given).
    #[serde(default)]
    pub joint_velocity: Option<GateMode>,
    /// Maximum step between consecutive actions.
    #[serde(default)]
    pub max_step: Option<StepGate>,
    /// Observations older than this (now − stamp) get no actions (status stale).
    #[serde(default)]
    pub max_age_ms: Option<f64>,
    /// Workspace box of the end effector.
    #[serde(default)]
    pub workspace: Option<WorkspaceGate>,
}
