//! The wgpu backend against the CPU backend, in the same run on the same machine: per op (GEMM
//! with f32 and bf16 weights, attention, the gated delta rule, norms, rope, conv) and per flow
//! step of the whole tiny A1.5 policy (its 10-step denoising), best of N, with the dispatches
//! and submissions each takes. On lavapipe (software Vulkan) the wgpu numbers measure the
//! kernels' correctness path, not a GPU.
//!
//! `cargo bench -p internvla-model --bench wgpu_ops --features wgpu`

use internvla_model::backend::wgpu::{adapters_report, dispatch_stats, synchronize};
use internvla_model::policy::{
    A15Config, A15Options, A15Policy, PolicyWeights, SamplerOptions, StageTimings, VlmAssets,
};
use internvla_model::{AttentionMask, DType, DeltaRuleMode, Device, Positions, Tensor};
use std::path::PathBuf;
use std::time::Instant;

const GPU: Device = Device::Wgpu(0);
const ROUNDS: usize = 5;

fn random(shape: &[usize], seed: u64, scale: f32, device: &Device) -> Tensor {
    let mut s = seed;
    let n: usize = shape.iter().product();
    let data = (0..n)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 2.0 * scale
        })
        .collect();
    Tensor::from_f32(data, shape.to_vec(), device).expect("tensor")
}

/// Best of ROUNDS wall times (ms) of `f` on `device`, after one warm-up; the wgpu queue is
/// drained inside each timing. Also the dispatches and submissions of one call.
fn time(device: &Device, mut f: impl FnMut() -> Tensor) -> (f64, [u64; 2]) {
    let sync = |t: Tensor| {
        if let Device::Wgpu(n) = device {
            synchronize(*n).expect("sync");
        }
        drop(t);
    };
    sync(f());
    let before = dispatch_stats(0);
    let mut best = f64::INFINITY;
    for _ in 0..ROUNDS {
        let start = Instant::now();
        sync(f());
        best = best.min(start.elapsed().as_secs_f64() * 1e3);
    }
    let after = dispatch_stats(0);
    let per = |a: u64, b: u64| (a - b) / ROUNDS as u64;
    (
        best,
        [
            per(after.dispatches, before.dispatches),
            per(after.submissions, before.submissions),
        ],
    )
}

fn report(name: &str, op: impl Fn(&Device) -> Box<dyn FnMut() -> Tensor>) {
    let (cpu, _) = time(&Device::Cpu, op(&Device::Cpu));
    let (gpu, [dispatches, submissions]) = time(&GPU, op(&GPU));
    println!(
        "{name:<44} cpu {cpu:>9.2} ms   wgpu {gpu:>9.2} ms   wgpu/cpu {:>7.2}x   {dispatches} dispatches, {submissions} submissions",
        gpu / cpu
    );
}

