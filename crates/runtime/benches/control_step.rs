//! One full A1.5 control step at the real InternVLA-A1.5-2B shapes on CPU, with seeded random
//! weights drawn on the fly (nothing downloaded): two 224×224 views, a 14-dim aloha state, 10
//! Euler steps. Prints per-stage times (best of N), peak memory, and the PyTorch-eager baseline
//! of the same step measured in the same run (`python/training/bench_policy_baseline.py`, run
//! first so the two models are never in memory together).
//!
//! `cargo bench -p internvla-runtime --bench control_step [-- --repeats N --no-baseline]`

use internvla_model::config::Qwen35Config;
use internvla_model::policy::{
    A15Config, A15Options, A15Policy, PolicyWeights, PreprocessorConfig, RgbImage, VlmAssets,
};
use internvla_runtime::{
    Embodiment, Noise, Observation, Policy, PolicyOptions, StateActionMap, Stats,
};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

/// The allocator the CLI runs with, so the numbers are the CLI's.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn peak_rss_mb() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map_or(0.0, |kb| kb / 1024.0)
}

/// The Qwen3.5-2B VLM config (official_model.md §1.2) with the tiny fixture tokenizer's special
/// token ids, and a 250368-row embedding (248320 + the action-token resize).
fn vlm_config_2b(tiny: &std::path::Path) -> Qwen35Config {
    let mut v: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(tiny.join("config.json")).expect("tiny vlm config"),
    )
    .expect("json");
    v["text_config"] = serde_json::json!({
        "model_type": "qwen3_5_text", "vocab_size": 250368, "hidden_size": 2048, "intermediate_size": 6144,
        "num_hidden_layers": 24, "full_attention_interval": 4, "num_attention_heads": 8, "num_key_value_heads": 2,
        "head_dim": 256, "linear_num_key_heads": 16, "linear_num_value_heads": 16, "linear_key_head_dim": 128,
        "linear_value_head_dim": 128, "linear_conv_kernel_dim": 4, "rms_norm_eps": 1e-6, "tie_word_embeddings": true,
        "rope_parameters": {"rope_type": "default", "rope_theta": 1e7, "partial_rotary_factor": 0.25, "mrope_section": [11, 11, 10], "mrope_interleaved": true}
    });
    v["vision_config"] = serde_json::json!({
        "depth": 24, "hidden_size": 1024, "intermediate_size": 4096, "num_heads": 16, "patch_size": 16,
        "temporal_patch_size": 2, "spatial_merge_size": 2, "out_hidden_size": 2048, "num_position_embeddings": 2304,
        "hidden_act": "gelu_pytorch_tanh", "in_channels": 3
    });
    v["tie_word_embeddings"] = true.into();
    Qwen35Config::from_json(&v.to_string(), "2B shapes").expect("2B config")
}

