//! Core op benchmarks at Qwen3.5-2B shapes on CPU (issue 2): GEMM, the gated delta rule, one
//! Gated DeltaNet layer and one gated full-attention layer, each against its PyTorch (or
//! numpy/OpenBLAS) baseline measured in the same run; and, without a baseline, GEMM with bf16
//! weights (widened to f32, and the bf16-fast mode's bf16 products on this CPU's bf16 kernel, two
//! threads and one: compare its GFLOP/s with the `vdpbf16ps`/AMX peak the control-step bench
//! prints) and on one thread, and the small ops of a Gated DeltaNet layer one by one.
//!
//! `cargo bench -p internvla-model --bench core_ops` (set INTERNVLA_PYTHON for the baseline).

mod common;

use criterion::Criterion;
use internvla_model::config::{Qwen35Config, TextModelConfig};
use internvla_model::qwen35::{AttentionScope, GatedAttention, GatedDeltaNet};
use internvla_model::rope::{MultimodalRope, Positions, RopeFrequencies};
use internvla_model::weights::{synthetic, WeightDTypePolicy};
use internvla_model::{DType, DeltaRuleMode, Device, Tensor};

const CPU: Device = Device::Cpu;

fn random(shape: &[usize], seed: u64, scale: f32) -> Tensor {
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
    Tensor::from_f32(data, shape.to_vec(), &CPU).expect("tensor")
}

fn config_2b() -> TextModelConfig {
    let json = r#"{"model_type": "qwen3_5_text", "vocab_size": 1024, "hidden_size": 2048, "intermediate_size": 6144,
        "num_hidden_layers": 4, "num_attention_heads": 8, "num_key_value_heads": 2, "head_dim": 256,
        "linear_num_key_heads": 16, "linear_num_value_heads": 16, "linear_key_head_dim": 128, "linear_value_head_dim": 128,
        "rope_parameters": {"rope_type": "default", "rope_theta": 1e7, "partial_rotary_factor": 0.25, "mrope_section": [11, 11, 10]}}"#;
    Qwen35Config::from_json(json, "2B shapes")
        .and_then(|c| c.text("2B shapes"))
        .expect("2B config")
}

