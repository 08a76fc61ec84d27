//! The server side of the action service (`internvla serve`): one node `internvla-serve:NAME`
//! owning `NAME/infer` (request-response), `NAME/observation` (subscriber), `NAME/chunk`
//! (publisher, history 1) and `NAME/chunk_ready` (notifier). One thread polls both inputs; a
//! malformed request gets an error reply (status 4) and the loop goes on.

use super::codec::{self, decode_observation, encode_chunk, error_header, now_ns};
use super::wire::*;
use super::{node, service_name, Ipc};
use crate::error::{Result, RuntimeError};
use crate::observation::{ActionChunk, ChunkHeader as RtHeader, Noise};
use crate::policy::Policy;
use crate::safety::ChunkStatus;
use iceoryx2::prelude::*;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// How `internvla serve` runs.
#[derive(Clone, Debug)]
pub struct ServerOptions {
    /// The service name (`--name`): services are `NAME/infer`, `NAME/observation`, ….
    pub name: String,
    /// Largest observation payload accepted (`--max-request-bytes`).
    pub max_request_bytes: usize,
    /// Clients the request-response service admits.
    pub max_clients: usize,
}

impl ServerOptions {
    /// Defaults for `name`: 3 views of 1024² plus task and noise, 16 clients.
    pub fn new(name: &str) -> Self {
        ServerOptions {
            name: name.to_string(),
            max_request_bytes: DEFAULT_MAX_REQUEST_BYTES,
            max_clients: 16,
        }
    }
}

/// 3 × 1024 × 1024 × 3 bytes of pixels, plus 64 KiB for task and noise.
pub const DEFAULT_MAX_REQUEST_BYTES: usize = 3 * 1024 * 1024 * 3 + 64 * 1024;

/// What answers the requests.
pub enum Backend<'a> {
    /// The policy: the one inference path, gates included.
    Policy(&'a Policy),
    /// No model: each reply is a test pattern (every action = the request id) labelled
    /// [`CHUNK_FLAG_TRANSPORT_ONLY`]. For load tests and transport benchmarks only.
    TransportOnly {
        /// Rows per chunk.
        horizon: usize,
        /// Action width.
        dim: usize,
        /// Model-space width.
        model_dim: usize,
    },
}

/// What the server did at start and while serving.
#[derive(Clone, Debug, Default)]
pub struct ServerReport {
    /// Dead nodes (of any service) whose leftovers were removed at start.
    pub cleaned_dead_nodes: u64,
    /// Of those, nodes that had served or used this service name.
    pub dead_nodes_of_this_service: usize,
    /// Requests answered (including error replies).
    pub requests: u64,
    /// Error replies sent.
    pub errors: u64,
    /// Replies that could not be delivered (the client went away).
    pub undelivered: u64,
    /// Chunks published for the asynchronous path.
    pub published: u64,
    /// Observations skipped because a newer one had arrived.
    pub superseded: u64,
}

type InferServer = iceoryx2::port::server::Server<Ipc, [u8], ObservationHeader, [f32], ChunkHeader>;
type ObsSubscriber = iceoryx2::port::subscriber::Subscriber<Ipc, [u8], ObservationHeader>;
type ChunkPublisher = iceoryx2::port::publisher::Publisher<Ipc, [f32], ChunkHeader>;

/// A running service.
pub struct Server {
    options: ServerOptions,
    node: Node<Ipc>,
    infer: InferServer,
    observations: ObsSubscriber,
    chunks: ChunkPublisher,
    ready: iceoryx2::port::notifier::Notifier<Ipc>,
    /// The newest observation (request id) a published chunk answered.
    last_published: Option<u64>,
    /// The report so far.
    pub report: ServerReport,
}

