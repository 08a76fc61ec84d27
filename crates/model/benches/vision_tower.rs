//! The Qwen3.5-2B-shaped vision tower on CPU (issue 3): depth 24, hidden 1024, 16 heads, MLP 4096,
//! out 2048, patch 16, on two 256×256 views (grids 1×16×16, 512 patches → 128 LLM tokens), with
//! seeded synthetic weights. Prints time and GFLOP/s, and transformers' Qwen3_5VisionModel (f32,
//! sdpa) measured in the same run as the baseline.
//!
//! `cargo bench -p internvla-model --bench vision_tower` (set INTERNVLA_PYTHON for the baseline).

mod common;

use criterion::Criterion;
use internvla_model::config::Qwen35VisionConfig;
use internvla_model::vision::VisionTower;
use internvla_model::weights::{synthetic, WeightDTypePolicy};
use internvla_model::{Device, Tensor};
use std::collections::BTreeMap;

const CPU: Device = Device::Cpu;
const VIEWS: usize = 2;

fn config_2b() -> Qwen35VisionConfig {
    serde_json::from_str(
        r#"{"depth": 24, "hidden_size": 1024, "intermediate_size": 4096, "num_heads": 16, "patch_size": 16,
            "temporal_patch_size": 2, "spatial_merge_size": 2, "out_hidden_size": 2048, "num_position_embeddings": 2304}"#,
    )
    .expect("2B vision config")
}

/// FLOPs of one forward: GEMMs (patch embed, qkv, proj, MLP, merger) and attention (QKᵀ, PV).
fn flops(cfg: &Qwen35VisionConfig, views: usize, side: usize) -> f64 {
    let per_view = side * side;
    let n = (views * per_view) as f64;
    let (vh, vi) = (cfg.hidden_size as f64, cfg.intermediate_size as f64);
    let patch_dim = (3 * cfg.temporal_patch_size * cfg.patch_size * cfg.patch_size) as f64;
    let block =
        2.0 * n * vh * (3.0 * vh + vh + 2.0 * vi) + 4.0 * (views * per_view * per_view) as f64 * vh;
    let merged = 4.0 * vh;
    let merger = 2.0 * (n / 4.0) * merged * (merged + cfg.out_hidden_size as f64);
    2.0 * n * patch_dim * vh + cfg.depth as f64 * block + merger
}

fn baseline() -> BTreeMap<String, f64> {
    let threads = rayon::current_num_threads().to_string();
    common::baselines(
        "bench_vision_baseline.py",
        &[
            "--threads".into(),
            threads,
            "--views".into(),
            VIEWS.to_string(),
        ],
    )
}

fn main() {
    let base = baseline();
    let cfg = config_2b();
    let tower = synthetic::synthesize(&CPU, 31, WeightDTypePolicy::F32, |w| {
        VisionTower::load(&w.pp("model.visual"), &cfg)
    })
    .expect("tower");
    let grids = vec![[1, 16, 16]; VIEWS];
    let rows = VIEWS * 256;
    let mut s = 7u64;
    let data: Vec<f32> = (0..rows * tower.patch_dim())
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 40) as f32 / (1u64 << 23) as f32 - 1.0
        })
        .collect();
    let pixels = Tensor::from_f32(data, [rows, tower.patch_dim()], &CPU).expect("pixels");
    let total = flops(&cfg, VIEWS, 16);
    let mut c = Criterion::default().configure_from_args();
    common::bench(
        &mut c,
        "vision_tower",
        &format!("2B_{VIEWS}x256"),
        total,
        || {
            std::hint::black_box(tower.forward(&pixels, &grids, None).expect("tower"));
        },
    );
    c.final_summary();
    println!("FLOP per forward: {:.1} G", total / 1e9);
    common::report("Qwen3.5-2B vision tower, CPU", &base, |_| {
        vec![(
            "HF Qwen3_5VisionModel sdpa".into(),
            format!("vision_tower_{VIEWS}x256"),
        )]
    });
}
