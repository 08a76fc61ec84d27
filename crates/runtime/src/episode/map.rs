//! The `[mcap]` section of an embodiment: which topics hold the cameras, the state, the recorded
//! actions and the instruction, on which time base and grid observations are aligned.
//!
//! ```toml
//! [mcap]
//! rate_hz = 10              # control-rate grid observations are aligned on
//! time = "header"           # "header" (header stamps, falling back to log time) or "log"
//! max_skew_ms = 50          # observations whose sources are further apart are skipped and counted
//! instruction = { topic = "/robot/instruction" }   # or { metadata = "task" } or { text = "…" }
//! [mcap.cameras]            # embodiment camera name = topic
//! head = "/robot/head/image/compressed"
//! [mcap.state]
//! topic = "/robot/joint_states"
//! field = "position"        # JointState field, or "data" for array topics
//! names = ["j0", "j1"]      # JointState: these names, in this order (absent for array topics)
//! [mcap.action]             # recorded actions, optional
//! topic = "/robot/command"
//! field = "position"
//! names = ["j0", "j1"]
//! ```

use std::collections::BTreeMap;

/// Which clock an observation is stamped with.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TimeBase {
    /// The message's header stamp (ROS `header.stamp`, Foxglove `timestamp`); log time for
    /// messages without one.
    #[default]
    Header,
    /// The recorder's log time.
    Log,
}

/// Where the task instruction comes from.
#[derive(Clone, Debug, PartialEq, Eq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InstructionSource {
    /// A `std_msgs/msg/String` topic: the latest message at or before each observation.
    #[serde(default)]
    pub topic: Option<String>,
    /// A key of the episode's MCAP metadata records.
    #[serde(default)]
    pub metadata: Option<String>,
    /// A fixed text.
    #[serde(default)]
    pub text: Option<String>,
}

/// A numeric vector topic: JointState (by names) or an array message (`data`).
#[derive(Clone, Debug, PartialEq, Eq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VectorSource {
    /// The topic.
    pub topic: String,
    /// `position`, `velocity` or `effort` of a JointState; `data` of an array topic.
    #[serde(default = "default_field")]
    pub field: String,
    /// JointState names in the order the model wants them.
    #[serde(default)]
    pub names: Option<Vec<String>>,
}

fn default_field() -> String {
    "position".into()
}

fn default_skew() -> f64 {
    50.0
}

/// The `[mcap]` map.
#[derive(Clone, Debug, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct McapMap {
    /// The control-rate grid (Hz).
    pub rate_hz: f64,
    /// Time base of the stamps.
    #[serde(default)]
    pub time: TimeBase,
    /// Largest distance (ms) between a grid time and the sample used for it.
    #[serde(default = "default_skew")]
    pub max_skew_ms: f64,
    /// The instruction.
    pub instruction: InstructionSource,
    /// Camera name (as in `cameras`) → topic.
    pub cameras: BTreeMap<String, String>,
    /// The state.
    pub state: VectorSource,
    /// Recorded actions (for metrics), optional.
    #[serde(default)]
    pub action: Option<VectorSource>,
}

impl McapMap {
    /// Checks what serde cannot: a positive rate, one instruction source, cameras the embodiment
    /// knows. Returns the message of the first problem.
    pub fn check(&self, cameras: &[String]) -> Result<(), String> {
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0) {
            return Err(format!(
                "mcap.rate_hz must be a positive number, got {}",
                self.rate_hz
            ));
        }
        if !(self.max_skew_ms.is_finite() && self.max_skew_ms >= 0.0) {
            return Err(format!(
                "mcap.max_skew_ms must be ≥ 0, got {}",
                self.max_skew_ms
            ));
        }
        let i = &self.instruction;
        let given = [i.topic.is_some(), i.metadata.is_some(), i.text.is_some()];
        if given.iter().filter(|g| **g).count() != 1 {
            return Err(
                "mcap.instruction needs exactly one of topic, metadata or text".to_string(),
            );
        }
        if self.cameras.is_empty() {
            return Err("mcap.cameras is empty: map at least one camera to a topic".into());
        }
        for name in self.cameras.keys() {
            if !cameras.contains(name) {
                return Err(format!(
                    "mcap.cameras.{name}: the embodiment has no camera \"{name}\" (it has: {})",
                    cameras.join(", ")
                ));
            }
        }
        for (side, src) in [
            ("state", Some(&self.state)),
            ("action", self.action.as_ref()),
        ] {
            if let Some(src) = src {
                let ok = matches!(
                    src.field.as_str(),
                    "position" | "velocity" | "effort" | "data"
                );
                if !ok {
                    return Err(format!(
                        "mcap.{side}.field \"{}\" is not one of position, velocity, effort, data",
                        src.field
                    ));
                }
            }
        }
        Ok(())
    }
}
