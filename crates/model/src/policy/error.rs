//! Errors of the policy facade: whichever part of the model refused the input (weights and
//! tensors, tokenizer and prompt, images), each with its own message.

use crate::tokenize::TokenizeError;
use crate::vision::VisionError;

/// An error of [`A15Policy`](super::A15Policy) loading or running.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    /// Weights, configs, tensors.
    #[error(transparent)]
    Model(#[from] crate::Error),
    /// Tokenizer, chat template, state bins.
    #[error(transparent)]
    Tokenize(#[from] TokenizeError),
    /// Image decoding and preprocessing.
    #[error(transparent)]
    Vision(#[from] VisionError),
}

/// Result with [`PolicyError`].
pub type PolicyResult<T> = std::result::Result<T, PolicyError>;