fn baseline(repeats: usize) -> Option<serde_json::Value> {
    let py = std::env::var_os("INTERNVLA_PYTHON")
        .map(PathBuf::from)
        .or_else(|| {
            let v = root().join(".venv/bin/python");
            v.is_file().then_some(v)
        })?;
    eprintln!(
        "baseline: {} python/training/bench_policy_baseline.py --repeats {repeats} --threads {}",
        py.display(),
        rayon::current_num_threads()
    );
    let out = std::process::Command::new(py)
        .arg(root().join("python/training/bench_policy_baseline.py"))
        .args([
            "--repeats",
            &repeats.to_string(),
            "--threads",
            &rayon::current_num_threads().to_string(),
        ])
        .current_dir(root())
        .output()
        .ok()?;
    if !out.status.success() {
        eprintln!("baseline failed:\n{}", String::from_utf8_lossy(&out.stderr));
        return None;
    }
    let text = String::from_utf8_lossy(&out.stdout);
    text.lines()
        .rev()
        .find(|l| l.starts_with('{'))
        .and_then(|l| serde_json::from_str(l).ok())
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let repeats = args
        .iter()
        .position(|a| a == "--repeats")
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(3usize);
    let base = if args.iter().any(|a| a == "--no-baseline") {
        None
    } else {
        baseline(repeats)
    };

    let tiny = root().join("tests/fixtures/policy/tiny_a15_bf16");
    let vlm = vlm_config_2b(&tiny.join("vlm"));
    let mut cfg_json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(tiny.join("config.json")).expect("config"))
            .expect("json");
    cfg_json["action_expert_hidden_size"] = 1024.into();
    cfg_json["action_expert_intermediate_size"] = 3072.into();
    let cfg = A15Config::from_json(&cfg_json.to_string(), "2B policy").expect("policy config");

    let t0 = Instant::now();
    // The tiny fixture's tokenizer and template with the 2B configs and the Qwen3.5 processor.
    let assets = VlmAssets::with_config(tiny.join("vlm"), vlm)
        .expect("2B VLM assets")
        .with_preprocessor(PreprocessorConfig::qwen35());
    let (model, _) = A15Policy::load(
        cfg,
        &assets,
        &PolicyWeights::Random { seed: 2026 },
        A15Options::default(),
    )
    .expect("model");
    let build_s = t0.elapsed().as_secs_f64();
    let emb = Embodiment::from_path(&tiny.join("embodiment.toml")).expect("embodiment");
    // With a baseline, its stats and state: the same state bins, so the same prompt on both sides.
    let stats = match base.as_ref().map(|b| b["stats"].to_string()) {
        Some(json) => Stats::from_json(&json).expect("baseline stats"),
        None => Stats::from_path(&tiny.join("stats.json")).expect("stats"),
    };
    let state: Vec<f32> = match base.as_ref().and_then(|b| b["state"].as_array()) {
        Some(values) => values
            .iter()
            .map(|v| v.as_f64().expect("baseline state value") as f32)
            .collect(),
        None => (0..14).map(|i| 0.05 * i as f32 - 0.3).collect(),
    };
    let map = StateActionMap::new(emb, &stats, 32, 32).expect("map");
    let policy = Policy::from_model(model, map, PolicyOptions::default(), "synthetic-2b".into());

    let mut rng = internvla_model::rng::SeededRng::new(5);
    let mut frame = |name: &str| {
        RgbImage::new(
            name,
            224,
            224,
            (0..224 * 224 * 3)
                .map(|_| (rng.next_u64() % 256) as u8)
                .collect(),
        )
        .expect("frame")
    };
    let obs = Observation {
        views: vec![
            ("cam_high".into(), frame("cam_high")),
            ("cam_left_wrist".into(), frame("cam_left_wrist")),
        ],
        state,
        task: "pick up the red cube and place it in the bowl".into(),
        control_mode: None,
        stamp_ns: None,
    };
    let prompt_len = policy.prepare(&obs).expect("prepare").ids.len();
    let mut best: BTreeMap<String, f64> = BTreeMap::new();
    for run in 0..=repeats {
        let chunk = policy
            .infer_with(&obs, &Noise::Seed(0))
            .expect("control step");
        assert!(
            chunk.actions.iter().all(|v| v.is_finite()),
            "non-finite actions"
        );
        eprintln!(
            "run {run}: total {:.0} ms",
            chunk.header.timings_ms["total"]
        );
        if run == 0 {
            continue; // warm-up
        }
        for (k, v) in chunk.header.timings_ms {
            let e = best.entry(k).or_insert(f64::INFINITY);
            *e = e.min(v);
        }
    }
    let steps: f64 = (0..10).map(|k| best[&format!("step_{k}")]).sum();
    best.insert("steps_total".into(), steps);

    println!("\nInternVLA-A1.5-2B shapes, one control step on CPU, f32, {} threads, 2 views 224×224, prompt {prompt_len} tokens", rayon::current_num_threads());
    println!(
        "weights: seeded random, built in {build_s:.1} s; peak RSS {:.0} MB",
        peak_rss_mb()
    );
    println!("Rust: best of {repeats} after 1 warm-up; baseline: PyTorch eager (official standard path: foresight recomputed each step), same run");
    let base_stages = base
        .as_ref()
        .and_then(|b| b.get("stages_ms"))
        .cloned()
        .unwrap_or_default();
    if let Some(b) = &base {
        println!(
            "baseline: best of {} runs, prompt {} tokens, peak RSS {} MB, torch {}",
            b["repeats"], b["prompt_len"], b["peak_rss_mb"], b["torch"]
        );
    }
    println!(
        "{:<12} {:>10} {:>12} {:>9}",
        "stage", "rust ms", "pytorch ms", "speed-up"
    );
    let mut order: Vec<String> = vec![
        "preprocess".into(),
        "vision".into(),
        "prefix".into(),
        "foresight".into(),
    ];
    order.extend((0..10).map(|k| format!("step_{k}")));
    order.extend(["steps_total".into(), "post".into(), "total".into()]);
    for stage in order {
        let r = best.get(&stage).copied().unwrap_or(f64::NAN);
        match base_stages.get(&stage).and_then(|v| v.as_f64()) {
            Some(p) => println!("{stage:<12} {r:>10.1} {p:>12.1} {:>8.2}x", p / r),
            None => println!("{stage:<12} {r:>10.1} {:>12}", "-"),
        }
    }
}
