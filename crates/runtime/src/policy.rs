//! The Policy API: `Policy::load(bundle, options)`, then `policy.infer(&observation)` for each
//! control step. Replay, the live service and Python all go through [`Policy::infer_with`], so
//! what is tested offline is what runs on the robot.
//!
//! One step crosses into the model crate twice (ARCHITECTURE.md, data flow):
//! 1. here: check the observation against the embodiment (cameras → view slots, state width,
//!    finiteness), normalize the state
//! 2. model: [`A15Policy::prepare`] (patches, prompt ids, layout, positions) and
//!    [`A15Policy::sample`] (vision, prefix, expert, Euler steps) → normalized chunk [50, 32]
//! 3. here: un-reorder, unnormalize, delta → absolute, clip → raw actions [50, D], header
//! 4. here: the safety gates of the embodiment's `[safety]` table ([`crate::safety`]): NaN,
//!    URDF joint limits, maximum step, workspace box (FK), observation staleness; a rejected or
//!    stale chunk carries no actions, and every violation is counted in the header

use crate::bundle::Bundle;
use crate::embodiment::Embodiment;
use crate::error::{Result, RuntimeError};
use crate::observation::{ActionChunk, ChunkHeader, Noise, Observation};
use crate::safety::{ChunkStatus, SafetyGates, Violations};
use crate::state_action_map::StateActionMap;
use internvla_model::policy::{
    seeded_noise, A15Options, A15Policy, PolicyInputs, SamplerOptions, Taps, View, MAX_VIEWS,
};
use internvla_model::Tensor;
use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::Instant;

/// How a policy is loaded and run.
#[derive(Clone, Debug, Default)]
pub struct PolicyOptions {
    /// Device, weight storage, rotary rounding, delta-rule evaluation of the model.
    pub model: A15Options,
    /// Step times and foresight reuse.
    pub sampler: SamplerOptions,
    /// Overrides the bundle's embodiment.
    pub embodiment: Option<Embodiment>,
    /// Control rate of the robot (Hz), for the chunk header's dt.
    pub control_hz: Option<f64>,
    /// The robot's URDF for the safety gates; overrides the embodiment's `safety.urdf`.
    pub urdf: Option<PathBuf>,
}

/// A loaded policy: the model and the embodiment's numeric map.
pub struct Policy {
    model: A15Policy,
    map: StateActionMap,
    options: PolicyOptions,
    gates: SafetyGates,
    bundle_hash: String,
    sequence: AtomicU64,
    /// Warnings already printed, so a camera missing from every frame is said once.
    warned: Mutex<BTreeSet<String>>,
}

impl Policy {
    /// Loads a bundle: the model (strict load report, tokenizer, template, preprocessor) and the
    /// embodiment (the options' or the bundle's), checked against the statistics.
    pub fn load(bundle: &Bundle, options: PolicyOptions) -> Result<Self> {
        let embodiment = options
            .embodiment
            .clone()
            .or_else(|| bundle.embodiment.clone())
            .ok_or_else(|| RuntimeError::Bundle {
                path: bundle.dir.display().to_string(),
                msg: format!(
                    "no embodiment: the bundle carries no embodiment.toml and none was given; \
                     `internvla embodiment init --bundle {}` prints a starting one from stats.json",
                    bundle.dir.display()
                ),
            })?;
        let cfg = &bundle.config;
        let map = StateActionMap::new(
            embodiment,
            &bundle.stats,
            cfg.max_state_dim,
            cfg.max_action_dim,
        )?;
        let gates = Self::gates_of(&map, &options)?;
        let (model, _report) =
            A15Policy::load(cfg.clone(), &bundle.vlm, &bundle.weights, options.model)?;
        Ok(Policy::from_model(model, map, options, bundle.hash.clone()).with_gates(gates))
    }

    /// The safety gates of the map's embodiment (`[safety]`), the options' URDF first.
    pub fn gates_of(map: &StateActionMap, options: &PolicyOptions) -> Result<SafetyGates> {
        let emb = &map.embodiment;
        match (&emb.safety, &options.urdf) {
            (None, None) => Ok(SafetyGates::nonfinite_only(map.action_dim)),
            (config, urdf) => SafetyGates::new(
                &config.clone().unwrap_or_default(),
                urdf.as_deref(),
                map.action_dim,
                emb.control_mode,
                options.control_hz,
                &emb.name,
            ),
        }
    }

    /// Replaces the safety gates (a policy made by [`Policy::from_model`] has only the
    /// non-finite gate).
    pub fn with_gates(mut self, gates: SafetyGates) -> Self {
        self.gates = gates;
        self
    }

    /// The safety gates in use.
    pub fn gates(&self) -> &SafetyGates {
        &self.gates
    }

    /// A policy from a loaded model and a numeric map (synthetic weights at real shapes for
    /// benchmarks, tests).
    pub fn from_model(
        model: A15Policy,
        map: StateActionMap,
        options: PolicyOptions,
        bundle_hash: String,
    ) -> Self {
        let gates = SafetyGates::nonfinite_only(map.action_dim);
        Policy {
            model,
            map,
            options,
            gates,
            bundle_hash,
            sequence: AtomicU64::new(0),
            warned: Mutex::new(BTreeSet::new()),
        }
    }

