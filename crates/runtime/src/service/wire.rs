//! What travels through shared memory: two `#[repr(C)]` headers, each the iceoryx2 user header
//! of a dynamic slice. docs/service.md lists every field with its offset; the tests check the
//! offsets, so a plain Python process can mirror them with ctypes.
//!
//! - observation (request of `NAME/infer`, sample of `NAME/observation`): [`ObservationHeader`]
//!   + `[u8]` = the views' RGB pixels (HWC, in header order) ‖ task UTF-8 ‖ noise f32 LE
//! - chunk (response of `NAME/infer`, sample of `NAME/chunk`): [`ChunkHeader`] + `[f32]` =
//!   actions [horizon × dim] ‖ model actions [model_horizon × model_dim]
//!
//! Every field is a fixed-width integer, float or array of them: no pointers, no padding the
//! compiler chooses (each field sits at a multiple of its size), little-endian as the machine.

use iceoryx2::prelude::ZeroCopySend;

/// `magic` of both headers: the bytes "IVLA".
pub const MAGIC: u32 = u32::from_le_bytes(*b"IVLA");
/// `version` of both headers.
pub const WIRE_VERSION: u32 = 1;
/// View slots of an observation.
pub const MAX_VIEWS: usize = 3;
/// Bytes of a camera name (UTF-8, NUL-padded).
pub const CAMERA_NAME_BYTES: usize = 32;
/// State values an observation header holds (the model's state width).
pub const MAX_STATE: usize = 32;
/// Bytes of a chunk's bundle hash (ASCII hex, NUL-padded).
pub const HASH_BYTES: usize = 64;
/// Stage timings a chunk header holds.
pub const TIMING_SLOTS: usize = 32;
/// Named stages in the first [`TIMING_SLOTS`] slots; slot 8 + k is denoising step k.
pub const TIMING_NAMES: [&str; 8] = [
    "preprocess",
    "vision",
    "prefix",
    "foresight",
    "post",
    "safety",
    "total",
    "service",
];
/// First slot of the per-step timings.
pub const FIRST_STEP_SLOT: usize = 8;
/// Bytes of a chunk's message (UTF-8, NUL-padded): the error of an error reply, else warnings.
pub const MESSAGE_BYTES: usize = 256;

/// `ObservationHeader.flags`: `seed` holds the noise seed.
pub const OBS_FLAG_SEED: u32 = 1;
/// `ObservationHeader.flags`: the payload ends with `noise_len` f32 values of initial noise.
pub const OBS_FLAG_NOISE: u32 = 2;

/// `ChunkHeader.flags`: the service runs transport-only (no model; actions are a test
/// pattern). Never the default.
pub const CHUNK_FLAG_TRANSPORT_ONLY: u32 = 1;
/// `ChunkHeader.flags`: `end_effector` holds the end-effector position of action 0.
pub const CHUNK_FLAG_END_EFFECTOR: u32 = 2;

/// `ChunkHeader.status` beyond the gate outcomes 0–3 ([`crate::safety::ChunkStatus::code`]):
/// the request was malformed (dimensions, size, garbage); `message` says what.
pub const STATUS_BAD_REQUEST: u32 = 4;
/// The request was well-formed but the policy failed on it; `message` says why.
pub const STATUS_ERROR: u32 = 5;

/// One camera view of an observation (40 bytes).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("internvla::ViewHeader.v1")]
pub struct ViewHeader {
    /// @0: camera name, one of the embodiment's (UTF-8, NUL-padded).
    pub name: [u8; CAMERA_NAME_BYTES],
    /// @32: rows.
    pub height: u32,
    /// @36: columns.
    pub width: u32,
}

/// The header of an observation (304 bytes, alignment 8).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("internvla::ObservationHeader.v1")]
pub struct ObservationHeader {
    /// @0: [`MAGIC`].
    pub magic: u32,
    /// @4: [`WIRE_VERSION`].
    pub version: u32,
    /// @8: chosen by the client, echoed in the chunk (replies are matched by it).
    pub request_id: u64,
    /// @16: capture time, UNIX-epoch ns (CLOCK_REALTIME); 0 = none (no staleness check).
    pub stamp_ns: u64,
    /// @24: noise seed when `flags & OBS_FLAG_SEED`.
    pub seed: u64,
    /// @32: [`OBS_FLAG_SEED`] | [`OBS_FLAG_NOISE`].
    pub flags: u32,
    /// @36: views used (1..=3).
    pub view_count: u32,
    /// @40: state values used.
    pub state_len: u32,
    /// @44: task bytes in the payload.
    pub task_len: u32,
    /// @48: noise values in the payload (horizon × 32 when `OBS_FLAG_NOISE`, else 0).
    pub noise_len: u32,
    /// @52: zero.
    pub reserved: u32,
    /// @56: the views, `view_count` of them used.
    pub views: [ViewHeader; MAX_VIEWS],
    /// @176: the raw state, `state_len` values used.
    pub state: [f32; MAX_STATE],
}

