//! Errors of the runtime: each names the file, key, camera or dimension concerned and what was
//! expected.

/// Runtime errors.
#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    /// From the model crate (weights, configs, tensors).
    #[error(transparent)]
    Model(#[from] internvla_model::Error),
    /// From the policy model (tokenizer, template, images, weights).
    #[error(transparent)]
    Policy(#[from] internvla_model::policy::PolicyError),
    /// A file that cannot be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A bundle that lacks something or is inconsistent.
    #[error("bundle {path}: {msg}")]
    Bundle {
        /// The bundle directory or file.
        path: String,
        /// What is wrong.
        msg: String,
    },
    /// A bundle or episode file or directory that does not exist.
    #[error("{what} {path}: {msg}")]
    NotFound {
        /// "bundle" or "episode".
        what: &'static str,
        /// The directory or file.
        path: String,
        /// What is missing.
        msg: String,
    },
    /// An embodiment file that is malformed or inconsistent.
    #[error("embodiment {origin}: {msg}")]
    Embodiment {
        /// The file (or "bundle default").
        origin: String,
        /// What is wrong.
        msg: String,
    },
    /// An MCAP episode that cannot be read, decoded or aligned as the embodiment's `[mcap]` map
    /// says (names the topic, field or record).
    #[error("episode {path}: {msg}")]
    Episode {
        /// The episode file or directory.
        path: String,
        /// What is wrong.
        msg: String,
    },
    /// stats.json lacks a robot or feature key.
    #[error("stats.json: {0}")]
    Stats(String),
    /// A `[safety]` table or URDF that cannot be used (names the file and joint or link).
    #[error("safety {origin}: {msg}")]
    Safety {
        /// The embodiment or URDF file.
        origin: String,
        /// What is wrong.
        msg: String,
    },
    /// The action service: a transport error, a bad request or reply, a timeout.
    #[error("service {name}: {msg}")]
    Service {
        /// The service name.
        name: String,
        /// What happened.
        msg: String,
    },
    /// The service answered with an error reply: status 4 (the request was malformed: sizes,
    /// dimensions, garbage) or 5 (the policy failed on it).
    #[error("service {name}: {msg} (status {status})")]
    ServiceReply {
        /// The service name.
        name: String,
        /// The reply's status code.
        status: u32,
        /// The reply's message.
        msg: String,
    },
    /// No reply within the client's deadline: the runtime is stalled or gone.
    #[error("service {name}: no reply within {ms} ms: the runtime is stalled or gone (deadline exceeded)")]
    ServiceTimeout {
        /// The service name.
        name: String,
        /// The deadline.
        ms: u128,
    },
    /// An observation that cannot be used (state width, NaN, cameras, control mode).
    #[error("observation: {0}")]
    Observation(String),
}

/// Result with [`RuntimeError`].
pub type Result<T, E = RuntimeError> = std::result::Result<T, E>;

impl RuntimeError {
    pub(crate) fn io(path: &std::path::Path, source: std::io::Error) -> Self {
        RuntimeError::Io {
            path: path.display().to_string(),
            source,
        }
    }
}
