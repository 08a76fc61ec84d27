//! The action service in one process: the wire layout docs/service.md promises, a transport-only
//! server on a thread with real iceoryx2 clients, error replies for malformed requests (the
//! server keeps serving), unknown names and incompatible payload types. Each test has its own
//! service name, so tests run in parallel without meeting.

use internvla_model::policy::RgbImage;
use internvla_runtime::service::wire::{self, ChunkHeader, ObservationHeader};
use internvla_runtime::service::{
    encode_observation, Backend, Server, ServerOptions, ServiceClient,
};
use internvla_runtime::{Noise, Observation};
use std::mem::{align_of, offset_of, size_of};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

fn unique(test: &str) -> String {
    format!("internvla-test/{}/{test}", std::process::id())
}

#[test]
fn wire_layout_is_the_documented_one() {
    assert_eq!(size_of::<wire::ViewHeader>(), 40);
    assert_eq!(size_of::<ObservationHeader>(), 304);
    assert_eq!(align_of::<ObservationHeader>(), 8);
    assert_eq!(offset_of!(ObservationHeader, request_id), 8);
    assert_eq!(offset_of!(ObservationHeader, stamp_ns), 16);
    assert_eq!(offset_of!(ObservationHeader, seed), 24);
    assert_eq!(offset_of!(ObservationHeader, flags), 32);
    assert_eq!(offset_of!(ObservationHeader, noise_len), 48);
    assert_eq!(offset_of!(ObservationHeader, views), 56);
    assert_eq!(offset_of!(ObservationHeader, state), 176);
    assert_eq!(size_of::<ChunkHeader>(), 592);
    assert_eq!(align_of::<ChunkHeader>(), 8);
    assert_eq!(offset_of!(ChunkHeader, sequence), 16);
    assert_eq!(offset_of!(ChunkHeader, dt_ns), 48);
    assert_eq!(offset_of!(ChunkHeader, horizon), 56);
    assert_eq!(offset_of!(ChunkHeader, status), 72);
    assert_eq!(offset_of!(ChunkHeader, violations), 88);
    assert_eq!(offset_of!(ChunkHeader, end_effector), 120);
    assert_eq!(offset_of!(ChunkHeader, bundle_hash), 144);
    assert_eq!(offset_of!(ChunkHeader, timings_ms), 208);
    assert_eq!(offset_of!(ChunkHeader, message), 336);
    assert_eq!(wire::MAGIC.to_le_bytes(), *b"IVLA");
}

fn observation(h: usize, w: usize, state: Vec<f32>) -> Observation {
    Observation {
        views: vec![(
            "image".into(),
            RgbImage::new("image", h, w, vec![7; h * w * 3]).unwrap(),
        )],
        state,
        task: "pick up the cube".into(),
        control_mode: None,
        stamp_ns: Some(123),
    }
}

/// Runs `body` against a transport-only server on a thread.
fn with_server(name: &str, max_request_bytes: usize, body: impl FnOnce(&ServiceClient)) {
    let stop = AtomicBool::new(false);
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::scope(|s| {
        s.spawn(|| {
            let options = ServerOptions {
                max_request_bytes,
                ..ServerOptions::new(name)
            };
            let mut server = Server::open(options, 50, 32).unwrap();
            tx.send(()).unwrap();
            let backend = Backend::TransportOnly {
                horizon: 50,
                dim: 7,
                model_dim: 32,
            };
            server
                .run(&backend, &|| !stop.load(Ordering::Relaxed))
                .unwrap();
        });
        // Stops the server even when `body` panics, so a failing test fails instead of hanging.
        struct Stop<'a>(&'a AtomicBool);
        impl Drop for Stop<'_> {
            fn drop(&mut self) {
                self.0.store(true, Ordering::Relaxed);
            }
        }
        let _stop = Stop(&stop);
        rx.recv().unwrap();
        let client = ServiceClient::connect(name, Duration::from_secs(5)).unwrap();
        body(&client);
    });
}