impl Server {
    /// Cleans up what dead processes left (a killed `serve` or client), refuses to start when a
    /// live server already serves `NAME`, then creates the four services.
    pub fn open(options: ServerOptions, horizon: usize, width: usize) -> Result<Self> {
        let err = |msg: String| RuntimeError::Service {
            name: options.name.clone(),
            msg,
        };
        // Counted before our node exists: creating a node already removes dead nodes
        // (iceoryx2's default `cleanup-dead-nodes-on-creation`), which would hide them.
        let dead_before = super::dead_nodes(&options.name);
        let node = node(&format!("internvla-serve:{}", options.name), &options.name)?;
        let swept = node.try_cleanup_dead_nodes().cleanups;
        let dead_after = super::dead_nodes(&options.name);
        let report = ServerReport {
            dead_nodes_of_this_service: dead_before,
            cleaned_dead_nodes: swept.max(dead_before.saturating_sub(dead_after) as u64),
            ..Default::default()
        };
        let svc = node
            .service_builder(&service_name(&infer_service(&options.name), &options.name)?)
            .request_response::<[u8], [f32]>()
            .request_user_header::<ObservationHeader>()
            .response_user_header::<ChunkHeader>()
            .max_clients(options.max_clients)
            .max_servers(1)
            .max_active_requests_per_client(2)
            .open_or_create()
            .map_err(|e| {
                err(format!(
                    "cannot open or create {}: {e:?}",
                    infer_service(&options.name)
                ))
            })?;
        if svc.dynamic_config().number_of_servers() > 0 {
            return Err(err(
                "a live process already serves this name (stop it, or pick another --name)".into(),
            ));
        }
        let infer = svc
            .server_builder()
            .initial_max_slice_len(horizon * (width + 32))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(|e| err(format!("cannot create the server port: {e:?}")))?;
        let obs_svc = node
            .service_builder(&service_name(
                &observation_service(&options.name),
                &options.name,
            )?)
            .publish_subscribe::<[u8]>()
            .user_header::<ObservationHeader>()
            .subscriber_max_buffer_size(2)
            .history_size(0)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| {
                err(format!(
                    "cannot open or create {}: {e:?}",
                    observation_service(&options.name)
                ))
            })?;
        let observations = obs_svc
            .subscriber_builder()
            .buffer_size(2)
            .create()
            .map_err(|e| err(format!("cannot subscribe to observations: {e:?}")))?;
        let chunk_svc = node
            .service_builder(&service_name(&chunk_service(&options.name), &options.name)?)
            .publish_subscribe::<[f32]>()
            .user_header::<ChunkHeader>()
            .history_size(1)
            .subscriber_max_buffer_size(1)
            .enable_safe_overflow(true)
            .max_publishers(1)
            .open_or_create()
            .map_err(|e| {
                err(format!(
                    "cannot open or create {}: {e:?}",
                    chunk_service(&options.name)
                ))
            })?;
        let chunks = chunk_svc
            .publisher_builder()
            .initial_max_slice_len(horizon * (width + 32))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(|e| err(format!("cannot publish chunks: {e:?}")))?;
        let ready = node
            .service_builder(&service_name(
                &chunk_ready_service(&options.name),
                &options.name,
            )?)
            .event()
            .open_or_create()
            .map_err(|e| {
                err(format!(
                    "cannot open or create {}: {e:?}",
                    chunk_ready_service(&options.name)
                ))
            })?
            .notifier_builder()
            .create()
            .map_err(|e| err(format!("cannot notify chunk_ready: {e:?}")))?;
        Ok(Server {
            options,
            node,
            infer,
            observations,
            chunks,
            ready,
            last_published: None,
            report,
        })
    }

    /// Serves until SIGINT/SIGTERM (iceoryx2's termination handling) or `keep_going` says
    /// stop. Polls with `yield` for 5 ms after any work, then sleeps 200 µs per round.
    pub fn run(&mut self, backend: &Backend<'_>, keep_going: &dyn Fn() -> bool) -> Result<()> {
        let mut last_work = Instant::now();
        let mut last_cleanup = Instant::now();
        while keep_going() {
            let worked = self.poll(backend)?;
            let now = Instant::now();
            if worked {
                last_work = now;
            }
            if now.duration_since(last_cleanup) > Duration::from_secs(1) {
                // A client killed mid-request leaves its ports behind; reclaim them.
                self.node.try_cleanup_dead_nodes();
                last_cleanup = now;
            }
            let nap = if now.duration_since(last_work) < Duration::from_millis(5) {
                Duration::ZERO
            } else {
                Duration::from_micros(200)
            };
            if nap.is_zero() {
                std::thread::yield_now();
            }
            if self.node.wait(nap).is_err() {
                break; // SIGINT / SIGTERM
            }
        }
        Ok(())
    }

    /// Answers every pending request and the newest observation once; true if there was any.
    pub fn poll(&mut self, backend: &Backend<'_>) -> Result<bool> {
        let mut worked = false;
        loop {
            let request = match self.infer.receive() {
                Ok(Some(r)) => r,
                Ok(None) => break,
                Err(e) => {
                    eprintln!("internvla serve {}: receive: {e:?}", self.options.name);
                    break;
                }
            };
            worked = true;
            let clock = Instant::now();
            let (mut header, payload) =
                self.answer(backend, request.user_header(), request.payload());
            header.timings_ms[7] = clock.elapsed().as_secs_f32() * 1e3;
            self.report.requests += 1;
            if header.status >= STATUS_BAD_REQUEST {
                self.report.errors += 1;
            }
            let sent = request
                .loan_slice_uninit(payload.len())
                .map(|mut r| {
                    *r.user_header_mut() = header;
                    r.write_from_slice(&payload)
                })
                .map_err(|e| format!("{e:?}"))
                .and_then(|r| r.send().map_err(|e| format!("{e:?}")));
            if sent.is_err() {
                self.report.undelivered += 1;
            }
        }
        // The asynchronous path: only the newest observation is worth a chunk.
        let mut newest = None;
        loop {
            match self.observations.receive() {
                Ok(Some(s)) => {
                    if newest.is_some() {
                        self.report.superseded += 1;
                    }
                    newest = Some(s);
                }
                Ok(None) => break,
                Err(e) => {
                    eprintln!("internvla serve {}: observation: {e:?}", self.options.name);
                    break;
                }
            }
        }
        if let Some(sample) = newest {
            worked = true;
            let id = sample.user_header().request_id;
            if self.last_published.is_some_and(|last| id <= last) {
                // Older than what a published chunk already answered: never delivered.
                self.report.superseded += 1;
                return Ok(worked);
            }
            let (header, payload) = self.answer(backend, sample.user_header(), sample.payload());
            drop(sample);
            self.publish(header, &payload)?;
            self.last_published = Some(id);
        }
        Ok(worked)
    }

    fn publish(&mut self, header: ChunkHeader, payload: &[f32]) -> Result<()> {
        let err = |msg: String| RuntimeError::Service {
            name: self.options.name.clone(),
            msg,
        };
        let mut s = self
            .chunks
            .loan_slice_uninit(payload.len())
            .map_err(|e| err(format!("loan a chunk sample: {e:?}")))?;
        *s.user_header_mut() = header;
        s.write_from_slice(payload)
            .send()
            .map_err(|e| err(format!("publish a chunk: {e:?}")))?;
        self.ready
            .notify()
            .map_err(|e| err(format!("notify chunk_ready: {e:?}")))?;
        self.report.published += 1;
        Ok(())
    }

    /// The reply to one observation: a chunk, or an error header with no payload.
    fn answer(
        &self,
        backend: &Backend<'_>,
        h: &ObservationHeader,
        payload: &[u8],
    ) -> (ChunkHeader, Vec<f32>) {
        let id = h.request_id;
        let flags = match backend {
            Backend::TransportOnly { .. } => CHUNK_FLAG_TRANSPORT_ONLY,
            Backend::Policy(_) => 0,
        };
        if payload.len() > self.options.max_request_bytes {
            let msg = format!(
                "request of {} bytes is over this service's maximum of {} (internvla serve --max-request-bytes)",
                payload.len(),
                self.options.max_request_bytes
            );
            return (
                error_header(id, STATUS_BAD_REQUEST, &msg, flags),
                Vec::new(),
            );
        }
        let request = match decode_observation(h, payload) {
            Ok(r) => r,
            Err(msg) => {
                return (
                    error_header(id, STATUS_BAD_REQUEST, &msg, flags),
                    Vec::new(),
                )
            }
        };
        let chunk = match backend {
            Backend::TransportOnly {
                horizon,
                dim,
                model_dim,
            } => Ok(pattern_chunk(id, *horizon, *dim, *model_dim, &request)),
            Backend::Policy(policy) => {
                let noise = request.noise.clone();
                match noise {
                    Some(n) => policy.infer_at(&request.observation, &n, now_ns()),
                    None => policy.infer_at(
                        &request.observation,
                        &Noise::Seed(policy.next_sequence()),
                        now_ns(),
                    ),
                }
            }
        };
        match chunk {
            Ok(chunk) => encode_chunk(&chunk, id, flags),
            Err(e) => {
                let status = if is_input_error(&e) {
                    STATUS_BAD_REQUEST
                } else {
                    STATUS_ERROR
                };
                (error_header(id, status, &e.to_string(), flags), Vec::new())
            }
        }
    }
}

/// Errors that the request caused (wrong cameras, sizes, state width, NaN state, bad noise).
fn is_input_error(e: &RuntimeError) -> bool {
    matches!(e, RuntimeError::Observation(_) | RuntimeError::Policy(_))
}

/// The transport-only reply: every action value is the request id (so a misrouted reply is
/// seen in its contents as well as its header).
fn pattern_chunk(
    id: u64,
    horizon: usize,
    dim: usize,
    model_dim: usize,
    request: &codec::Request,
) -> ActionChunk {
    ActionChunk {
        actions: vec![id as f32; horizon * dim],
        action_dim: dim,
        actions_model: vec![0.0; horizon * model_dim],
        model_action_dim: model_dim,
        header: RtHeader {
            sequence: id,
            observation_stamp_ns: request.observation.stamp_ns,
            dt: None,
            horizon,
            bundle_hash: "transport-only".into(),
            timings_ms: BTreeMap::new(),
            clipped: 0,
            warnings: vec!["transport-only: no model ran".into()],
            status: ChunkStatus::Ok,
            violations: Default::default(),
            end_effector: None,
        },
    }
}