fn main() {
    // The linear shape classes of the model: text MLP up/gate (prefix 100 and 612 tokens) and
    // down, expert MLP (100 and 50 tokens), vision MLP (512 patches), a wide 8192 output.
    let gemms = [
        (100usize, 2048usize, 6144usize),
        (612, 2048, 6144),
        (100, 6144, 2048),
        (100, 1024, 3072),
        (50, 1024, 3072),
        (512, 1024, 4096),
        (100, 1024, 8192),
    ];
    let lens = [100usize, 612];
    let mut args = vec![
        "--threads".to_string(),
        rayon::current_num_threads().to_string(),
    ];
    for (m, k, n) in gemms {
        args.extend(["--gemm".into(), format!("{m},{k},{n}")]);
    }
    for t in lens {
        args.extend([
            "--gdn-kernel".into(),
            t.to_string(),
            "--gdn-layer".into(),
            t.to_string(),
        ]);
    }
    args.extend(["--attn-layer".into(), "612".into()]);
    let baseline: std::collections::BTreeMap<String, f64> =
        common::baselines("bench_baselines.py", &args);

    let mut c = Criterion::default().configure_from_args();
    for (m, k, n) in gemms {
        let x = random(&[m, k], 1, 1.0);
        let w = random(&[n, k], 2, 0.02);
        // The model's linear layers hold packed weights (`Linear::load`); faer is the general path.
        let packed = w.pack_for_cpu_linear().expect("pack");
        for (label, weight) in [("packed", &packed), ("faer", &w)] {
            common::bench(
                &mut c,
                "gemm",
                &format!("{label}_{m}x{k}x{n}"),
                2.0 * (m * k * n) as f64,
                || {
                    std::hint::black_box(x.linear(weight, None).expect("linear"));
                },
            );
        }
    }
    // bf16-stored weights (`WeightDTypePolicy::KeepBf16Matrices`): widened per block (packed) or
    // per call (faer); and one thread, against the two of the rest.
    let one_thread = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("1-thread pool");
    for (m, k, n) in [
        (100usize, 2048usize, 6144usize),
        (612, 2048, 6144),
        (100, 1024, 3072),
    ] {
        let x = random(&[m, k], 1, 1.0);
        let w = random(&[n, k], 2, 0.02);
        let w16 = w.to_dtype(DType::BF16).expect("bf16");
        let packed = w.pack_for_cpu_linear().expect("pack");
        let packed16 = w16.pack_for_cpu_linear().expect("pack bf16");
        // The fast mode's bf16-compute product (x rounded to bf16, f32 accumulation).
        let fast = w16.prepare_linear_weight_bf16().expect("bf16-fast");
        let flops = 2.0 * (m * k * n) as f64;
        for (label, weight) in [("packed", &packed16), ("faer", &w16), ("fast", &fast)] {
            common::bench(
                &mut c,
                "gemm_bf16",
                &format!("{label}_{m}x{k}x{n}"),
                flops,
                || {
                    std::hint::black_box(x.linear(weight, None).expect("linear"));
                },
            );
        }
        for (label, weight) in [("packed", &packed), ("faer", &w), ("bf16_fast", &fast)] {
            common::bench(
                &mut c,
                "gemm_1t",
                &format!("{label}_{m}x{k}x{n}"),
                flops,
                || {
                    one_thread
                        .install(|| std::hint::black_box(x.linear(weight, None).expect("linear")));
                },
            );
        }
    }
    // Gated delta rule kernel: 16 heads, Dk = Dv = 128; ~6·Dk·Dv FLOP per token-head.
    for t in lens {
        let q = random(&[t, 16, 128], 3, 1.0)
            .l2_norm(1e-6)
            .and_then(|q| q.affine(1.0 / 128f32.sqrt(), 0.0))
            .expect("q");
        let k = random(&[t, 16, 128], 4, 1.0).l2_norm(1e-6).expect("k");
        let v = random(&[t, 16, 128], 5, 1.0);
        let g = random(&[t, 16], 6, 1.0).affine(1.0, -1.0).expect("g");
        let beta = random(&[t, 16], 7, 0.5).affine(1.0, 0.5).expect("beta");
        let flops = 6.0 * (t * 16 * 128 * 128) as f64;
        for (label, mode) in [
            ("chunked", DeltaRuleMode::Chunked(64)),
            ("recurrent", DeltaRuleMode::Recurrent),
        ] {
            common::bench(
                &mut c,
                "gdn_kernel",
                &format!("{label}_T{t}"),
                flops,
                || {
                    std::hint::black_box(
                        Tensor::gated_delta_rule(&q, &k, &v, &g, &beta, None, mode).expect("rule"),
                    );
                },
            );
        }
    }
    let cfg = config_2b();
    let gdn = synthetic::synthesize(&CPU, 11, WeightDTypePolicy::F32, |w| {
        GatedDeltaNet::load(&w.pp("linear_attn"), &cfg)
    })
    .expect("gdn");
    for t in lens {
        let x = random(&[t, 2048], 8, 1.0);
        // Projections dominate: 2·T·hidden·(qkv 6144 + z 2048 + b,a 32 + out 2048).
        let flops =
            2.0 * (t * 2048 * (6144 + 2048 + 32 + 2048)) as f64 + 6.0 * (t * 16 * 128 * 128) as f64;
        common::bench(&mut c, "gdn_layer", &format!("T{t}"), flops, || {
            std::hint::black_box(
                gdn.forward(&x, None, DeltaRuleMode::Chunked(64))
                    .expect("gdn layer"),
            );
        });
    }
    // The small ops of one Gated DeltaNet layer at T = 612 (2048 → conv channels 6144, 16
    // heads of 128), memory-bound: "FLOP" here counts one per element written (the conv: its
    // 4 multiply-adds and the SiLU, 9).
    let t = 612;
    let mixed = random(&[t, 6144], 13, 1.0);
    let conv_w = random(&[6144, 4], 14, 0.5);
    let (conv, _) = mixed.causal_conv1d_silu(&conv_w, None).expect("conv");
    let q = conv
        .narrow(1, 0, 2048)
        .and_then(|q| q.reshape([t, 16, 128]))
        .expect("q");
    let z = random(&[t * 16, 128], 15, 1.0);
    let x = random(&[t, 2048], 16, 1.0);
    let (norm_weight_128, norm_weight_2048) = (
        random(&[128], 17, 0.1).affine(1.0, 1.0).expect("w"),
        random(&[2048], 18, 0.1).affine(1.0, 1.0).expect("w"),
    );
    let gate_logits = random(&[t, 16], 19, 1.0);
    let elems = |shape: &[usize]| shape.iter().product::<usize>() as f64;
    type Op<'a> = Box<dyn Fn() -> Tensor + 'a>;
    let ops: [(&str, f64, Op); 9] = [
        (
            "conv1d_silu_T612x6144",
            elems(&[t, 6144]) * 9.0,
            Box::new(|| mixed.causal_conv1d_silu(&conv_w, None).expect("conv").0),
        ),
        (
            "narrow_T612x2048",
            elems(&[t, 2048]),
            Box::new(|| conv.narrow(1, 0, 2048).expect("narrow")),
        ),
        (
            "l2_norm_T612x16x128",
            elems(&[t, 2048]),
            Box::new(|| q.l2_norm(1e-6).expect("l2")),
        ),
        (
            "gated_rms_norm_T612x16x128",
            elems(&[t, 2048]),
            Box::new(|| {
                z.gated_rms_norm(&z, &norm_weight_128, 1e-6)
                    .expect("gated norm")
            }),
        ),
        (
            "sigmoid_T612x16",
            elems(&[t, 16]),
            Box::new(|| gate_logits.sigmoid().expect("sigmoid")),
        ),
        (
            "silu_T612x6144",
            elems(&[t, 6144]),
            Box::new(|| mixed.silu().expect("silu")),
        ),
        (
            "mul_T612x6144",
            elems(&[t, 6144]),
            Box::new(|| mixed.mul(&mixed).expect("mul")),
        ),
        (
            "add_T612x2048",
            elems(&[t, 2048]),
            Box::new(|| x.add(&x).expect("add")),
        ),
        (
            "rms_norm_T612x2048",
            elems(&[t, 2048]),
            Box::new(|| x.rms_norm(&norm_weight_2048, 1e-6).expect("rms norm")),
        ),
    ];
    for (name, flops, op) in &ops {
        common::bench(&mut c, "gdn_ops", name, *flops, || {
            std::hint::black_box(op());
        });
    }
    let attn = synthetic::synthesize(&CPU, 12, WeightDTypePolicy::F32, |w| {
        GatedAttention::load(&w.pp("self_attn"), &cfg)
    })
    .expect("attn");
    let rope = MultimodalRope::new(
        cfg.rope_theta,
        cfg.rotary_dim,
        cfg.mrope_section,
        RopeFrequencies::Exact,
    );
    let t = 612;
    let (cos, sin) = rope.cos_sin(&Positions::text(0, t), &CPU).expect("rope");
    let x = random(&[t, 2048], 9, 1.0);
    let flops =
        2.0 * (t * 2048 * (4096 + 512 + 512 + 2048)) as f64 + 4.0 * (t * t * 8 * 256) as f64 / 2.0;
    common::bench(&mut c, "attn_layer", &format!("T{t}"), flops, || {
        std::hint::black_box(
            attn.forward(&x, &cos, &sin, None, AttentionScope::Causal)
                .expect("attention layer"),
        );
    });
    c.final_summary();

    common::report("core ops, CPU", &baseline, |case| {
        let (group, name) = case.split_once('/').unwrap_or((case, ""));
        match group {
            "gemm" => {
                let dims = name.rsplit('_').next().unwrap_or(name).replace('x', "_");
                vec![
                    ("numpy/OpenBLAS".into(), format!("gemm_numpy_{dims}")),
                    ("torch".into(), format!("gemm_torch_{dims}")),
                ]
            }
            "gdn_kernel" => vec![(
                "torch_chunk_gated_delta_rule".into(),
                format!("gdn_kernel_{}", name.rsplit('T').next().unwrap_or("")),
            )],
            "gdn_layer" => vec![(
                "HF Qwen3_5GatedDeltaNet".into(),
                format!("gdn_layer_{}", name.trim_start_matches('T')),
            )],
            "attn_layer" => vec![(
                "HF Qwen3_5Attention sdpa".into(),
                format!("attn_layer_{}", name.trim_start_matches('T')),
            )],
            _ => vec![],
        }
    });
}
