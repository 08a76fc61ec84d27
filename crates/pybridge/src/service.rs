//! `internvla.ServiceClient` and `internvla.Follower`: the Rust client of `internvla serve` and
//! the action follower, from Python. `ServiceClient.infer` returns the same `ActionChunk` as
//! `Policy.infer` (the header adds the wire's request_id, t0_ns, t_ready_ns, dt_ns and
//! transport_only); the GIL is released while a request waits.

use crate::arrays::float_array;
use crate::errors::{raise, runtime, Kind};
use crate::policy::{chunk_to_py, observation, ActionChunk};
use internvla_runtime::service::{self, Follower as RtFollower, Plan, WireChunk};
use internvla_runtime::Noise;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::sync::Mutex;
use std::time::Duration;

/// A connection to `internvla serve --name NAME`. `timeout_ms` is the deadline of each `infer`:
/// a stalled or dead runtime raises `ServiceTimeoutError` after it.
#[pyclass(frozen, module = "internvla")]
pub struct ServiceClient {
    inner: service::ServiceClient,
}

fn noise_of(
    noise: Option<&Bound<'_, PyAny>>,
    seed: Option<&Bound<'_, PyAny>>,
) -> PyResult<Option<Noise>> {
    match (noise, crate::arrays::seed(seed)?) {
        (Some(_), Some(_)) => Err(raise(Kind::Input, "give noise or seed, not both")),
        // The service checks the shape against its policy ([horizon, 32]).
        (Some(n), None) => Ok(Some(Noise::Injected(float_array(n, "noise", 2)?.1))),
        (None, Some(s)) => Ok(Some(Noise::Seed(s))),
        (None, None) => Ok(None),
    }
}

/// The observation (stamped now unless `stamp_ns` is given, which arms the service's staleness
/// gate) and noise of one `infer` or `publish` call.
fn request(
    images: &Bound<'_, PyAny>,
    state: &Bound<'_, PyAny>,
    task: &Bound<'_, PyAny>,
    noise: Option<&Bound<'_, PyAny>>,
    seed: Option<&Bound<'_, PyAny>>,
    stamp_ns: Option<u64>,
) -> PyResult<(internvla_runtime::Observation, Option<Noise>)> {
    let stamp = Some(stamp_ns.unwrap_or_else(service::now_ns));
    Ok((
        observation(images, state, task, stamp)?,
        noise_of(noise, seed)?,
    ))
}

fn wire_to_py(py: Python<'_>, c: WireChunk) -> PyResult<ActionChunk> {
    let extra = PyDict::new(py);
    extra.set_item("request_id", c.request_id)?;
    extra.set_item("t0_ns", c.t0_ns)?;
    extra.set_item("t_ready_ns", c.t_ready_ns)?;
    extra.set_item("dt_ns", c.dt_ns)?;
    extra.set_item("transport_only", c.transport_only())?;
    chunk_to_py(py, c.chunk, Some(&extra))
}

#[pymethods]
impl ServiceClient {
    #[new]
    #[pyo3(signature = (name, *, timeout_ms=1000))]
    fn new(py: Python<'_>, name: String, timeout_ms: u64) -> PyResult<Self> {
        let inner = py
            .detach(|| service::ServiceClient::connect(&name, Duration::from_millis(timeout_ms)))
            .map_err(runtime)?;
        Ok(ServiceClient { inner })
    }

    /// One chunk for one observation, as `Policy.infer` (`images`: camera name → uint8
    /// [H, W, 3]; `state`: raw state; `noise` [horizon, 32] or `seed`; `stamp_ns`: capture
    /// time, UNIX ns, which arms the service's staleness gate; default now).
    #[pyo3(signature = (images, state, task, noise=None, seed=None, *, stamp_ns=None))]
    #[allow(clippy::too_many_arguments)] // the Python signature
    fn infer(
        &self,
        py: Python<'_>,
        images: &Bound<'_, PyAny>,
        state: &Bound<'_, PyAny>,
        task: &Bound<'_, PyAny>,
        noise: Option<&Bound<'_, PyAny>>,
        seed: Option<&Bound<'_, PyAny>>,
        stamp_ns: Option<u64>,
    ) -> PyResult<ActionChunk> {
        let (obs, noise) = request(images, state, task, noise, seed, stamp_ns)?;
        let chunk = py
            .detach(|| self.inner.infer(&obs, noise.as_ref()))
            .map_err(runtime)?;
        wire_to_py(py, chunk)
    }

