//! Checkpoint weights: memory-mapped safetensors (one file, or shards listed in
//! `model.safetensors.index.json`), a prefix-walking [`WeightHandle`] whose names copy the
//! checkpoint tree, and a strict [`LoadReport`] of missing, unexpected, mis-shaped and
//! wrongly-typed tensors.

mod loader;
mod report;
mod store;
pub mod synthetic;
#[cfg(test)]
mod tests;

pub use loader::{WeightDTypePolicy, WeightHandle, WeightLoader};
pub use report::LoadReport;
pub use store::{SafetensorsStore, StoredDType, TensorRecord};