/// The header of an action chunk (592 bytes, alignment 8).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("internvla::ChunkHeader.v1")]
pub struct ChunkHeader {
    /// @0: [`MAGIC`].
    pub magic: u32,
    /// @4: [`WIRE_VERSION`].
    pub version: u32,
    /// @8: the observation's `request_id`.
    pub request_id: u64,
    /// @16: chunks the policy made so far (0-based).
    pub sequence: u64,
    /// @24: the observation's `stamp_ns`.
    pub observation_stamp_ns: u64,
    /// @32: time of action 0 (UNIX ns): the observation's stamp (0 = none).
    pub t0_ns: u64,
    /// @40: when the chunk was done (UNIX ns).
    pub t_ready_ns: u64,
    /// @48: ns between actions (0 = unknown).
    pub dt_ns: u64,
    /// @56: action rows in the payload (0 for stale, rejected and error replies).
    pub horizon: u32,
    /// @60: action width.
    pub dim: u32,
    /// @64: model-space rows after the actions.
    pub model_horizon: u32,
    /// @68: model-space width (32).
    pub model_dim: u32,
    /// @72: 0 ok, 1 clipped, 2 stale, 3 rejected, 4 bad request, 5 error.
    pub status: u32,
    /// @76: [`CHUNK_FLAG_TRANSPORT_ONLY`] | [`CHUNK_FLAG_END_EFFECTOR`].
    pub flags: u32,
    /// @80: values the stats or gripper ranges clipped (post-processing, not a gate).
    pub clipped: u32,
    /// @84: denoising steps timed in `timings_ms[8..]`.
    pub steps: u32,
    /// @88: violations per gate: nonfinite, joint_position, joint_velocity, max_step,
    /// workspace, staleness.
    pub violations: [u32; 6],
    /// @112: zero.
    pub reserved: [u32; 2],
    /// @120: end-effector position of action 0 (base frame, m) when flagged.
    pub end_effector: [f64; 3],
    /// @144: bundle hash (ASCII hex, NUL-padded).
    pub bundle_hash: [u8; HASH_BYTES],
    /// @208: stage timings in ms ([`TIMING_NAMES`], then step k at 8 + k).
    pub timings_ms: [f32; TIMING_SLOTS],
    /// @336: error text of an error reply, else the warnings joined by newlines (UTF-8,
    /// NUL-padded, cut at a character boundary).
    pub message: [u8; MESSAGE_BYTES],
}

impl ObservationHeader {
    /// A zeroed header with magic and version set.
    pub fn new() -> Self {
        ObservationHeader {
            magic: MAGIC,
            version: WIRE_VERSION,
            request_id: 0,
            stamp_ns: 0,
            seed: 0,
            flags: 0,
            view_count: 0,
            state_len: 0,
            task_len: 0,
            noise_len: 0,
            reserved: 0,
            views: [ViewHeader {
                name: [0; CAMERA_NAME_BYTES],
                height: 0,
                width: 0,
            }; MAX_VIEWS],
            state: [0.0; MAX_STATE],
        }
    }
}

impl Default for ObservationHeader {
    fn default() -> Self {
        Self::new()
    }
}

impl ChunkHeader {
    /// A zeroed header with magic and version set.
    pub fn new() -> Self {
        ChunkHeader {
            magic: MAGIC,
            version: WIRE_VERSION,
            request_id: 0,
            sequence: 0,
            observation_stamp_ns: 0,
            t0_ns: 0,
            t_ready_ns: 0,
            dt_ns: 0,
            horizon: 0,
            dim: 0,
            model_horizon: 0,
            model_dim: 0,
            status: 0,
            flags: 0,
            clipped: 0,
            steps: 0,
            violations: [0; 6],
            reserved: [0; 2],
            end_effector: [0.0; 3],
            bundle_hash: [0; HASH_BYTES],
            timings_ms: [0.0; TIMING_SLOTS],
            message: [0; MESSAGE_BYTES],
        }
    }
}

impl Default for ChunkHeader {
    fn default() -> Self {
        Self::new()
    }
}

/// Copies UTF-8 text into a NUL-padded field, cut at a character boundary.
pub fn put_str(field: &mut [u8], text: &str) {
    field.fill(0);
    let mut end = text.len().min(field.len());
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    field[..end].copy_from_slice(&text.as_bytes()[..end]);
}

/// The text of a NUL-padded field (lossy on invalid UTF-8).
pub fn get_str(field: &[u8]) -> String {
    let end = field.iter().position(|&b| b == 0).unwrap_or(field.len());
    String::from_utf8_lossy(&field[..end]).into_owned()
}

/// Service names under the user's `NAME`.
pub fn infer_service(name: &str) -> String {
    format!("{name}/infer")
}
/// Where the robot publishes observations.
pub fn observation_service(name: &str) -> String {
    format!("{name}/observation")
}
/// Where the runtime publishes the newest chunk (history 1).
pub fn chunk_service(name: &str) -> String {
    format!("{name}/chunk")
}
/// Notified after each chunk published on [`chunk_service`].
pub fn chunk_ready_service(name: &str) -> String {
    format!("{name}/chunk_ready")
}
