//! What the gates did to a chunk: its status, violations per gate, the end-effector position.

/// The outcome of a chunk.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ChunkStatus {
    /// Every gate passed.
    #[default]
    Ok,
    /// A gate clipped values onto its bounds.
    Clipped,
    /// The observation was older than `max_age_ms`: no actions.
    Stale,
    /// A gate refused the chunk: no actions.
    Rejected,
}

impl ChunkStatus {
    /// The wire code (docs/service.md).
    pub fn code(self) -> u32 {
        match self {
            ChunkStatus::Ok => 0,
            ChunkStatus::Clipped => 1,
            ChunkStatus::Stale => 2,
            ChunkStatus::Rejected => 3,
        }
    }
    /// From the wire code.
    pub fn from_code(code: u32) -> Option<Self> {
        Some(match code {
            0 => ChunkStatus::Ok,
            1 => ChunkStatus::Clipped,
            2 => ChunkStatus::Stale,
            3 => ChunkStatus::Rejected,
            _ => return None,
        })
    }
    /// "ok", "clipped", "stale", "rejected".
    pub fn as_str(self) -> &'static str {
        match self {
            ChunkStatus::Ok => "ok",
            ChunkStatus::Clipped => "clipped",
            ChunkStatus::Stale => "stale",
            ChunkStatus::Rejected => "rejected",
        }
    }
    /// Whether the chunk carries actions.
    pub fn has_actions(self) -> bool {
        matches!(self, ChunkStatus::Ok | ChunkStatus::Clipped)
    }
}

/// Violations per gate in one chunk.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct Violations {
    /// NaN or infinite action values.
    pub nonfinite: u32,
    /// Values outside the URDF position limits.
    pub joint_position: u32,
    /// Steps faster than the URDF velocity limit.
    pub joint_velocity: u32,
    /// Steps larger than `max_step`.
    pub max_step: u32,
    /// Action rows whose end effector leaves the workspace box.
    pub workspace: u32,
    /// Observations older than `max_age_ms`.
    pub staleness: u32,
}

impl Violations {
    /// In the order of the wire header's `violations` array.
    pub fn to_array(self) -> [u32; 6] {
        [
            self.nonfinite,
            self.joint_position,
            self.joint_velocity,
            self.max_step,
            self.workspace,
            self.staleness,
        ]
    }
    /// From the wire array.
    pub fn from_array(a: [u32; 6]) -> Self {
        Violations {
            nonfinite: a[0],
            joint_position: a[1],
            joint_velocity: a[2],
            max_step: a[3],
            workspace: a[4],
            staleness: a[5],
        }
    }
    /// The gate names in wire order.
    pub const NAMES: [&'static str; 6] = [
        "nonfinite",
        "joint_position",
        "joint_velocity",
        "max_step",
        "workspace",
        "staleness",
    ];
    /// All violations together.
    pub fn total(self) -> u32 {
        self.to_array().iter().sum()
    }
}

/// What the gates did to one chunk.
#[derive(Clone, Debug, Default)]
pub struct GateReport {
    /// ok, clipped, stale or rejected.
    pub status: ChunkStatus,
    /// Per gate.
    pub violations: Violations,
    /// End-effector position of action 0 (base frame), when it can be computed.
    pub end_effector: Option<[f64; 3]>,
    /// Why the chunk was rejected, for the caller.
    pub reasons: Vec<String>,
}
