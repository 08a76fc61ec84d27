//! Named intermediate tensors for layer-by-layer comparison against a reference (ggml names
//! every intermediate; we record them when a caller asks): the Qwen3.5 stack, the vision tower
//! and the policy sampler all record into the same [`Taps`].

use crate::Tensor;

/// Named intermediate tensors (`embed`, `layer.3.mixer`, `layer.3`, `norm`, `logits`), kept
/// when a caller asks, so a comparison can name the first layer that diverges.
#[derive(Default, Debug)]
pub struct Taps {
    /// (name, tensor) in the order recorded.
    pub entries: Vec<(String, Tensor)>,
}

impl Taps {
    /// Records a tensor under a name.
    pub fn record(&mut self, name: impl Into<String>, t: &Tensor) {
        self.entries.push((name.into(), t.clone()));
    }
    /// The tensor recorded under `name`.
    pub fn get(&self, name: &str) -> Option<&Tensor> {
        self.entries.iter().find(|(n, _)| n == name).map(|(_, t)| t)
    }
}
