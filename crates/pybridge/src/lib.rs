//! `internvla._native`: the Python face of the runtime (pyo3 + numpy). The package
//! `internvla` (python/internvla) re-exports these classes and defines the exception types.
//!
//! - [`policy`]: `Policy` (load, infer, prepare, taps) and `ActionChunk`
//! - [`service`]: `ServiceClient` (infer, publish, latest) and `Follower`
//! - [`text`]: `Qwen35` logits, `PromptBuilder`, `state_bins`, `FastTokenizer`
//! - [`arrays`]: numpy arguments checked and read once, errors naming the argument
//! - [`errors`]: Rust errors → `internvla.Error` subclasses carrying the Rust message
//!
//! The GIL is released while a model runs (`Python::detach`); every class is `frozen` and
//! `Sync`, so Python threads may share one policy.

mod arrays;
mod errors;
mod policy;
mod service;
mod text;

use pyo3::prelude::*;

/// The same allocator as the CLI, so the module's timings are the CLI's.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_class::<policy::Policy>()?;
    m.add_class::<policy::ActionChunk>()?;
    m.add_class::<service::ServiceClient>()?;
    m.add_class::<service::Follower>()?;
    m.add_class::<text::Qwen35>()?;
    m.add_class::<text::PromptBuilder>()?;
    m.add_class::<text::FastTokenizer>()?;
    m.add_function(wrap_pyfunction!(text::state_bins, m)?)?;
    m.add_function(wrap_pyfunction!(policy::replay, m)?)?;
    Ok(())
}
