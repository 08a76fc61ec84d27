//! One module per subcommand.
pub mod act;
pub mod doctor;
pub mod embodiment;
pub mod fast;
pub mod infer;
pub mod inspect;
pub mod logits;
pub mod prompt;
pub mod serve;
