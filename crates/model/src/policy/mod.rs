//! The InternVLA-A1.5 policy forward (official_model.md §0, §3, §4): the Qwen3.5 VLM runs the
//! prefix once and keeps the K/V of its full-attention layers; the unified expert reads 50
//! foresight tokens and 50 noisy action tokens against that prefix; 10 Euler steps turn noise
//! into a normalized 50×32 action chunk.
//!
//! [`A15Policy`] is the one door: it loads every part from the weights and the VLM assets,
//! `prepare`s an observation (views in slots, normalized state, task, mode) into what the model
//! sees, and `sample`s a normalized chunk from noise. Everything a caller needs to name (inputs,
//! options, errors, the image type) is re-exported here.

mod a15;
mod assets;
mod config;
mod error;
mod expert;
mod heads;
mod inputs;
mod sampler;

pub use a15::{
    A15Options, A15Policy, Prefix, StageTimings, EXPERT_PREFIX, IGNORED_FOR_ACTIONS, PAD_TO,
    VLM_PREFIX,
};
pub use assets::{PolicyWeights, VlmAssets};
pub use config::A15Config;
pub use error::{PolicyError, PolicyResult};
pub use inputs::{ControlMode, PolicyInputs, View, MAX_VIEWS};
pub use sampler::{seeded_noise, step_times, ForesightMode, SamplerOptions, TimeSchedule};

pub use crate::vision::{ImagePatches, PixelFormat, PreprocessorConfig, RgbImage};
pub use crate::weights::{LoadReport, WeightDTypePolicy};
pub use crate::Taps;