    /// The embodiment in use.
    pub fn embodiment(&self) -> &Embodiment {
        &self.map.embodiment
    }

    /// Raw state width the policy expects.
    pub fn state_dim(&self) -> usize {
        self.map.state_dim
    }

    /// Raw action width it returns.
    pub fn action_dim(&self) -> usize {
        self.map.action_dim
    }

    /// Actions per chunk.
    pub fn horizon(&self) -> usize {
        self.model.config().chunk_size
    }

    /// Actions of a chunk the official policy executes before it replans (`n_action_steps`).
    pub fn executed_horizon(&self) -> usize {
        self.model.config().n_action_steps.clamp(1, self.horizon())
    }

    /// The model-space chunk width (32).
    pub fn model_action_dim(&self) -> usize {
        self.model.config().max_action_dim
    }

    /// Identifies the weights in chunk headers.
    pub fn bundle_hash(&self) -> &str {
        &self.bundle_hash
    }

    /// One control step with noise drawn from seed = the chunk's sequence number.
    pub fn infer(&self, obs: &Observation) -> Result<ActionChunk> {
        let seq = self.sequence.load(Ordering::Relaxed);
        self.infer_with(obs, &Noise::Seed(seq))
    }

    /// The sequence number the next chunk gets (and, in [`Policy::infer`], its seed).
    pub fn next_sequence(&self) -> u64 {
        self.sequence.load(Ordering::Relaxed)
    }

