//! internvla-model: how an InternVLA-A1.5 action chunk is computed.
//!
//! Tensors and devices ([`Tensor`], [`Device`]), the CPU backend (faer GEMM, rayon loops),
//! memory-mapped safetensors weights with a strict load report ([`weights`]), serde configs keyed
//! like `config.json` ([`config`]), and the Qwen3.5 hybrid language model ([`qwen35`]: Gated
//! DeltaNet + gated full attention, 3:1).
#![deny(missing_docs)]

pub mod backend;
pub mod config;
pub mod cpu_kernels;
mod device;
mod dtype;
pub mod error;
pub mod nn;
pub mod policy;
pub mod qwen35;
pub mod rng;
pub mod rope;
mod shape;
mod taps;
mod tensor;
pub mod tokenize;
pub mod vision;
pub mod weights;

pub use backend::DeltaRuleMode;
pub use device::Device;
pub use dtype::DType;
pub use error::{Error, Result};
pub use rope::{Positions, RopeFrequencies};
pub use shape::Shape;
pub use taps::Taps;
pub use tensor::{AttentionMask, Tensor};
