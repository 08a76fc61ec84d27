//! Observations and chunks to and from their wire form ([`super::wire`]). Decoding checks
//! everything a peer controls (magic, counts, sizes, UTF-8, the exact payload length) and says
//! which field is wrong; it never trusts a length it has not checked against the payload.

use super::wire::*;
use crate::observation::{ActionChunk, ChunkHeader as RtHeader, Noise, Observation};
use crate::safety::{ChunkStatus, Violations};
use internvla_model::policy::RgbImage;
use std::collections::BTreeMap;

/// Largest view side a request may declare.
pub const MAX_VIEW_SIDE: u32 = 4096;
/// Largest task a request may carry (bytes).
pub const MAX_TASK_BYTES: u32 = 16 * 1024;

/// What a request asks for: the observation and its noise (None: seed = chunk sequence).
pub struct Request {
    /// The observation.
    pub observation: Observation,
    /// The noise, when the request gives a seed or noise values.
    pub noise: Option<Noise>,
}

/// The header and payload bytes of an observation, for a client to send.
pub fn encode_observation(
    obs: &Observation,
    noise: Option<&Noise>,
    request_id: u64,
) -> Result<(ObservationHeader, Vec<u8>), String> {
    let mut h = ObservationHeader::new();
    h.request_id = request_id;
    h.stamp_ns = obs.stamp_ns.unwrap_or(0);
    if obs.views.len() > MAX_VIEWS || obs.views.is_empty() {
        return Err(format!(
            "{} views given, the service takes 1 to {MAX_VIEWS}",
            obs.views.len()
        ));
    }
    if obs.state.len() > MAX_STATE {
        return Err(format!(
            "state has {} values, the wire holds at most {MAX_STATE}",
            obs.state.len()
        ));
    }
    let mut payload = Vec::new();
    for (slot, (name, image)) in obs.views.iter().enumerate() {
        if name.len() > CAMERA_NAME_BYTES || name.as_bytes().contains(&0) {
            return Err(format!(
                "camera name \"{name}\" is longer than {CAMERA_NAME_BYTES} bytes or holds NUL"
            ));
        }
        let v = &mut h.views[slot];
        put_str(&mut v.name, name);
        v.height = image.height() as u32;
        v.width = image.width() as u32;
        payload.extend_from_slice(image.data());
    }
    h.view_count = obs.views.len() as u32;
    h.state_len = obs.state.len() as u32;
    h.state[..obs.state.len()].copy_from_slice(&obs.state);
    h.task_len = obs.task.len() as u32;
    payload.extend_from_slice(obs.task.as_bytes());
    match noise {
        Some(Noise::Seed(s)) => {
            h.flags |= OBS_FLAG_SEED;
            h.seed = *s;
        }
        Some(Noise::Injected(v)) => {
            h.flags |= OBS_FLAG_NOISE;
            h.noise_len = v.len() as u32;
            for x in v {
                payload.extend_from_slice(&x.to_le_bytes());
            }
        }
        None => {}
    }
    Ok((h, payload))
}

