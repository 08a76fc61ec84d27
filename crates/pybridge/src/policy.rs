//! `internvla.Policy` and `internvla.ActionChunk`: the runtime's [`Policy`](RtPolicy) from
//! Python. `infer` runs exactly the path the CLI, replay and service run.

use crate::arrays::{
    dict, float_array, rgb_image, seed as seed_arg, text, to_numpy_f32, to_numpy_i64,
};
use crate::errors::{raise, runtime, Kind};
use internvla_model::policy::{
    A15Options, ForesightMode, RgbImage, SamplerOptions, Taps, TimeSchedule, WeightDTypePolicy,
};
use internvla_model::{Device, Tensor};
use internvla_runtime::{
    Bundle, Embodiment, Noise, Observation, Policy as RtPolicy, PolicyOptions,
};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use std::path::PathBuf;

/// A loaded InternVLA-A1.5 policy (bundle weights, tokenizer, embodiment). Thread-safe: Python
/// threads may call `infer` on one policy concurrently; the GIL is released while it runs.
#[pyclass(frozen, module = "internvla")]
pub struct Policy {
    inner: RtPolicy,
    bundle_dir: PathBuf,
}

/// One action chunk: `actions` [horizon, D] float32 in the robot's space (post-processed and
/// gated; [0, D] when the status is stale or rejected), `actions_model` [horizon, 32]
/// normalized model output, `header` a dict (sequence, observation_stamp_ns, dt, horizon,
/// bundle_hash, timings_ms, clipped, warnings, status, violations, end_effector; a service reply
/// adds request_id, t0_ns, t_ready_ns, dt_ns, transport_only).
#[pyclass(frozen, module = "internvla")]
pub struct ActionChunk {
    #[pyo3(get)]
    pub(crate) actions: Py<PyAny>,
    #[pyo3(get)]
    pub(crate) actions_model: Py<PyAny>,
    #[pyo3(get)]
    pub(crate) header: Py<PyAny>,
}

#[pymethods]
impl ActionChunk {
    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        let shape = self.actions.bind(py).getattr("shape")?.repr()?.to_string();
        let seq = self
            .header
            .bind(py)
            .get_item("sequence")?
            .repr()?
            .to_string();
        Ok(format!("ActionChunk(actions{shape}, sequence={seq})"))
    }
}

fn option(what: &str, value: &str, known: &[&str]) -> PyResult<usize> {
    known.iter().position(|k| *k == value).ok_or_else(|| {
        raise(
            Kind::Input,
            format!("{what}=\"{value}\" is not one of {}", known.join(", ")),
        )
    })
}

/// The observation of one call: images by camera name, raw state, task.
pub(crate) fn observation(
    images: &Bound<'_, PyAny>,
    state: &Bound<'_, PyAny>,
    task: &Bound<'_, PyAny>,
    stamp_ns: Option<u64>,
) -> PyResult<Observation> {
    let images = dict(images, "images")?;
    let task = text(task, "task")?;
    let mut views = Vec::with_capacity(images.len());
    for (name, image) in images.iter() {
        let name: String = name.extract().map_err(|_| {
            raise(
                Kind::InputType,
                "images must map camera names (str) to arrays",
            )
        })?;
        let what = format!("images[\"{name}\"]");
        let (h, w, data) = rgb_image(&image, &what)?;
        let frame = RgbImage::new(name.clone(), h, w, data).map_err(crate::errors::vision)?;
        views.push((name, frame));
    }
    let (_, state) = float_array(state, "state", 1)?;
    Ok(Observation {
        views,
        state,
        task,
        control_mode: None,
        stamp_ns,
    })
}

pub(crate) fn noise_shape_arg(
    want: [usize; 2],
    noise: Option<&Bound<'_, PyAny>>,
    seed: Option<&Bound<'_, PyAny>>,
) -> PyResult<Option<Noise>> {
    match (noise, seed_arg(seed)?) {
        (Some(_), Some(_)) => Err(raise(Kind::Input, "give noise or seed, not both")),
        (Some(n), None) => {
            let (shape, values) = float_array(n, "noise", 2)?;
            if shape != want {
                return Err(raise(
                    Kind::Input,
                    format!("noise must be {want:?}, got shape {shape:?}"),
                ));
            }
            Ok(Some(Noise::Injected(values)))
        }
        (None, Some(s)) => Ok(Some(Noise::Seed(s))),
        (None, None) => Ok(None),
    }
}

fn tensor_to_numpy<'py>(py: Python<'py>, t: &Tensor) -> PyResult<Bound<'py, PyAny>> {
    let data = t.to_vec_f32().map_err(crate::errors::model)?;
    to_numpy_f32(py, data, t.dims())
}