fn ops() {
    for (m, k, n) in [(50, 1024, 1024), (256, 512, 512)] {
        for dtype in [DType::F32, DType::BF16] {
            report(&format!("linear {m}x{k}x{n} ({dtype} weight)"), |d| {
                let x = random(&[m, k], 1, 1.0, d);
                let w = random(&[n, k], 2, 0.05, d).to_dtype(dtype).unwrap();
                Box::new(move || x.linear(&w, None).unwrap())
            });
        }
    }
    let (l, heads, kv, hd) = (256, 8, 2, 128);
    report(
        &format!("attention causal {l}x{l}, {heads}/{kv} heads, d {hd}"),
        |d| {
            let q = random(&[l, heads, hd], 3, 1.0, d);
            let k = random(&[l, kv, hd], 4, 1.0, d);
            let v = random(&[l, kv, hd], 5, 1.0, d);
            Box::new(move || {
                Tensor::attention(&q, &k, &v, AttentionMask::Causal { offset: 0 }, 0.088).unwrap()
            })
        },
    );
    let (len, h, dk) = (128, 8, 128);
    report(
        &format!("gated delta rule {len} tokens, {h} heads, 128x128"),
        |d| {
            let q = random(&[len, h, dk], 6, 1.0, d).l2_norm(1e-6).unwrap();
            let k = random(&[len, h, dk], 7, 1.0, d).l2_norm(1e-6).unwrap();
            let v = random(&[len, h, dk], 8, 1.0, d);
            let g = random(&[len, h], 9, 0.5, d).affine(1.0, -0.6).unwrap();
            let beta = random(&[len, h], 10, 0.5, d).sigmoid().unwrap();
            Box::new(move || {
                Tensor::gated_delta_rule(&q, &k, &v, &g, &beta, None, DeltaRuleMode::Chunked(64))
                    .unwrap()
                    .0
            })
        },
    );
    report("rms_norm 256x2048", |d| {
        let x = random(&[256, 2048], 11, 1.0, d);
        let w = random(&[2048], 12, 1.0, d);
        Box::new(move || x.rms_norm(&w, 1e-6).unwrap())
    });
    report("rope 256 tokens x 8 heads x 256 (64 rotary)", |d| {
        let x = random(&[256, 8, 256], 13, 1.0, d);
        let c = random(&[256, 64], 14, 1.0, d);
        let s = random(&[256, 64], 15, 1.0, d);
        Box::new(move || x.rope(&c, &s, 64).unwrap())
    });
    report("causal conv1d 256x6144, kernel 4", |d| {
        let x = random(&[256, 6144], 16, 1.0, d);
        let w = random(&[6144, 4], 17, 0.5, d);
        Box::new(move || x.causal_conv1d_silu(&w, None).unwrap().0)
    });
}

/// One 10-step denoising of the tiny A1.5 fixture (prefix computed once, outside the timing).
fn flow_steps() {
    let dir =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/policy/tiny_a15_f32");
    let mut results = Vec::new();
    for device in [Device::Cpu, GPU] {
        let cfg = A15Config::from_path(&dir).expect("config");
        let steps = cfg.num_inference_steps;
        let vlm = VlmAssets::open(dir.join("vlm")).expect("vlm");
        // The expert is a decoder stack as deep as the language model.
        let layers = vlm.config().text_config.num_hidden_layers;
        let weights = PolicyWeights::open(dir.join("model.safetensors")).expect("weights");
        let options = A15Options {
            device,
            ..Default::default()
        };
        let (model, _) = A15Policy::load(cfg, &vlm, &weights, options).expect("load");
        let ids: Vec<u32> = (0..48).map(|i| 10 + i % 40).collect();
        let embeds = model.text_embeddings(&ids).expect("embed");
        let positions = Positions::text(0, ids.len());
        let prefix = model.prefix(&embeds, &positions, None).expect("prefix");
        let chunk = model.config().chunk_size;
        let width = model.config().max_action_dim;
        let noise = random(&[chunk, width], 18, 1.0, &device);
        let (ms, work) = time(&device, || {
            model
                .denoise(
                    &prefix,
                    &noise,
                    &SamplerOptions::default(),
                    &mut StageTimings::default(),
                    None,
                )
                .expect("denoise")
        });
        results.push((ms, work, steps, layers));
    }
    let (cpu, _, steps, layers) = results[0];
    let (gpu, [dispatches, submissions], _, _) = results[1];
    println!(
        "{:<44} cpu {:>9.2} ms   wgpu {:>9.2} ms   wgpu/cpu {:>7.2}x   {} dispatches/step ({} per expert layer of {layers}), {} submissions/denoise",
        format!("tiny A1.5 flow step (of {steps})"),
        cpu / steps as f64,
        gpu / steps as f64,
        gpu / cpu,
        dispatches / steps as u64,
        dispatches / (steps * layers.max(1)) as u64,
        submissions
    );
}

fn main() {
    match adapters_report().first() {
        Some(a) => println!(
            "adapter wgpu:0 {} ({}, {}, {}); best of {ROUNDS}; the machine is shared and noisy",
            a.name, a.backend, a.device_type, a.driver
        ),
        None => {
            eprintln!("no wgpu adapter: install mesa-vulkan-drivers libvulkan1 (lavapipe)");
            std::process::exit(1);
        }
    }
    ops();
    flow_steps();
}
