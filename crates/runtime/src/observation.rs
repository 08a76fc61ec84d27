//! What goes into a control step and what comes out.

use internvla_model::policy::{ControlMode, RgbImage};
use std::collections::BTreeMap;

/// One observation: camera frames by camera name (the embodiment maps names to view slots),
/// the raw robot state, the task instruction.
#[derive(Clone, Debug)]
pub struct Observation {
    /// (camera name, 8-bit RGB frame); at most 3, any subset of the embodiment's cameras.
    pub views: Vec<(String, RgbImage)>,
    /// Raw (unnormalized) state in the embodiment's feature order.
    pub state: Vec<f32>,
    /// The task instruction.
    pub task: String,
    /// Control mode override; the embodiment's when None.
    pub control_mode: Option<ControlMode>,
    /// Capture time of the observation (ns), copied into the chunk header.
    pub stamp_ns: Option<u64>,
}

/// Where the initial noise x(t=1) comes from.
#[derive(Clone, Debug)]
pub enum Noise {
    /// Drawn from the seeded generator: the same seed gives the same bytes.
    Seed(u64),
    /// Given, [chunk × max_action_dim] row-major (parity tests, replay).
    Injected(Vec<f32>),
}

/// Metadata of one action chunk.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ChunkHeader {
    /// Chunks produced by this policy so far (0-based).
    pub sequence: u64,
    /// The observation's capture time (ns).
    pub observation_stamp_ns: Option<u64>,
    /// Seconds between actions, when the embodiment states a control rate.
    pub dt: Option<f64>,
    /// Actions in the chunk.
    pub horizon: usize,
    /// [`Bundle::hash`](crate::bundle::Bundle) of the policy that made it.
    pub bundle_hash: String,
    /// Wall time per stage (ms): preprocess, vision, prefix, foresight, step_0..step_9, post, total.
    pub timings_ms: BTreeMap<String, f64>,
    /// Action values the stats range or the gripper range clipped.
    pub clipped: usize,
    /// What the caller should know about this chunk (a camera the embodiment lists was missing,
    /// why the gates rejected it).
    pub warnings: Vec<String>,
    /// ok, clipped, stale or rejected ([`crate::safety`]); stale and rejected chunks carry no
    /// actions.
    pub status: crate::safety::ChunkStatus,
    /// Safety-gate violations per gate.
    pub violations: crate::safety::Violations,
    /// End-effector position of action 0 in the robot's base frame (FK of the URDF chain in
    /// joint mode, the action's x, y, z in end-effector mode), when the gates can compute it.
    pub end_effector: Option<[f64; 3]>,
}

/// One action chunk: raw actions [horizon × action_dim] plus the model-space chunk.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ActionChunk {
    /// Raw actions, row-major [horizon × action_dim].
    pub actions: Vec<f32>,
    /// Raw action width.
    pub action_dim: usize,
    /// Normalized, reordered model output [horizon × max_action_dim].
    pub actions_model: Vec<f32>,
    /// Model action width (32).
    pub model_action_dim: usize,
    /// Metadata.
    pub header: ChunkHeader,
}

impl ActionChunk {
    /// The raw actions as rows.
    pub fn rows(&self) -> Vec<Vec<f32>> {
        self.actions
            .chunks(self.action_dim.max(1))
            .map(<[f32]>::to_vec)
            .collect()
    }
    /// The model-space actions as rows.
    pub fn model_rows(&self) -> Vec<Vec<f32>> {
        self.actions_model
            .chunks(self.model_action_dim.max(1))
            .map(<[f32]>::to_vec)
            .collect()
    }
}
