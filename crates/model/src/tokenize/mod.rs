//! Tokenization of the A1.5 policy: text tokenizer, prompt, state bins and FAST action tokens,
//! token-exact with the official Python code (transformers 5.23 / tokenizers 0.23 as references).
//!
//! - [`TextTokenizer`]: a Hugging Face `tokenizer.json` through the `tokenizers` crate, with the
//!   `<robot_action_0..2047>` extension at `base_len + k` ([`ActionVocab`]; 248077 + k for Qwen3.5).
//! - [`template::ChatTemplate`]: the checkpoint's own chat template under minijinja, configured like
//!   transformers' Jinja2 environment.
//! - [`prompt::PromptBuilder`] / [`prompt::A15Prompt`]: the evaluation prompt (image pads expanded)
//!   and the training layouts (labels, label mask, FAST mask).
//! - [`state`]: `state_bins`, `format_state`: 256 bins by exact edge comparisons.
//! - [`fast::FastTokenizer`]: FAST encode, decode in three [`fast::DecodeMode`]s, and `fit`.
//!
//! ```no_run
//! use internvla_model::tokenize::{fast::{DecodeMode, FastTokenizer}, prompt::{A15Prompt, PromptBuilder}};
//! # fn main() -> internvla_model::tokenize::Result<()> {
//! let builder = PromptBuilder::from_dir("Qwen3.5-2B")?;
//! let prompt = builder.eval(&A15Prompt::new("pick up the cube", vec![0.1, -0.4]).with_views(2))?;
//! let fast = FastTokenizer::from_dir("fast")?;
//! let ids = fast.encode(&[0.0; 50 * 32], 50, 32)?;
//! let chunk = fast.decode(&ids, 50, 32, DecodeMode::Official)?;
//! # let _ = (prompt, chunk); Ok(()) }
//! ```

mod error;
pub mod fast;
pub mod prompt;
pub mod state;
pub mod template;
pub mod text;

pub use error::{Result, TokenizeError};
pub use text::{
    action_token, ActionVocab, TextTokenizer, NUM_ACTION_TOKENS, QWEN35_BASE_VOCAB_LEN,
};