#[test]
fn transport_only_round_trips_are_labelled_and_routed() {
    with_server(&unique("roundtrip"), 1 << 20, |client| {
        for _ in 0..50 {
            let c = client
                .infer(&observation(8, 8, vec![0.0; 7]), Some(&Noise::Seed(1)))
                .unwrap();
            assert!(c.transport_only());
            assert_eq!(c.chunk.actions.len(), 50 * 7);
            assert!(c.chunk.actions.iter().all(|&a| a == c.request_id as f32));
            assert_eq!(c.chunk.header.observation_stamp_ns, Some(123));
        }
    });
}

#[test]
fn malformed_requests_get_error_replies_and_the_server_goes_on() {
    with_server(&unique("malformed"), 4096, |client| {
        // Over the maximum: 64×64×3 bytes > 4096.
        let e = client
            .infer(&observation(64, 64, vec![0.0; 7]), None)
            .unwrap_err();
        assert!(e.to_string().contains("maximum of 4096"), "{e}");
        // Garbage: a header whose magic is wrong.
        let (mut h, payload) =
            encode_observation(&observation(4, 4, vec![0.0; 7]), None, 9).unwrap();
        h.magic = 0xdead_beef;
        let e = client.infer_raw(h, &payload).unwrap_err();
        assert!(
            e.to_string().contains("not an internvla observation"),
            "{e}"
        );
        // A header that describes more bytes than it carries.
        let (mut h, payload) =
            encode_observation(&observation(4, 4, vec![0.0; 7]), None, 10).unwrap();
        h.views[0].height = 5;
        let e = client.infer_raw(h, &payload).unwrap_err();
        assert!(
            e.to_string()
                .contains("payload has 64 bytes, the header describes 76"),
            "{e}"
        );
        let (mut h, payload) =
            encode_observation(&observation(4, 4, vec![0.0; 7]), None, 11).unwrap();
        h.view_count = 4;
        let e = client.infer_raw(h, &payload).unwrap_err();
        assert!(e.to_string().contains("view_count is 4"), "{e}");
        // And the next good request is served.
        let c = client
            .infer(&observation(4, 4, vec![0.0; 7]), None)
            .unwrap();
        assert_eq!(c.chunk.actions.len(), 350);
    });
}

#[test]
fn unknown_names_and_incompatible_types_are_refused() {
    let e = ServiceClient::connect(&unique("nobody-serves-this"), Duration::from_secs(1))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("is `internvla serve --name"), "{e}");
    // A service of the same name with another request type.
    use iceoryx2::prelude::*;
    let name = unique("incompatible");
    let node = NodeBuilder::new()
        .create::<internvla_runtime::service::Ipc>()
        .unwrap();
    let _other = node
        .service_builder(&format!("{name}/infer").as_str().try_into().unwrap())
        .request_response::<u64, u64>()
        .create()
        .unwrap();
    let e = ServiceClient::connect(&name, Duration::from_secs(1))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("another payload type"), "{e}");
}

#[test]
fn a_stalled_service_is_detected_by_the_deadline() {
    // A server that exists but never polls: the client's deadline fires.
    let name = unique("stalled");
    let _server = Server::open(ServerOptions::new(&name), 50, 32).unwrap();
    let client = ServiceClient::connect(&name, Duration::from_millis(100)).unwrap();
    let e = client
        .infer(&observation(4, 4, vec![0.0; 7]), None)
        .unwrap_err();
    assert!(e.to_string().contains("no reply within 100 ms"), "{e}");
}

#[test]
fn a_second_live_server_is_refused() {
    let name = unique("twice");
    let _first = Server::open(ServerOptions::new(&name), 50, 32).unwrap();
    let e = Server::open(ServerOptions::new(&name), 50, 32)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("already serves"), "{e}");
}
