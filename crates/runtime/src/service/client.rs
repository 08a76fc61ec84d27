//! The Rust client of the action service: a synchronous `infer` (request-response with a
//! deadline) and the asynchronous pair `publish` (observation out) / `latest` (newest chunk in,
//! never an older one than it already returned).

use super::codec::{decode_chunk, encode_observation, WireChunk};
use super::wire::*;
use super::{node, service_name, Ipc};
use crate::error::{Result, RuntimeError};
use crate::observation::{Noise, Observation};
use iceoryx2::prelude::*;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

type InferClient = iceoryx2::port::client::Client<Ipc, [u8], ObservationHeader, [f32], ChunkHeader>;
type ObsPublisher = iceoryx2::port::publisher::Publisher<Ipc, [u8], ObservationHeader>;
type ChunkSubscriber = iceoryx2::port::subscriber::Subscriber<Ipc, [f32], ChunkHeader>;

struct Async {
    publisher: ObsPublisher,
    subscriber: ChunkSubscriber,
    listener: iceoryx2::port::listener::Listener<Ipc>,
    /// Request id of the newest chunk `latest` returned.
    newest: Option<u64>,
}

/// A connection to `internvla serve --name NAME`.
pub struct ServiceClient {
    name: String,
    timeout: Duration,
    node: Node<Ipc>,
    client: Mutex<InferClient>,
    asynchronous: Mutex<Option<Async>>,
    next_id: AtomicU64,
    stale_replies: AtomicU64,
}

impl ServiceClient {
    /// Connects to the service `name`; `timeout` is the deadline of each `infer` (a stalled or
    /// dead runtime is reported after it). Fails when no such service exists or its payload
    /// types are not this client's.
    pub fn connect(name: &str, timeout: Duration) -> Result<Self> {
        let err = |msg: String| RuntimeError::Service {
            name: name.to_string(),
            msg,
        };
        let node = node(&format!("internvla-client:{name}"), name)?;
        let svc = node
            .service_builder(&service_name(&infer_service(name), name)?)
            .request_response::<[u8], [f32]>()
            .request_user_header::<ObservationHeader>()
            .response_user_header::<ChunkHeader>()
            .open()
            .map_err(|e| {
                err(match e {
                    iceoryx2::service::builder::request_response::RequestResponseOpenError::DoesNotExist => {
                        format!("no such service ({} does not exist): is `internvla serve --name {name}` running?", infer_service(name))
                    }
                    other => format!(
                        "cannot open {} ({other:?}): a service of another payload type \
                         (internvla::ObservationHeader.v1 + [u8] → internvla::ChunkHeader.v1 + [f32] expected)?",
                        infer_service(name)
                    ),
                })
            })?;
        let client = svc
            .client_builder()
            .initial_max_slice_len(2 * 224 * 224 * 3 + 8192)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(|e| err(format!("cannot create a client port: {e:?}")))?;
        // Request ids start at a random-ish point so two clients' ids rarely coincide (replies
        // are routed per client by iceoryx2; the id is a second check).
        let start = super::now_ns() & 0xFFFF_FFFF_0000;
        Ok(ServiceClient {
            name: name.to_string(),
            timeout,
            node,
            client: Mutex::new(client),
            asynchronous: Mutex::new(None),
            next_id: AtomicU64::new(start),
            stale_replies: AtomicU64::new(0),
        })
    }

    fn err(&self, msg: String) -> RuntimeError {
        RuntimeError::Service {
            name: self.name.clone(),
            msg,
        }
    }

    /// The service name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Replies dropped because they answered a request this client never sent (the late reply
    /// to a dead client whose port slot this one took over). Never counts a reply of a live
    /// client: those stay on their own ports.
    pub fn stale_replies(&self) -> u64 {
        self.stale_replies.load(Ordering::Relaxed)
    }

    /// One chunk for one observation (noise: None = the service's sequence seed).
    pub fn infer(&self, obs: &Observation, noise: Option<&Noise>) -> Result<WireChunk> {
        let id = self.next_id.fetch_add(1, Ordering::Relaxed);
        let (header, payload) =
            encode_observation(obs, noise, id).map_err(RuntimeError::Observation)?;
        self.infer_raw(header, &payload)
    }