/// Checks and decodes an observation from the wire; the error names the field.
pub fn decode_observation(h: &ObservationHeader, payload: &[u8]) -> Result<Request, String> {
    if h.magic != MAGIC || h.version != WIRE_VERSION {
        return Err(format!(
            "not an internvla observation: magic {:#010x} version {} (expected {MAGIC:#010x} version {WIRE_VERSION})",
            h.magic, h.version
        ));
    }
    let views = h.view_count as usize;
    if views == 0 || views > MAX_VIEWS {
        return Err(format!("view_count is {views}, expected 1 to {MAX_VIEWS}"));
    }
    if h.state_len as usize > MAX_STATE {
        return Err(format!("state_len is {}, at most {MAX_STATE}", h.state_len));
    }
    if h.task_len > MAX_TASK_BYTES {
        return Err(format!(
            "task_len is {}, at most {MAX_TASK_BYTES}",
            h.task_len
        ));
    }
    let noise_given = h.flags & OBS_FLAG_NOISE != 0;
    if noise_given != (h.noise_len > 0) || h.flags & !(OBS_FLAG_SEED | OBS_FLAG_NOISE) != 0 {
        return Err(format!(
            "flags {:#x} and noise_len {} disagree (noise values need OBS_FLAG_NOISE, unknown flags are refused)",
            h.flags, h.noise_len
        ));
    }
    if noise_given && h.flags & OBS_FLAG_SEED != 0 {
        return Err("give noise or a seed, not both".into());
    }
    let mut expected: u64 = 0;
    for (slot, v) in h.views[..views].iter().enumerate() {
        if v.height == 0 || v.width == 0 || v.height > MAX_VIEW_SIDE || v.width > MAX_VIEW_SIDE {
            return Err(format!(
                "views[{slot}] is {}×{}, each side must be 1 to {MAX_VIEW_SIDE}",
                v.height, v.width
            ));
        }
        expected += u64::from(v.height) * u64::from(v.width) * 3;
    }
    expected += u64::from(h.task_len) + 4 * u64::from(h.noise_len);
    if expected != payload.len() as u64 {
        return Err(format!(
            "payload has {} bytes, the header describes {expected} (views H×W×3 + task_len + 4·noise_len)",
            payload.len()
        ));
    }
    let mut at = 0usize;
    let mut frames = Vec::with_capacity(views);
    for (slot, v) in h.views[..views].iter().enumerate() {
        let end = v
            .name
            .iter()
            .position(|&b| b == 0)
            .unwrap_or(CAMERA_NAME_BYTES);
        let name = std::str::from_utf8(&v.name[..end])
            .map_err(|_| format!("views[{slot}].name is not UTF-8"))?
            .to_string();
        let n = v.height as usize * v.width as usize * 3;
        let image = RgbImage::new(
            name.clone(),
            v.height as usize,
            v.width as usize,
            payload[at..at + n].to_vec(),
        )
        .map_err(|e| format!("views[{slot}]: {e}"))?;
        frames.push((name, image));
        at += n;
    }
    let task = std::str::from_utf8(&payload[at..at + h.task_len as usize])
        .map_err(|_| "the task is not UTF-8".to_string())?
        .to_string();
    at += h.task_len as usize;
    let noise = if noise_given {
        Some(Noise::Injected(
            payload[at..]
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect(),
        ))
    } else if h.flags & OBS_FLAG_SEED != 0 {
        Some(Noise::Seed(h.seed))
    } else {
        None
    };
    Ok(Request {
        observation: Observation {
            views: frames,
            state: h.state[..h.state_len as usize].to_vec(),
            task,
            control_mode: None,
            stamp_ns: (h.stamp_ns != 0).then_some(h.stamp_ns),
        },
        noise,
    })
}

/// A chunk's wire header and payload. `service_ms` is timed by the server.
pub fn encode_chunk(chunk: &ActionChunk, request_id: u64, flags: u32) -> (ChunkHeader, Vec<f32>) {
    let rt = &chunk.header;
    let mut h = ChunkHeader::new();
    h.request_id = request_id;
    h.sequence = rt.sequence;
    h.observation_stamp_ns = rt.observation_stamp_ns.unwrap_or(0);
    h.t0_ns = h.observation_stamp_ns;
    h.t_ready_ns = now_ns();
    h.dt_ns = rt.dt.map_or(0, |dt| (dt * 1e9).round() as u64);
    let dim = chunk.action_dim.max(1);
    let model_dim = chunk.model_action_dim.max(1);
    h.horizon = (chunk.actions.len() / dim) as u32;
    h.dim = chunk.action_dim as u32;
    h.model_horizon = (chunk.actions_model.len() / model_dim) as u32;
    h.model_dim = chunk.model_action_dim as u32;
    h.status = rt.status.code();
    h.flags = flags;
    h.clipped = rt.clipped as u32;
    h.violations = rt.violations.to_array();
    if let Some(p) = rt.end_effector {
        h.flags |= CHUNK_FLAG_END_EFFECTOR;
        h.end_effector = p;
    }
    put_str(&mut h.bundle_hash, &rt.bundle_hash);
    h.timings_ms = [f32::NAN; TIMING_SLOTS];
    for (stage, ms) in &rt.timings_ms {
        let slot = TIMING_NAMES.iter().position(|n| n == stage).or_else(|| {
            let k: usize = stage.strip_prefix("step_")?.parse().ok()?;
            (FIRST_STEP_SLOT + k < TIMING_SLOTS).then_some(FIRST_STEP_SLOT + k)
        });
        if let Some(slot) = slot {
            h.timings_ms[slot] = *ms as f32;
        }
    }
    h.steps = rt
        .timings_ms
        .keys()
        .filter(|k| k.starts_with("step_"))
        .count()
        .min(TIMING_SLOTS - FIRST_STEP_SLOT) as u32;
    put_str(&mut h.message, &rt.warnings.join("\n"));
    let mut payload = Vec::with_capacity(chunk.actions.len() + chunk.actions_model.len());
    payload.extend_from_slice(&chunk.actions);
    payload.extend_from_slice(&chunk.actions_model);
    (h, payload)
}

