//! Qwen3.5 vision input (qwen35.md §6.3, §7): images from files or camera buffers, the Qwen image
//! processor and the official InternVLA-A1.5 resize chain, the multimodal rotary positions, and
//! the prompt layout into which the vision tower's outputs are scattered.
//!
//! Preprocessing, positions and layout work on plain slices and `Vec<f32>`; the tower
//! ([`tower::VisionTower`]) and the VLM prefix ([`vlm::Qwen35Vlm`]) run on the crate's tensors.

pub mod error;
pub mod image;
pub mod image_layout;
pub mod preprocess;
pub mod rope_index;
pub mod tower;
pub mod vlm;

pub use error::{VisionError, VisionResult};
pub use image::{FloatImage, PixelFormat, RgbImage};
pub use image_layout::{expand_image_pads, ImageLayout, ImageTokenIds};
pub use preprocess::{
    patchify, resize_with_pad, smart_resize, ImagePatches, Preprocessor, PreprocessorConfig,
    SizeConfig,
};
pub use rope_index::{rope_index, RopeIndex};
pub use tower::VisionTower;
pub use vlm::{multimodal_embeddings, MultimodalPrefill, MultimodalPrompt, Qwen35Vlm};
