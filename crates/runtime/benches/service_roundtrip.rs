//! The action service's round trip against a loopback TCP round trip of the same bytes, and the
//! end-to-end latency of one control step through the service against the in-process call.
//!
//! 1. transport: a 2-view 224² observation (304-byte header + 301 kB pixels + task) in, a 50×32
//!    f32 chunk (592-byte header + 6400 bytes) out; a transport-only server on one thread, the
//!    client on another. Baseline: the same bytes over a loopback TCP socket (TCP_NODELAY,
//!    length-prefixed), measured in the same run.
//! 2. end to end: the fixture bundle tests/fixtures/policy/tiny_a15_f32 through the service
//!    (its Policy on the server thread) against `Policy::infer_with` in this thread.
//!
//! `cargo bench -p internvla-runtime --bench service_roundtrip [-- --iters N --repeats R]`
//! Prints p50/p99 per run and the best-of-R p50 ratio.

use internvla_model::policy::RgbImage;
use internvla_runtime::service::{
    encode_observation, Backend, Server, ServerOptions, ServiceClient,
};
use internvla_runtime::{Bundle, Noise, Observation, Policy, PolicyOptions};
use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn arg(name: &str, default: usize) -> usize {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn summary(mut us: Vec<f64>) -> (f64, f64) {
    us.sort_by(f64::total_cmp);
    (percentile(&us, 0.5), percentile(&us, 0.99))
}

/// Two 224² views of a fixed pattern (the camera names of the fixture's embodiment first).
fn observation() -> Observation {
    let (h, w) = (224, 224);
    let view = |seed: u8| {
        let data = (0..h * w * 3)
            .map(|i| (i as u8).wrapping_mul(seed))
            .collect();
        RgbImage::new("image", h, w, data).unwrap()
    };
    Observation {
        views: vec![("image".into(), view(3)), ("wrist".into(), view(7))],
        state: vec![0.316, -0.438, 0.353, -1.026, 0.718, -0.395, 0.056],
        task: "pick up the cube".into(),
        control_mode: None,
        stamp_ns: None,
    }
}

/// iceoryx2 request-response round trips (µs).
fn iceoryx2_round_trips(obs: &Observation, iters: usize) -> Vec<f64> {
    let name = format!("internvla-bench/{}/transport", std::process::id());
    let stop = AtomicBool::new(false);
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::scope(|s| {
        s.spawn(|| {
            let mut server = Server::open(ServerOptions::new(&name), 50, 32).unwrap();
            tx.send(()).unwrap();
            let backend = Backend::TransportOnly {
                horizon: 50,
                dim: 32,
                model_dim: 0,
            };
            server
                .run(&backend, &|| !stop.load(Ordering::Relaxed))
                .unwrap();
        });
        rx.recv().unwrap();
        let client = ServiceClient::connect(&name, Duration::from_secs(5)).unwrap();
        let mut us = Vec::with_capacity(iters);
        for i in 0..iters + 100 {
            let t = Instant::now();
            let c = client.infer(obs, None).unwrap();
            assert_eq!(c.chunk.actions.len(), 50 * 32);
            if i >= 100 {
                us.push(t.elapsed().as_secs_f64() * 1e6);
            }
        }
        stop.store(true, Ordering::Relaxed);
        us
    })
}

/// The same bytes over loopback TCP (µs): length-prefixed request, fixed-size reply.
fn tcp_round_trips(request: &[u8], reply_len: usize, iters: usize) -> Vec<f64> {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    std::thread::scope(|s| {
        s.spawn(move || {
            let (mut conn, _) = listener.accept().unwrap();
            conn.set_nodelay(true).unwrap();
            let reply = vec![1u8; reply_len];
            let mut buf = Vec::new();
            loop {
                let mut len = [0u8; 8];
                if conn.read_exact(&mut len).is_err() {
                    return;
                }
                buf.resize(u64::from_le_bytes(len) as usize, 0);
                conn.read_exact(&mut buf).unwrap();
                conn.write_all(&reply).unwrap();
            }
        });
        let mut conn = TcpStream::connect(addr).unwrap();
        conn.set_nodelay(true).unwrap();
        let mut reply = vec![0u8; reply_len];
        let mut us = Vec::with_capacity(iters);
        for i in 0..iters + 100 {
            let t = Instant::now();
            conn.write_all(&(request.len() as u64).to_le_bytes())
                .unwrap();
            conn.write_all(request).unwrap();
            conn.read_exact(&mut reply).unwrap();
            if i >= 100 {
                us.push(t.elapsed().as_secs_f64() * 1e6);
            }
        }
        drop(conn);
        us
    })
}

fn main() {
    let iters = arg("--iters", 2000);
    let repeats = arg("--repeats", 3);
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let obs = observation();
    let (header, payload) = encode_observation(&obs, None, 1).unwrap();
    let request_bytes = std::mem::size_of_val(&header) + payload.len();
    let reply_bytes = 592 + 50 * 32 * 4;
    println!(
        "transport: {request_bytes} B request (2 views 224², header 304 B), {reply_bytes} B reply (50×32 f32 + 592 B header); {iters} round trips after 100 warm-up, best of {repeats}; noisy shared 2-core VM"
    );
    let mut request = vec![0u8; std::mem::size_of_val(&header)];
    request.extend_from_slice(&payload);
    let (mut best_iox, mut best_tcp) = ((f64::MAX, 0.0), (f64::MAX, 0.0));
    for r in 0..repeats {
        let iox = summary(iceoryx2_round_trips(&obs, iters));
        let tcp = summary(tcp_round_trips(&request, reply_bytes, iters));
        println!(
            "  run {r}: iceoryx2 p50 {:.1} µs p99 {:.1} µs | loopback TCP p50 {:.1} µs p99 {:.1} µs",
            iox.0, iox.1, tcp.0, tcp.1
        );
        if iox.0 < best_iox.0 {
            best_iox = iox;
        }
        if tcp.0 < best_tcp.0 {
            best_tcp = tcp;
        }
    }
    println!(
        "  best: iceoryx2 p50 {:.1} µs p99 {:.1} µs vs TCP p50 {:.1} µs p99 {:.1} µs: TCP/iceoryx2 p50 ratio {:.2}×",
        best_iox.0,
        best_iox.1,
        best_tcp.0,
        best_tcp.1,
        best_tcp.0 / best_iox.0
    );

    // 2. End to end on the fixture bundle.
    let n = arg("--e2e-iters", 30);
    let bundle = Bundle::open(root.join("tests/fixtures/policy/tiny_a15_f32"), None).unwrap();
    let policy = Policy::load(&bundle, PolicyOptions::default()).unwrap();
    let mut one_view = obs.clone();
    one_view.views.truncate(1);
    let name = format!("internvla-bench/{}/e2e", std::process::id());
    let stop = AtomicBool::new(false);
    let (tx, rx) = std::sync::mpsc::channel();
    // The two paths alternate call by call (in-process, then through the service, same noise
    // seed), so a burst of load on the shared machine hits both alike.
    let (direct, via): (Vec<f64>, Vec<f64>) = std::thread::scope(|s| {
        s.spawn(|| {
            let mut server = Server::open(ServerOptions::new(&name), 50, 32).unwrap();
            tx.send(()).unwrap();
            server
                .run(&Backend::Policy(&policy), &|| !stop.load(Ordering::Relaxed))
                .unwrap();
        });
        rx.recv().unwrap();
        let client = ServiceClient::connect(&name, Duration::from_secs(60)).unwrap();
        let pairs: Vec<(f64, f64)> = (0..n + 3)
            .map(|i| {
                let noise = Noise::Seed(i as u64);
                let t = Instant::now();
                policy.infer_with(&one_view, &noise).unwrap();
                let direct_ms = t.elapsed().as_secs_f64() * 1e3;
                let t = Instant::now();
                client.infer(&one_view, Some(&noise)).unwrap();
                (direct_ms, t.elapsed().as_secs_f64() * 1e3)
            })
            .skip(3)
            .collect();
        stop.store(true, Ordering::Relaxed);
        pairs.into_iter().unzip()
    });
    let (d, v) = (summary(direct), summary(via));
    println!(
        "end to end, tiny_a15_f32, 1 view 224², {n} steps after 3 warm-up: in-process p50 {:.2} ms p99 {:.2} ms | through the service p50 {:.2} ms p99 {:.2} ms: {:+.3} ms at p50 ({:.3}×), calls alternating",
        d.0, d.1, v.0, v.1, v.0 - d.0, v.0 / d.0
    );
}
