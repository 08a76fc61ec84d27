//! Errors of the tokenization layer: each names the file, field, token, position or dimension
//! concerned and what was expected.

use std::path::PathBuf;

/// Errors of [`crate::tokenize`].
#[derive(Debug, thiserror::Error)]
pub enum TokenizeError {
    /// A file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A file is not valid JSON, or a field has the wrong type.
    #[error("{}: malformed JSON: {message}", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// What the parser said.
        message: String,
    },
    /// A required field is missing from a configuration file.
    #[error("{}: missing field `{field}`", path.display())]
    MissingField {
        /// The file.
        path: PathBuf,
        /// The field name.
        field: &'static str,
    },
    /// A configuration field has an unusable value.
    #[error("{}: field `{field}` is {found}, expected {expected}", path.display())]
    InvalidField {
        /// The file.
        path: PathBuf,
        /// The field name.
        field: &'static str,
        /// What was expected.
        expected: &'static str,
        /// What was found.
        found: String,
    },
    /// The `tokenizers` library refused a tokenizer file or an operation.
    #[error("tokenizer {what}: {message}")]
    Tokenizer {
        /// What was being done (a path, "encode", "decode", "train", ...).
        what: String,
        /// The library's message.
        message: String,
    },
    /// A token the caller asked for by name is not in the vocabulary.
    #[error("token `{token}` is not in the vocabulary")]
    UnknownToken {
        /// The token text.
        token: String,
    },
    /// The robot action tokens are present but not as the 2048 contiguous ids expected.
    #[error("robot action tokens: {0}")]
    ActionTokens(String),
    /// The checkpoint's embedding has fewer rows than the vocabulary with action tokens needs.
    #[error("embedding has {rows} rows, the vocabulary with robot action tokens needs at least {needed}")]
    EmbeddingRows {
        /// Rows of the checkpoint's embedding tensor.
        rows: usize,
        /// base_len + 2048.
        needed: usize,
    },
    /// No chat template was found for a model directory.
    #[error("{}: no chat template (looked for chat_template.jinja, chat_template.json and tokenizer_config.json `chat_template`)", dir.display())]
    NoChatTemplate {
        /// The directory.
        dir: PathBuf,
    },
    /// The chat template failed to compile or to render (including its own `raise_exception`).
    #[error("chat template: {0}")]
    Template(String),
    /// A float input (action or state) is NaN or infinite.
    #[error("{what}[{index}] is {value}, expected a finite number")]
    NonFinite {
        /// "actions" or "state".
        what: &'static str,
        /// Flat index of the value (row-major).
        index: usize,
        /// The value.
        value: f64,
    },
    /// An array does not have the shape the operation needs.
    #[error("{what}: shape {found}, expected {expected}")]
    Shape {
        /// Which array.
        what: &'static str,
        /// What was expected.
        expected: String,
        /// What was found.
        found: String,
    },
    /// A quantized FAST coefficient maps past the last Unicode code point (U+10FFFF).
    #[error("FAST coefficient {coefficient} at stream position {position} (frequency {frequency}, dim {dim}) maps to code point {code_point}, past U+10FFFF (1114111)")]
    CodePointOutOfRange {
        /// Position in the frequency-major stream.
        position: usize,
        /// Frequency row of the coefficient.
        frequency: usize,
        /// Action dimension of the coefficient.
        dim: usize,
        /// round(DCT * scale).
        coefficient: f64,
        /// coefficient - min_token.
        code_point: f64,
    },
    /// A quantized FAST coefficient lands in the UTF-16 surrogate range, which no string can hold.
    #[error("FAST coefficient {coefficient} at stream position {position} (frequency {frequency}, dim {dim}) maps to surrogate code point {code_point:#x}")]
    SurrogateCodePoint {
        /// Position in the frequency-major stream.
        position: usize,
        /// Frequency row of the coefficient.
        frequency: usize,
        /// Action dimension of the coefficient.
        dim: usize,
        /// round(DCT * scale).
        coefficient: i64,
        /// coefficient - min_token.
        code_point: u32,
    },
    /// Strict decode: the token list is empty.
    #[error("FAST decode: empty token list")]
    EmptyTokens,
    /// Strict decode: a token id is negative or not in the FAST vocabulary.
    #[error("FAST decode: token id {id} at position {position} is outside the vocabulary (0..{vocab_size})")]
    TokenOutOfVocab {
        /// Position in the id list.
        position: usize,
        /// The id.
        id: i64,
        /// Vocabulary size of the BPE tokenizer.
        vocab_size: usize,
    },
    /// Strict decode: the BPE pieces do not form valid UTF-8.
    #[error(
        "FAST decode: the tokens' bytes are not valid UTF-8 (first bad byte at offset {offset})"
    )]
    InvalidUtf8 {
        /// Byte offset of the first invalid sequence.
        offset: usize,
    },
    /// Strict decode: the number of decoded coefficients is not horizon × dim.
    #[error("FAST decode: {found} coefficients, expected {horizon}×{dim} = {}", horizon * dim)]
    CoefficientCount {
        /// Coefficients decoded.
        found: usize,
        /// Requested horizon T.
        horizon: usize,
        /// Requested action dimension D.
        dim: usize,
    },
    /// FAST fit: the quantized coefficient range does not fit the requested vocabulary.
    #[error("FAST fit: vocab size {vocab_size} is too small for the coefficient range {range} ({min_token}..={max_token})")]
    VocabTooSmall {
        /// Requested vocabulary size.
        vocab_size: usize,
        /// max_token - min_token.
        range: i64,
        /// Smallest quantized coefficient.
        min_token: i64,
        /// Largest quantized coefficient.
        max_token: i64,
    },
    /// An argument is unusable (zero horizon, empty chunk list, ...).
    #[error("{0}")]
    Invalid(String),
}

/// Result with [`TokenizeError`].
pub type Result<T, E = TokenizeError> = std::result::Result<T, E>;

impl TokenizeError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }

    pub(crate) fn tokenizer(what: impl Into<String>, err: impl std::fmt::Display) -> Self {
        Self::Tokenizer {
            what: what.into(),
            message: err.to_string(),
        }
    }
}
