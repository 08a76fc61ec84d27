//! internvla-runtime: how an InternVLA-A1.5 policy meets the world — checkpoint bundles,
//! embodiment maps (cameras → view slots, state order, stats key, control mode, delta mask),
//! normalization and post-processing, and the [`Policy`](policy::Policy) API that replay, the
//! live service and Python all call.
#![deny(missing_docs)]

pub mod bundle;
pub mod embodiment;
pub mod episode;
pub mod error;
pub mod normalize;
pub mod observation;
pub mod policy;
pub mod safety;
pub mod service;
pub mod state_action_map;
pub mod stats;

pub use bundle::Bundle;
pub use embodiment::Embodiment;
pub use error::{Result, RuntimeError};
pub use normalize::{NormalizationMode, Normalizer};
pub use observation::{ActionChunk, ChunkHeader, Noise, Observation};
pub use policy::{Policy, PolicyOptions};
pub use safety::{ChunkStatus, SafetyGates, Violations};
pub use state_action_map::StateActionMap;
pub use stats::Stats;