/// A runtime chunk as the Python `ActionChunk`; the header dict is built here, not through JSON
/// (that cost ~0.2 ms a call). `extra` adds what only a service reply carries.
pub(crate) fn chunk_to_py(
    py: Python<'_>,
    chunk: internvla_runtime::ActionChunk,
    extra: Option<&Bound<'_, PyDict>>,
) -> PyResult<ActionChunk> {
    let h = &chunk.header;
    let header = PyDict::new(py);
    header.set_item("sequence", h.sequence)?;
    header.set_item("observation_stamp_ns", h.observation_stamp_ns)?;
    header.set_item("dt", h.dt)?;
    header.set_item("horizon", h.horizon)?;
    header.set_item("bundle_hash", &h.bundle_hash)?;
    let timings = PyDict::new(py);
    for (stage, ms) in &h.timings_ms {
        timings.set_item(stage, ms)?;
    }
    header.set_item("timings_ms", timings)?;
    header.set_item("clipped", h.clipped)?;
    header.set_item("warnings", &h.warnings)?;
    header.set_item("status", h.status.as_str())?;
    let violations = PyDict::new(py);
    for (gate, n) in internvla_runtime::Violations::NAMES
        .iter()
        .zip(h.violations.to_array())
    {
        violations.set_item(gate, n)?;
    }
    header.set_item("violations", violations)?;
    header.set_item("end_effector", h.end_effector.map(|p| p.to_vec()))?;
    if let Some(extra) = extra {
        header.update(extra.as_mapping())?;
    }
    // Stale and rejected chunks carry no actions: [0, D].
    let rows = chunk.actions.len() / chunk.action_dim.max(1);
    let model_rows = chunk.actions_model.len() / chunk.model_action_dim.max(1);
    Ok(ActionChunk {
        actions: to_numpy_f32(py, chunk.actions, &[rows, chunk.action_dim])?.unbind(),
        actions_model: to_numpy_f32(
            py,
            chunk.actions_model,
            &[model_rows, chunk.model_action_dim],
        )?
        .unbind(),
        header: header.into_any().unbind(),
    })
}

fn noise_arg(
    policy: &RtPolicy,
    noise: Option<&Bound<'_, PyAny>>,
    seed: Option<&Bound<'_, PyAny>>,
) -> PyResult<Option<Noise>> {
    noise_shape_arg([policy.horizon(), policy.model_action_dim()], noise, seed)
}

impl Policy {
    fn chunk(
        &self,
        py: Python<'_>,
        chunk: internvla_runtime::ActionChunk,
    ) -> PyResult<ActionChunk> {
        chunk_to_py(py, chunk, None)
    }
}

#[pymethods]
impl Policy {
    /// Loads a policy bundle (config.json, model.safetensors, stats.json, VLM assets in `vlm/` or
    /// `vlm=`, embodiment.toml or `embodiment=`). precision: "f32", "bf16" (bf16-stored
    /// matrices, f32 compute) or "bf16-fast" (bf16 weights and Linear products, f32
    /// accumulation; AMX-BF16 / AVX-512-BF16 where the CPU has them); schedule: "accumulated" or
    /// "exact"; foresight: "cached" or "recompute"; device: "cpu" or "wgpu"; urdf: the robot's
    /// URDF for the safety gates (overrides the embodiment's `safety.urdf`).
    #[staticmethod]
    #[pyo3(signature = (bundle, *, vlm=None, embodiment=None, precision="f32", schedule="accumulated", foresight="cached", device="cpu", urdf=None))]
    #[allow(clippy::too_many_arguments)]
    fn load(
        py: Python<'_>,
        bundle: PathBuf,
        vlm: Option<PathBuf>,
        embodiment: Option<PathBuf>,
        precision: &str,
        schedule: &str,
        foresight: &str,
        device: &str,
        urdf: Option<PathBuf>,
    ) -> PyResult<Policy> {
        let dtype = [
            WeightDTypePolicy::F32,
            WeightDTypePolicy::KeepBf16Matrices,
            WeightDTypePolicy::Bf16Fast,
        ][option("precision", precision, &["f32", "bf16", "bf16-fast"])?];
        let schedule = [TimeSchedule::Accumulated, TimeSchedule::Exact]
            [option("schedule", schedule, &["accumulated", "exact"])?];
        let foresight = [ForesightMode::Cached, ForesightMode::Recompute]
            [option("foresight", foresight, &["cached", "recompute"])?];
        let device =
            Device::parse(device).map_err(|e| raise(Kind::Input, format!("device: {e}")))?;
        let inner = py
            .detach(|| {
                let embodiment = embodiment
                    .as_deref()
                    .map(Embodiment::from_path)
                    .transpose()?;
                let bundle = Bundle::open(&bundle, vlm.as_deref())?;
                let options = PolicyOptions {
                    model: A15Options {
                        device,
                        dtype,
                        ..Default::default()
                    },
                    sampler: SamplerOptions {
                        schedule,
                        foresight,
                    },
                    embodiment,
                    control_hz: None,
                    urdf,
                };
                RtPolicy::load(&bundle, options)
            })
            .map_err(runtime)?;
        Ok(Policy {
            inner,
            bundle_dir: bundle,
        })
    }