    /// Publishes an observation for the asynchronous path (never waits for the policy);
    /// returns its request id, which the chunk answering it carries.
    #[pyo3(signature = (images, state, task, noise=None, seed=None, *, stamp_ns=None))]
    #[allow(clippy::too_many_arguments)] // the Python signature
    fn publish(
        &self,
        py: Python<'_>,
        images: &Bound<'_, PyAny>,
        state: &Bound<'_, PyAny>,
        task: &Bound<'_, PyAny>,
        noise: Option<&Bound<'_, PyAny>>,
        seed: Option<&Bound<'_, PyAny>>,
        stamp_ns: Option<u64>,
    ) -> PyResult<u64> {
        let (obs, noise) = request(images, state, task, noise, seed, stamp_ns)?;
        py.detach(|| self.inner.publish(&obs, noise.as_ref()))
            .map_err(runtime)
    }

    /// The newest published chunk if it is newer than the last one returned, else None;
    /// waits up to `wait_ms` for the service's chunk_ready event.
    #[pyo3(signature = (wait_ms=0))]
    fn latest(&self, py: Python<'_>, wait_ms: u64) -> PyResult<Option<ActionChunk>> {
        let c = py
            .detach(|| self.inner.latest(Duration::from_millis(wait_ms)))
            .map_err(runtime)?;
        c.map(|c| wire_to_py(py, c)).transpose()
    }

    /// The service name.
    #[getter]
    fn name(&self) -> String {
        self.inner.name().to_string()
    }

    fn __repr__(&self) -> String {
        format!("ServiceClient({:?})", self.inner.name())
    }
}

/// Follows action chunks in time: `action(now_ns)` = chunk[(now − t0)/dt], elapsed steps
/// skipped; `push` refuses stale, older and empty chunks and cross-fades a new chunk into the
/// running one over `overlap` steps (linear).
#[pyclass(frozen, module = "internvla")]
pub struct Follower {
    inner: Mutex<RtFollower>,
}

fn header_u64(h: &Bound<'_, PyDict>, key: &str) -> PyResult<Option<u64>> {
    match h.get_item(key)? {
        Some(v) if !v.is_none() => Ok(Some(v.extract()?)),
        _ => Ok(None),
    }
}

#[pymethods]
impl Follower {
    #[new]
    #[pyo3(signature = (overlap=0, *, max_age_ms=None))]
    fn new(overlap: usize, max_age_ms: Option<f64>) -> PyResult<Self> {
        if max_age_ms.is_some_and(|m| m.is_nan() || m < 0.0) {
            return Err(raise(Kind::Input, "max_age_ms must be a number ≥ 0"));
        }
        Ok(Follower {
            inner: Mutex::new(RtFollower::new(
                overlap,
                max_age_ms.map(|m| (m * 1e6) as u64),
            )),
        })
    }

    /// Offers a chunk (from `Policy.infer` or a `ServiceClient`) at `now_ns` (default now):
    /// t0 = header t0_ns or observation_stamp_ns, dt from header dt. Raises `FollowerError`
    /// when it is refused; the running chunk stays.
    #[pyo3(signature = (chunk, now_ns=None))]
    fn push(&self, py: Python<'_>, chunk: &ActionChunk, now_ns: Option<u64>) -> PyResult<()> {
        let header = chunk.header.bind(py).cast::<PyDict>()?.clone();
        let t0 = match header_u64(&header, "t0_ns")? {
            Some(t) if t > 0 => t,
            _ => header_u64(&header, "observation_stamp_ns")?.ok_or_else(|| {
                raise(
                    Kind::Follower,
                    "chunk refused: its header has no observation stamp (t0)",
                )
            })?,
        };
        let dt: Option<f64> = header.get_item("dt")?.and_then(|v| v.extract().ok());
        let (shape, actions) = float_array(chunk.actions.bind(py), "chunk.actions", 2)?;
        let dim = shape[1];
        let plan = Plan {
            t0_ns: t0,
            dt_ns: dt.map_or(0, |d| (d * 1e9).round() as u64),
            actions,
            dim,
        };
        let mut f = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        f.push(plan, now_ns.unwrap_or_else(service::now_ns))
            .map_err(|e| raise(Kind::Follower, e.to_string()))
    }

    /// The action for `now_ns` (UNIX ns, the clock of the stamps) as float32 [D]; raises
    /// `FollowerError` before the first chunk and past the running chunk's last step.
    fn action<'py>(&self, py: Python<'py>, now_ns: u64) -> PyResult<Bound<'py, PyAny>> {
        let f = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        let a = f
            .action(now_ns)
            .map_err(|e| raise(Kind::Follower, e.to_string()))?;
        let n = a.len();
        crate::arrays::to_numpy_f32(py, a, &[n])
    }
}