    /// Sends a prepared header and payload (tests send malformed ones through this).
    pub fn infer_raw(&self, header: ObservationHeader, payload: &[u8]) -> Result<WireChunk> {
        let id = header.request_id;
        let client = self.client.lock().unwrap_or_else(|p| p.into_inner());
        let mut request = client.loan_slice_uninit(payload.len()).map_err(|e| {
            self.err(format!(
                "cannot loan a request of {} bytes: {e:?}",
                payload.len()
            ))
        })?;
        *request.user_header_mut() = header;
        let pending = request
            .write_from_slice(payload)
            .send()
            .map_err(|e| self.err(format!("cannot send the request: {e:?}")))?;
        let start = Instant::now();
        loop {
            match pending.receive() {
                // A reply to a request this port never sent (ok or error): iceoryx2 reuses the
                // port slot of a client that died mid-request, and the server's late answer to
                // the dead request lands here. Not ours: counted and dropped, and the wait for
                // our own reply goes on. (Every reply the server sends echoes the request id,
                // error replies included.)
                Ok(Some(response)) if response.user_header().request_id != id => {
                    self.stale_replies.fetch_add(1, Ordering::Relaxed);
                }
                Ok(Some(response)) => {
                    return decode_chunk(response.user_header(), response.payload()).map_err(
                        |(status, msg)| RuntimeError::ServiceReply {
                            name: self.name.clone(),
                            status,
                            msg,
                        },
                    );
                }
                Ok(None) => {}
                Err(e) => return Err(self.err(format!("receive: {e:?}"))),
            }
            let waited = start.elapsed();
            if waited > self.timeout {
                return Err(RuntimeError::ServiceTimeout {
                    name: self.name.clone(),
                    ms: self.timeout.as_millis(),
                });
            }
            // Yield while a fast reply is likely, then sleep so a long inference costs no CPU.
            if waited < Duration::from_millis(2) {
                std::thread::yield_now();
            } else {
                std::thread::sleep(Duration::from_micros(100));
            }
        }
    }

    fn with_async<T>(&self, f: impl FnOnce(&mut Async) -> Result<T>) -> Result<T> {
        let mut guard = self.asynchronous.lock().unwrap_or_else(|p| p.into_inner());
        if guard.is_none() {
            *guard = Some(self.open_async()?);
        }
        match guard.as_mut() {
            Some(a) => f(a),
            None => Err(self.err("asynchronous ports unavailable".into())),
        }
    }

    fn open_async(&self) -> Result<Async> {
        let name = &self.name;
        let e = |what: &str, x: String| self.err(format!("{what}: {x}"));
        let node = &self.node;
        let obs = node
            .service_builder(&service_name(&observation_service(name), name)?)
            .publish_subscribe::<[u8]>()
            .user_header::<ObservationHeader>()
            .open()
            .map_err(|x| e(&observation_service(name), format!("{x:?}")))?;
        let publisher = obs
            .publisher_builder()
            .initial_max_slice_len(2 * 224 * 224 * 3 + 8192)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(|x| e("observation publisher", format!("{x:?}")))?;
        let chunks = node
            .service_builder(&service_name(&chunk_service(name), name)?)
            .publish_subscribe::<[f32]>()
            .user_header::<ChunkHeader>()
            .open()
            .map_err(|x| e(&chunk_service(name), format!("{x:?}")))?;
        let subscriber = chunks
            .subscriber_builder()
            .buffer_size(1)
            .create()
            .map_err(|x| e("chunk subscriber", format!("{x:?}")))?;
        let listener = node
            .service_builder(&service_name(&chunk_ready_service(name), name)?)
            .event()
            .open()
            .map_err(|x| e(&chunk_ready_service(name), format!("{x:?}")))?
            .listener_builder()
            .create()
            .map_err(|x| e("chunk_ready listener", format!("{x:?}")))?;
        Ok(Async {
            publisher,
            subscriber,
            listener,
            newest: None,
        })
    }

    /// Publishes an observation for the asynchronous path; returns its request id (the chunk
    /// that answers it carries the same id). Never blocks on the policy.
    pub fn publish(&self, obs: &Observation, noise: Option<&Noise>) -> Result<u64> {
        let id = self.next_id.fetch_add(1, Ordering::Relaxed);
        let (header, payload) =
            encode_observation(obs, noise, id).map_err(RuntimeError::Observation)?;
        self.with_async(|a| {
            let mut s = a
                .publisher
                .loan_slice_uninit(payload.len())
                .map_err(|x| self.err(format!("cannot loan an observation: {x:?}")))?;
            *s.user_header_mut() = header;
            s.write_from_slice(&payload)
                .send()
                .map_err(|x| self.err(format!("cannot publish the observation: {x:?}")))?;
            Ok(id)
        })
    }

    /// The newest chunk the runtime published, if it is newer than the last one returned;
    /// waits up to `wait` for the chunk_ready event when there is none yet.
    pub fn latest(&self, wait: Duration) -> Result<Option<WireChunk>> {
        self.with_async(|a| {
            let deadline = Instant::now() + wait;
            loop {
                let mut newest = None;
                while let Some(sample) = a
                    .subscriber
                    .receive()
                    .map_err(|x| self.err(format!("receive a chunk: {x:?}")))?
                {
                    newest = Some(decode_chunk(sample.user_header(), sample.payload()));
                }
                match newest {
                    Some(Ok(c)) if a.newest.is_none_or(|n| c.request_id > n) => {
                        a.newest = Some(c.request_id);
                        return Ok(Some(c));
                    }
                    Some(Err((status, msg))) => {
                        return Err(RuntimeError::ServiceReply {
                            name: self.name.clone(),
                            status,
                            msg,
                        })
                    }
                    _ => {}
                }
                let left = deadline.saturating_duration_since(Instant::now());
                if left.is_zero() {
                    return Ok(None);
                }
                a.listener
                    .timed_wait(|_| {}, left)
                    .map_err(|x| self.err(format!("wait for chunk_ready: {x:?}")))?;
            }
        })
    }
}