    /// One action chunk. `images`: camera name → uint8 [H, W, 3] RGB (any subset of the
    /// embodiment's cameras); `state`: the raw robot state, 1-D float; `noise`: [50, 32] float
    /// initial noise, or `seed` (same seed, same chunk); with neither, the seed is the chunk's
    /// sequence number. `stamp_ns` is copied into the header.
    #[pyo3(signature = (images, state, task, *, noise=None, seed=None, stamp_ns=None))]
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
        let obs = observation(images, state, task, stamp_ns)?;
        let noise = noise_arg(&self.inner, noise, seed)?;
        let chunk = py
            .detach(|| match &noise {
                Some(n) => self.inner.infer_with(&obs, n),
                None => self.inner.infer(&obs),
            })
            .map_err(runtime)?;
        self.chunk(py, chunk)
    }

    /// What the model sees of one observation: `ids` (int64 [L]), `pixel_values` (one float32
    /// [rows, patch_dim] per view, slot order), `grid_thw`, `positions` (int64 [3, L]),
    /// `image_blocks` ((start, length) of each view's pad run), `state` (the normalized, padded
    /// state the bins were made from), `slots`.
    fn prepare<'py>(
        &self,
        py: Python<'py>,
        images: &Bound<'py, PyAny>,
        state: &Bound<'py, PyAny>,
        task: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let obs = observation(images, state, task, None)?;
        let inputs = py.detach(|| self.inner.prepare(&obs)).map_err(runtime)?;
        let out = PyDict::new(py);
        let n = inputs.ids.len();
        let ids: Vec<i64> = inputs.ids.iter().map(|&i| i64::from(i)).collect();
        out.set_item("ids", to_numpy_i64(py, ids, &[n])?)?;
        let pixels = PyList::empty(py);
        let grids = PyList::empty(py);
        for p in inputs.patches {
            grids.append(p.grid_thw.to_vec())?;
            let rows = p.rows();
            pixels.append(to_numpy_f32(py, p.pixel_values, &[rows, p.patch_dim])?)?;
        }
        out.set_item("pixel_values", pixels)?;
        out.set_item("grid_thw", grids)?;
        let positions = inputs.positions;
        let pos = [positions.t, positions.h, positions.w].concat();
        out.set_item("positions", to_numpy_i64(py, pos, &[3, n])?)?;
        out.set_item("image_blocks", inputs.layout.blocks)?;
        let width = inputs.state.len();
        out.set_item("state", to_numpy_f32(py, inputs.state, &[width])?)?;
        out.set_item("slots", inputs.slots)?;
        Ok(out)
    }

    /// Named intermediates of one step, as float32 arrays: `vision.*` (tower), `layer.N` and
    /// `norm` (VLM prefix), `prefix.kv.N.key` / `.value` ([P, kv_heads, head_dim] per
    /// full-attention layer), `suffix.foresight`, and per step k `step.k.t`, `step.k.x`,
    /// `step.k.time_embedding`, `step.k.action_tokens` (the suffix embedding), `step.k.velocity`;
    /// plus `actions.model` and `actions.output`.
    #[pyo3(signature = (images, state, task, *, noise=None, seed=None))]
    fn taps<'py>(
        &self,
        py: Python<'py>,
        images: &Bound<'py, PyAny>,
        state: &Bound<'py, PyAny>,
        task: &Bound<'py, PyAny>,
        noise: Option<&Bound<'py, PyAny>>,
        seed: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let obs = observation(images, state, task, None)?;
        // Without noise or seed, seed 0 (not the sequence number `infer` uses): taps are for
        // comparing against a reference, which needs to know the noise.
        let noise = noise_arg(&self.inner, noise, seed)?.unwrap_or(Noise::Seed(0));
        let mut taps = Taps::default();
        let chunk = py
            .detach(|| self.inner.infer_with_taps(&obs, &noise, Some(&mut taps)))
            .map_err(runtime)?;
        let out = PyDict::new(py);
        for (name, tensor) in &taps.entries {
            out.set_item(name, tensor_to_numpy(py, tensor)?)?;
        }
        let h = chunk.header.horizon;
        out.set_item(
            "actions.model",
            to_numpy_f32(py, chunk.actions_model, &[h, chunk.model_action_dim])?,
        )?;
        out.set_item(
            "actions.output",
            to_numpy_f32(py, chunk.actions, &[h, chunk.action_dim])?,
        )?;
        Ok(out)
    }

    /// Replays one MCAP episode through this loaded policy, as `internvla.replay` does with a
    /// bundle (same outputs and metrics), without loading it again. Its embodiment must carry
    /// the `[mcap]` map.
    #[pyo3(signature = (episode, *, out=None, every=None, seed=None))]
    fn replay<'py>(
        &self,
        py: Python<'py>,
        episode: PathBuf,
        out: Option<PathBuf>,
        every: Option<usize>,
        seed: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let options = replay_options(out, every, seed)?;
        let report = py
            .detach(|| {
                internvla_runtime::episode::replay(&self.inner, &episode, &options, &mut |_, _| {})
            })
            .map_err(runtime)?;
        report_dict(py, report)
    }

    /// Raw state width the policy expects.
    #[getter]
    fn state_dim(&self) -> usize {
        self.inner.state_dim()
    }

    /// Raw action width it returns.
    #[getter]
    fn action_dim(&self) -> usize {
        self.inner.action_dim()
    }

    /// Actions per chunk.
    #[getter]
    fn horizon(&self) -> usize {
        self.inner.horizon()
    }

    /// The embodiment's camera names, in slot order.
    #[getter]
    fn cameras(&self) -> Vec<String> {
        self.inner.embodiment().cameras.clone()
    }

    /// Identifies the weights (as in every chunk header).
    #[getter]
    fn bundle_hash(&self) -> String {
        self.inner.bundle_hash().to_string()
    }

    fn __repr__(&self) -> String {
        format!(
            "Policy({}, embodiment={}, state_dim={}, action_dim={})",
            self.bundle_dir.display(),
            self.inner.embodiment().name,
            self.inner.state_dim(),
            self.inner.action_dim()
        )
    }
}