/// The header of an error reply (bad request, policy failure): no payload.
pub fn error_header(request_id: u64, status: u32, message: &str, flags: u32) -> ChunkHeader {
    let mut h = ChunkHeader::new();
    h.request_id = request_id;
    h.status = status;
    h.flags = flags;
    h.t_ready_ns = now_ns();
    h.timings_ms = [f32::NAN; TIMING_SLOTS];
    put_str(&mut h.message, message);
    h
}

/// A decoded chunk reply: the runtime's chunk plus what only the wire carries.
#[derive(Clone, Debug)]
pub struct WireChunk {
    /// The chunk as `Policy::infer` returns it.
    pub chunk: ActionChunk,
    /// The observation's request id.
    pub request_id: u64,
    /// Time of action 0 (UNIX ns; 0 = unknown).
    pub t0_ns: u64,
    /// When the chunk was done (UNIX ns).
    pub t_ready_ns: u64,
    /// ns between actions (0 = unknown).
    pub dt_ns: u64,
    /// The header's flags.
    pub flags: u32,
}

impl WireChunk {
    /// Whether the service ran without the model (load tests only).
    pub fn transport_only(&self) -> bool {
        self.flags & CHUNK_FLAG_TRANSPORT_ONLY != 0
    }
}

/// Decodes a chunk reply. Err(status, message) for error replies and malformed ones.
pub fn decode_chunk(h: &ChunkHeader, payload: &[f32]) -> Result<WireChunk, (u32, String)> {
    if h.magic != MAGIC || h.version != WIRE_VERSION {
        return Err((
            STATUS_ERROR,
            format!(
                "not an internvla chunk: magic {:#010x} version {}",
                h.magic, h.version
            ),
        ));
    }
    let message = get_str(&h.message);
    let Some(status) = ChunkStatus::from_code(h.status) else {
        return Err((h.status, message));
    };
    let (n_act, n_model) = (
        h.horizon as usize * h.dim as usize,
        h.model_horizon as usize * h.model_dim as usize,
    );
    if n_act + n_model != payload.len() {
        return Err((
            STATUS_ERROR,
            format!(
                "chunk payload has {} values, its header says {n_act} + {n_model}",
                payload.len()
            ),
        ));
    }
    let mut timings = BTreeMap::new();
    for (slot, name) in TIMING_NAMES.iter().enumerate() {
        if h.timings_ms[slot].is_finite() {
            timings.insert(name.to_string(), f64::from(h.timings_ms[slot]));
        }
    }
    for k in 0..(h.steps as usize).min(TIMING_SLOTS - FIRST_STEP_SLOT) {
        let ms = h.timings_ms[FIRST_STEP_SLOT + k];
        if ms.is_finite() {
            timings.insert(format!("step_{k}"), f64::from(ms));
        }
    }
    let chunk = ActionChunk {
        actions: payload[..n_act].to_vec(),
        action_dim: h.dim as usize,
        actions_model: payload[n_act..].to_vec(),
        model_action_dim: h.model_dim as usize,
        header: RtHeader {
            sequence: h.sequence,
            observation_stamp_ns: (h.observation_stamp_ns != 0).then_some(h.observation_stamp_ns),
            dt: (h.dt_ns != 0).then(|| h.dt_ns as f64 / 1e9),
            horizon: h.model_horizon.max(h.horizon) as usize,
            bundle_hash: get_str(&h.bundle_hash),
            timings_ms: timings,
            clipped: h.clipped as usize,
            warnings: message
                .split('\n')
                .filter(|w| !w.is_empty())
                .map(str::to_string)
                .collect(),
            status,
            violations: Violations::from_array(h.violations),
            end_effector: (h.flags & CHUNK_FLAG_END_EFFECTOR != 0).then_some(h.end_effector),
        },
    };
    Ok(WireChunk {
        chunk,
        request_id: h.request_id,
        t0_ns: h.t0_ns,
        t_ready_ns: h.t_ready_ns,
        dt_ns: h.dt_ns,
        flags: h.flags,
    })
}

/// UNIX-epoch ns (CLOCK_REALTIME), the clock of observation stamps.
pub fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}
