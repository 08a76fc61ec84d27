//! The zero-copy action service over iceoryx2 shared memory (ecosystem.md §4; docs/service.md).
//!
//! A control loop at 10–50 Hz must never block on the policy; on one machine shared memory does
//! what the field's websocket/gRPC servers do without copies or serialization. Under a name
//! `NAME` (`internvla serve --name NAME`):
//!
//! | service | pattern | payload |
//! |---|---|---|
//! | `NAME/infer` | request-response | [`ObservationHeader`] + `[u8]` → [`ChunkHeader`] + `[f32]` |
//! | `NAME/observation` | publish-subscribe (robot → runtime) | [`ObservationHeader`] + `[u8]` |
//! | `NAME/chunk` | publish-subscribe (runtime → robot, history 1) | [`ChunkHeader`] + `[f32]` |
//! | `NAME/chunk_ready` | event | notified after each chunk on `NAME/chunk` |
//!
//! [`Server`] answers both inputs through [`Policy::infer_at`](crate::Policy::infer_at), so the
//! safety gates apply; [`ServiceClient`] is the Rust client (the Python module wraps it) and
//! [`Follower`] turns chunks into one action per control tick.
//!
//! Shared memory is owner-only: iceoryx2 0.10 creates data segments and dynamic configs 0600
//! and static configs 0400 unless it is built with its `dev_permissions` feature (world
//! read-write), which this crate does not enable; `internvla serve` prints the mode it saw.

mod client;
mod codec;
mod follower;
mod server;
pub mod wire;

pub use client::ServiceClient;
pub use codec::{
    decode_chunk, decode_observation, encode_chunk, encode_observation, now_ns, Request, WireChunk,
};
pub use follower::{Follower, FollowerError, Plan};
pub use server::{Backend, Server, ServerOptions, ServerReport, DEFAULT_MAX_REQUEST_BYTES};
pub use wire::{ChunkHeader, ObservationHeader};

use crate::error::{Result, RuntimeError};
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;

/// The iceoryx2 service flavour: inter-process, ports usable from several threads (the
/// Python client releases the GIL while it waits). Same shared-memory layout as `ipc`, so
/// plain `iceoryx2` clients (`ServiceType.Ipc`) connect to it.
pub type Ipc = iceoryx2::service::ipc_threadsafe::Service;

/// A node named `node_name`; iceoryx2's own log is quiet unless `IOX2_LOG_LEVEL` says otherwise.
pub(crate) fn node(node_name: &str, service: &str) -> Result<Node<Ipc>> {
    set_log_level_from_env_or(LogLevel::Error);
    let err = |msg: String| RuntimeError::Service {
        name: service.to_string(),
        msg,
    };
    let name: NodeName = node_name
        .try_into()
        .map_err(|e| err(format!("\"{node_name}\" is not a valid node name: {e:?}")))?;
    NodeBuilder::new()
        .name(&name)
        .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
        .create::<Ipc>()
        .map_err(|e| err(format!("cannot create an iceoryx2 node: {e:?}")))
}

pub(crate) fn service_name(full: &str, service: &str) -> Result<ServiceName> {
    full.try_into().map_err(|e| RuntimeError::Service {
        name: service.to_string(),
        msg: format!("\"{full}\" is not a valid iceoryx2 service name: {e:?}"),
    })
}

/// Dead nodes (their process is gone, their shared memory is not) that served or used `name`.
pub fn dead_nodes(name: &str) -> usize {
    let mut dead = 0;
    let suffix = format!(":{name}");
    let _ = Node::<Ipc>::list(Config::global_config(), |state| {
        if let NodeState::Dead(view) = state {
            let ours = view
                .details()
                .as_ref()
                .is_some_and(|d| d.name().as_str().ends_with(&suffix));
            if ours {
                dead += 1;
            }
        }
        CallbackProgression::Continue
    });
    dead
}
