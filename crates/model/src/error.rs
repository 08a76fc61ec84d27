//! The crate's error type: every message names the tensor, field or dimension that is wrong and
//! what was expected.

use crate::weights::LoadReport;

/// Errors of the model crate.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// An I/O error with the path it concerns.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: String,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// Shapes that do not fit an op, phrased with the shapes involved.
    #[error("shape error: {0}")]
    Shape(String),
    /// An op got a tensor of an element type it does not take.
    #[error("dtype error in {op}: expected {expected}, found {found}")]
    DType {
        /// The op.
        op: &'static str,
        /// What it takes.
        expected: &'static str,
        /// What it got.
        found: crate::DType,
    },
    /// Two tensors of one op live on different devices.
    #[error("device mismatch in {op}: {lhs} vs {rhs}")]
    DeviceMismatch {
        /// The op.
        op: &'static str,
        /// Device of the first operand.
        lhs: crate::Device,
        /// Device of the second operand.
        rhs: crate::Device,
    },
    /// The backend was not compiled in, or has no adapter.
    #[error("backend unavailable: {0}")]
    BackendUnavailable(String),
    /// The GPU backend failed on an adapter: none found, a limit a tensor exceeds, a shader that
    /// does not compile, a device error. The message names the adapter and the limit.
    #[error("{adapter}: {msg} (hint: --device cpu runs on the CPU backend)")]
    Wgpu {
        /// The adapter (`wgpu:0 llvmpipe (LLVM 15.0.6, 256 bits)`).
        adapter: String,
        /// What went wrong, with the limit and the size that exceeds it.
        msg: String,
    },
    /// A backend that lacks an op says so instead of panicking.
    #[error("op {op} is not supported on {device}")]
    Unsupported {
        /// The op.
        op: &'static str,
        /// The device.
        device: crate::Device,
    },
    /// An op other than `linear` (or unpacking) was given a weight packed for linear layers.
    #[error(
        "op {op} cannot read a weight packed for linear layers (unpack it with to_dtype first)"
    )]
    PackedWeight {
        /// The op.
        op: &'static str,
    },
    /// An op read the placeholder of a weight the checkpoint lacks or holds with another shape or
    /// dtype (the load report lists it; `finish_strict` fails before any forward).
    #[error("{op} read the weight {name}, which was not loaded (missing, mis-shaped or of another dtype in the checkpoint; see the load report)")]
    AbsentWeight {
        /// The weight's checkpoint name.
        name: String,
        /// The op.
        op: &'static str,
    },
    /// A safetensors file that cannot be read (truncated, bad header, ...).
    #[error("safetensors {path}: {msg}")]
    Safetensors {
        /// The file.
        path: String,
        /// What is wrong.
        msg: String,
    },
    /// A config file that is missing a field, has a wrong value, or is inconsistent.
    #[error("config {path}: {msg}")]
    Config {
        /// The file.
        path: String,
        /// What is wrong, naming the field.
        msg: String,
    },
    /// Weights that do not match the model: missing, unexpected, mis-shaped or wrong dtype.
    #[error("checkpoint does not match the model:\n{0}")]
    Load(Box<LoadReport>),
    /// Bad user input (token ids, images, states), phrased for the user.
    #[error("invalid input: {0}")]
    Input(String),
    /// Bad image input or multimodal prompt layout.
    #[error(transparent)]
    Vision(#[from] crate::vision::VisionError),
    /// Anything else, already phrased for the user.
    #[error("{0}")]
    Msg(String),
}

impl Error {
    /// Wraps an I/O error with the path it concerns.
    pub fn io(path: impl AsRef<std::path::Path>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.as_ref().display().to_string(),
            source,
        }
    }
}

/// Result with the crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Returns `Err(Error::Shape(..))` with a formatted message.
macro_rules! shape_err {
    ($($arg:tt)*) => { return Err($crate::Error::Shape(format!($($arg)*))) };
}
pub(crate) use shape_err;