    /// The views of an observation in slot order, checked against the embodiment.
    fn views<'a>(&self, obs: &'a Observation) -> Result<Vec<View<'a>>> {
        let emb = &self.map.embodiment;
        if obs.views.len() > MAX_VIEWS {
            return Err(RuntimeError::Observation(format!(
                "{} views given, the model has {MAX_VIEWS} slots",
                obs.views.len()
            )));
        }
        if obs.views.is_empty() {
            return Err(RuntimeError::Observation(format!(
                "no camera view given; this embodiment has: {}",
                emb.cameras.join(", ")
            )));
        }
        let mut views: Vec<View<'a>> = Vec::with_capacity(obs.views.len());
        for (name, image) in &obs.views {
            let slot = emb.slot_of(name)?;
            if views.iter().any(|v| v.slot == slot) {
                return Err(RuntimeError::Observation(format!(
                    "camera \"{name}\" is given twice"
                )));
            }
            views.push(View { slot, name, image });
        }
        views.sort_by_key(|v| v.slot);
        Ok(views)
    }

    /// The embodiment's cameras the observation lacks: the official code drops missing views and
    /// runs on the others, so this is a warning, not an error.
    fn missing_cameras(&self, obs: &Observation) -> Vec<String> {
        self.map
            .embodiment
            .cameras
            .iter()
            .filter(|c| !obs.views.iter().any(|(name, _)| name == *c))
            .map(|c| format!("camera \"{c}\" is missing: the model runs on fewer views"))
            .collect()
    }

    /// What the model will see of one observation: checks, image patches in slot order, prompt
    /// ids, image layout and positions.
    pub fn prepare(&self, obs: &Observation) -> Result<PolicyInputs> {
        let views = self.views(obs)?;
        let mode = obs.control_mode.unwrap_or(self.map.embodiment.control_mode);
        let state = self.map.prompt_state(&obs.state)?;
        Ok(self.model.prepare(&views, &state, &obs.task, mode)?)
    }

    /// One control step with the given noise.
    pub fn infer_with(&self, obs: &Observation, noise: &Noise) -> Result<ActionChunk> {
        self.infer_with_taps(obs, noise, None)
    }

    /// [`Policy::infer_with`] recording the model's named intermediates (see
    /// [`A15Policy::sample_with_taps`]) for validation against a reference.
    pub fn infer_with_taps(
        &self,
        obs: &Observation,
        noise: &Noise,
        taps: Option<&mut Taps>,
    ) -> Result<ActionChunk> {
        self.infer_gated(obs, noise, taps, None)
    }

    /// [`Policy::infer_with`] for a live caller with a clock: `now_ns` (UNIX-epoch ns, the
    /// clock of the observation's stamp) also arms the staleness gate, before the model runs
    /// and again when the chunk is done.
    pub fn infer_at(&self, obs: &Observation, noise: &Noise, now_ns: u64) -> Result<ActionChunk> {
        self.infer_gated(obs, noise, None, Some(now_ns))
    }

    fn infer_gated(
        &self,
        obs: &Observation,
        noise: &Noise,
        taps: Option<&mut Taps>,
        now_ns: Option<u64>,
    ) -> Result<ActionChunk> {
        let total = Instant::now();
        if let Some(age_ms) = self.gates.too_old(obs.stamp_ns, now_ns) {
            // Checked before anything else: a stale observation is not worth a forward.
            self.map.check_state(&obs.state)?;
            return Ok(self.stale_chunk(obs, age_ms, BTreeMap::new()));
        }
        let device = self.model.device();
        let (chunk, width) = (self.horizon(), self.model_action_dim());
        let noise = match noise {
            Noise::Seed(s) => seeded_noise(*s, chunk, width, &device)?,
            Noise::Injected(v) => {
                if v.len() != chunk * width {
                    return Err(RuntimeError::Observation(format!(
                        "noise has {} values, expected {chunk}×{width}",
                        v.len()
                    )));
                }
                if v.iter().any(|x| !x.is_finite()) {
                    return Err(RuntimeError::Observation(
                        "noise holds NaN or infinite values".into(),
                    ));
                }
                Tensor::from_f32(v.clone(), [chunk, width], &device)?
            }
        };
        // 1.–2. Checks and what the model sees: nothing is computed for a bad observation.
        let clock = Instant::now();
        let inputs = self.prepare(obs)?;
        let preprocess_ms = ms(clock);
        let warnings = self.missing_cameras(obs);
        self.warn_once(&warnings);
        // 2. The model.
        let (actions_model, stages) =
            self.model
                .sample_with_taps(&inputs, &noise, &self.options.sampler, taps)?;
        let actions_model = actions_model.to_vec_f32()?;
        // 3. Back to the robot's space.
        let clock = Instant::now();
        let (mut actions, clipped) = self.map.actions_out_counted(&actions_model, &obs.state)?;
        let post_ms = ms(clock);
        // 4. The safety gates.
        let clock = Instant::now();
        let gate = self.gates.apply(&mut actions, &obs.state);
        let mut timings = BTreeMap::from([
            ("preprocess".to_string(), preprocess_ms),
            ("vision".to_string(), stages.vision_ms),
            ("prefix".to_string(), stages.prefix_ms),
            ("foresight".to_string(), stages.foresight_ms),
            ("post".to_string(), post_ms),
            ("safety".to_string(), ms(clock)),
        ]);
        for (k, step) in stages.step_ms.iter().enumerate() {
            timings.insert(format!("step_{k}"), *step);
        }
        timings.insert("total".into(), ms(total));
        let now_ns = now_ns.map(|t| t + (total.elapsed().as_nanos() as u64));
        if let Some(age_ms) = self.gates.too_old(obs.stamp_ns, now_ns) {
            // The observation aged past the limit while the model ran.
            return Ok(self.stale_chunk(obs, age_ms, timings));
        }
        let mut warnings = warnings;
        warnings.extend(gate.reasons.iter().map(|r| format!("safety: {r}")));
        if !gate.status.has_actions() {
            actions.clear();
        }
        let sequence = self.sequence.fetch_add(1, Ordering::Relaxed);
        Ok(ActionChunk {
            actions,
            action_dim: self.map.action_dim,
            actions_model,
            model_action_dim: width,
            header: ChunkHeader {
                sequence,
                observation_stamp_ns: obs.stamp_ns,
                dt: self
                    .options
                    .control_hz
                    .map(|hz| 1.0 / hz)
                    .or(self.gates.dt()),
                horizon: chunk,
                bundle_hash: self.bundle_hash.clone(),
                timings_ms: timings,
                clipped,
                warnings,
                status: gate.status,
                violations: gate.violations,
                end_effector: gate.end_effector,
            },
        })
    }

    /// A chunk without actions for an observation older than the staleness limit.
    fn stale_chunk(
        &self,
        obs: &Observation,
        age_ms: f64,
        timings_ms: BTreeMap<String, f64>,
    ) -> ActionChunk {
        let sequence = self.sequence.fetch_add(1, Ordering::Relaxed);
        ActionChunk {
            actions: Vec::new(),
            action_dim: self.map.action_dim,
            actions_model: Vec::new(),
            model_action_dim: self.model_action_dim(),
            header: ChunkHeader {
                sequence,
                observation_stamp_ns: obs.stamp_ns,
                dt: self
                    .options
                    .control_hz
                    .map(|hz| 1.0 / hz)
                    .or(self.gates.dt()),
                horizon: self.horizon(),
                bundle_hash: self.bundle_hash.clone(),
                timings_ms,
                clipped: 0,
                warnings: vec![format!(
                    "safety: the observation is {age_ms:.1} ms old, over safety.max_age_ms"
                )],
                status: ChunkStatus::Stale,
                violations: Violations {
                    staleness: 1,
                    ..Default::default()
                },
                end_effector: None,
            },
        }
    }

    fn warn_once(&self, warnings: &[String]) {
        if warnings.is_empty() {
            return;
        }
        // A poisoned lock only means another thread panicked mid-insert; the set is still usable.
        let mut warned = self.warned.lock().unwrap_or_else(|p| p.into_inner());
        for w in warnings {
            if warned.insert(w.clone()) {
                eprintln!("internvla: warning: {w}");
            }
        }
    }
}

fn ms(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1e3
}
