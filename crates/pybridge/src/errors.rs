//! Rust errors as Python exceptions. The classes live in `internvla/_errors.py` so they can
//! derive from both `internvla.Error` and the builtin a caller expects (`ValueError`,
//! `TypeError`, `FileNotFoundError`); each carries the Rust message unchanged.

use internvla_model::policy::PolicyError;
use internvla_runtime::RuntimeError;
use pyo3::prelude::*;
use pyo3::types::PyType;

/// Which `internvla` exception class an error becomes.
#[derive(Clone, Copy, Debug)]
pub enum Kind {
    /// A bad argument value: shape, length, NaN, unknown camera (also a `ValueError`).
    Input,
    /// An argument of the wrong type or dtype (also a `TypeError`).
    InputType,
    /// A bundle, embodiment, statistics or config that is inconsistent (also a `ValueError`).
    Bundle,
    /// A file or directory that does not exist (also a `FileNotFoundError`).
    NotFound,
    /// Anything the model itself refused while running.
    Model,
    /// The action service: no such service, incompatible types, transport failures.
    Service,
    /// The action service did not reply within the client's deadline (also a `TimeoutError`).
    Timeout,
    /// The follower refused a chunk or has no action for a time (also a `LookupError`).
    Follower,
}

impl Kind {
    fn class_name(self) -> &'static str {
        match self {
            Kind::Input => "InputError",
            Kind::InputType => "InputTypeError",
            Kind::Bundle => "BundleError",
            Kind::NotFound => "AssetNotFoundError",
            Kind::Model => "ModelError",
            Kind::Service => "ServiceError",
            Kind::Timeout => "ServiceTimeoutError",
            Kind::Follower => "FollowerError",
        }
    }
}

/// A Python exception of `kind` with `msg`.
pub fn raise(kind: Kind, msg: impl Into<String>) -> PyErr {
    let msg = msg.into();
    Python::attach(|py| {
        let class = py
            .import("internvla._errors")
            .and_then(|m| m.getattr(kind.class_name()))
            .and_then(|c| c.cast_into::<PyType>().map_err(PyErr::from));
        match class {
            Ok(class) => PyErr::from_type(class, msg),
            // The package is broken (the module loaded without its Python half): still say why.
            Err(_) => pyo3::exceptions::PyRuntimeError::new_err(msg),
        }
    })
}

fn model_kind(e: &internvla_model::Error) -> Kind {
    use internvla_model::Error as E;
    match e {
        E::Io { source, .. } if source.kind() == std::io::ErrorKind::NotFound => Kind::NotFound,
        E::Input(_) | E::Shape(_) => Kind::Input,
        E::Config { .. } | E::Load(_) | E::Io { .. } => Kind::Bundle,
        _ => Kind::Model,
    }
}

fn kind_of(e: &RuntimeError) -> Kind {
    match e {
        RuntimeError::Model(m) => model_kind(m),
        RuntimeError::Policy(PolicyError::Model(m)) => model_kind(m),
        RuntimeError::Policy(_) | RuntimeError::Observation(_) => Kind::Input,
        RuntimeError::NotFound { .. } => Kind::NotFound,
        RuntimeError::Io { source, .. } if source.kind() == std::io::ErrorKind::NotFound => {
            Kind::NotFound
        }
        RuntimeError::Episode { .. } => Kind::Input,
        RuntimeError::ServiceReply { status: 4, .. } => Kind::Input,
        RuntimeError::ServiceReply { .. } | RuntimeError::Service { .. } => Kind::Service,
        RuntimeError::ServiceTimeout { .. } => Kind::Timeout,
        RuntimeError::Safety { .. } => Kind::Bundle,
        RuntimeError::Io { .. }
        | RuntimeError::Bundle { .. }
        | RuntimeError::Embodiment { .. }
        | RuntimeError::Stats(_) => Kind::Bundle,
    }
}

/// A runtime error as the matching `internvla` exception.
pub fn runtime(e: RuntimeError) -> PyErr {
    raise(kind_of(&e), e.to_string())
}

/// A model-crate error as the matching `internvla` exception.
pub fn model(e: internvla_model::Error) -> PyErr {
    raise(model_kind(&e), e.to_string())
}

/// A tokenizer / prompt error (always about the input or the tokenizer files).
pub fn tokenize(e: internvla_model::tokenize::TokenizeError) -> PyErr {
    let kind = match &e {
        internvla_model::tokenize::TokenizeError::Io { source, .. }
            if source.kind() == std::io::ErrorKind::NotFound =>
        {
            Kind::NotFound
        }
        _ => Kind::Input,
    };
    raise(kind, e.to_string())
}

/// An image error: about the input, or a missing processor file.
pub fn vision(e: internvla_model::vision::VisionError) -> PyErr {
    let kind = match &e {
        internvla_model::vision::VisionError::Io { source, .. }
            if source.kind() == std::io::ErrorKind::NotFound =>
        {
            Kind::NotFound
        }
        _ => Kind::Input,
    };
    raise(kind, e.to_string())
}
