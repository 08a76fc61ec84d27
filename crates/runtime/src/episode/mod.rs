//! MCAP episode logs in and out (ecosystem.md §3): replay a recorded ROS 2 / Foxglove episode
//! through a policy and write predicted against recorded actions back, as MCAP channels Foxglove
//! overlays, metrics and a plot.
//!
//! 1. [`read`]: the episode's files (one `.mcap`, or a rosbag2 directory), the mapped topics
//! 2. [`decode`]: payloads (ROS 2 CDR, Foxglove protobuf / JSON) → frames, vectors, text
//! 3. [`align`]: observations on the control grid of the embodiment's `[mcap]` map ([`map`])
//! 4. [`replay`]: a chunk every N observations, seeded S + k; outputs staged and renamed
//! 5. [`output`], [`metrics`], [`plot`]: the output MCAP, the metrics JSON, the PNG

pub mod align;
pub mod decode;
pub mod map;
pub mod metrics;
pub mod output;
pub mod plot;
pub mod read;
pub mod replay;
pub mod suggest;

pub use map::McapMap;

use crate::error::RuntimeError;
use std::path::Path;

/// An [`RuntimeError::Episode`] for `path`.
pub(crate) fn episode_err(path: &Path, msg: impl Into<String>) -> RuntimeError {
    RuntimeError::Episode {
        path: path.display().to_string(),
        msg: msg.into(),
    }
}
pub use metrics::Metrics;
pub use replay::{default_out, replay, ReplayOptions, ReplayReport};