/// Replays one MCAP episode (a `.mcap` file or a rosbag2 directory) through a policy bundle,
/// exactly as `internvla infer EPISODE --bundle BUNDLE` does (same alignment, seeds, outputs and
/// metrics): writes `out` (default `STEM.internvla.mcap` in the current directory), its
/// `.metrics.json` and `.png`, and returns {"out", "metrics_path", "plot_path", "metrics"}.
/// `embodiment` must carry the `[mcap]` map (default: the bundle's). The GIL is released.
#[pyfunction]
#[pyo3(signature = (episode, bundle, *, embodiment=None, out=None, every=None, seed=None, vlm=None))]
#[allow(clippy::too_many_arguments)] // the Python signature
pub fn replay<'py>(
    py: Python<'py>,
    episode: PathBuf,
    bundle: PathBuf,
    embodiment: Option<PathBuf>,
    out: Option<PathBuf>,
    every: Option<usize>,
    seed: Option<&Bound<'py, PyAny>>,
    vlm: Option<PathBuf>,
) -> PyResult<Bound<'py, PyDict>> {
    let options = replay_options(out, every, seed)?;
    let report = py
        .detach(
            || -> internvla_runtime::Result<internvla_runtime::episode::ReplayReport> {
                let embodiment = embodiment
                    .as_deref()
                    .map(Embodiment::from_path)
                    .transpose()?;
                let bundle = Bundle::open(&bundle, vlm.as_deref())?;
                let policy_options = PolicyOptions {
                    embodiment,
                    ..Default::default()
                };
                let policy = RtPolicy::load(&bundle, policy_options)?;
                internvla_runtime::episode::replay(&policy, &episode, &options, &mut |_, _| {})
            },
        )
        .map_err(runtime)?;
    report_dict(py, report)
}

fn replay_options(
    out: Option<PathBuf>,
    every: Option<usize>,
    seed: Option<&Bound<'_, PyAny>>,
) -> PyResult<internvla_runtime::episode::ReplayOptions> {
    if every == Some(0) {
        return Err(raise(Kind::Input, "every must be at least 1"));
    }
    Ok(internvla_runtime::episode::ReplayOptions {
        every,
        seed: seed_arg(seed)?.unwrap_or(0),
        out,
        dump_observations: None,
    })
}

/// A replay report as {"out", "metrics_path", "plot_path", "metrics"}.
fn report_dict(
    py: Python<'_>,
    report: internvla_runtime::episode::ReplayReport,
) -> PyResult<Bound<'_, PyDict>> {
    let metrics = serde_json::to_string(&report.metrics)
        .map_err(|e| raise(Kind::Model, format!("metrics: {e}")))?;
    let out = PyDict::new(py);
    out.set_item("out", report.out)?;
    out.set_item("metrics_path", report.metrics_path)?;
    out.set_item("plot_path", report.plot_path)?;
    out.set_item(
        "metrics",
        py.import("json")?.call_method1("loads", (metrics,))?,
    )?;
    Ok(out)
}
