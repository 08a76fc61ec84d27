//! One full A1.5 control step at the real InternVLA-A1.5-2B shapes on CPU, with seeded random
//! weights drawn on the fly (nothing downloaded): two 224×224 views, a 14-dim aloha state, 10
//! Euler steps, in both of our CPU precisions (f32 parity and bf16-fast), against PyTorch eager
//! f32 and bf16 (`python/training/bench_policy_baseline.py`), all in one run. Prints per-stage
//! times (best of N), peak RSS, achieved GFLOP/s and the fraction of the peak measured here, and
//! a small-preset check that both sides compute the same result (the tiny policy bundles against
//! their PyTorch goldens, f32 and bf16-fast). Then both of our modes again on one thread, against
//! the one-thread peaks (`--no-one-thread` skips it).
//!
//! Each side runs in its own process, one after another (never two models in memory; peak RSS
//! per mode): PyTorch as a Python subprocess, each of our modes as this binary re-run with
//! `--child MODE`.
//!
//! `cargo bench -p internvla-runtime --bench control_step [-- --repeats N --no-baseline --no-one-thread
//!  --json FILE --modes bf16-fast,f32]`

use internvla_model::config::Qwen35Config;
use internvla_model::cpu_kernels::{self, Peak};
use internvla_model::policy::{
    A15Config, A15Options, A15Policy, PolicyWeights, PreprocessorConfig, RgbImage, VlmAssets,
    WeightDTypePolicy,
};
use internvla_runtime::{
    Embodiment, Noise, Observation, Policy, PolicyOptions, StateActionMap, Stats,
};
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[path = "control_step/parts.rs"]
mod parts;
use parts::{flops, preset_check, Args};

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

/// The PyTorch-eager baseline at `dtype` ("float32" or "bfloat16"), as its JSON line.
fn torch_baseline(repeats: usize, dtype: &str) -> Option<Value> {
    let py = std::env::var_os("INTERNVLA_PYTHON")
        .map(PathBuf::from)
        .or_else(|| {
            let v = root().join(".venv/bin/python");
            v.is_file().then_some(v)
        })?;
    let threads = rayon::current_num_threads().to_string();
    eprintln!(
        "baseline: {} python/training/bench_policy_baseline.py --repeats {repeats} --threads {threads} --dtype {dtype}",
        py.display()
    );
    let out = std::process::Command::new(py)
        .arg(root().join("python/training/bench_policy_baseline.py"))
        .args([
            "--repeats",
            &repeats.to_string(),
            "--threads",
            &threads,
            "--dtype",
            dtype,
        ])
        .current_dir(root())
        .stderr(std::process::Stdio::inherit())
        .output()
        .ok()?;
    if !out.status.success() {
        eprintln!("baseline {dtype} failed ({})", out.status);
        return None;
    }
    last_json_line(&String::from_utf8_lossy(&out.stdout))
}

fn last_json_line(text: &str) -> Option<Value> {
    text.lines()
        .rev()
        .find(|l| l.starts_with('{'))
        .and_then(|l| serde_json::from_str(l).ok())
}

/// `--child MODE`: builds our model in `mode`, runs 1 + `repeats` control steps, prints one JSON
/// line (best stage times, peak RSS, prompt length, build time, the warm-up's actions).
fn child(mode: &str, repeats: usize, inputs: Option<&Path>) {
    let dtype = match mode {
        "f32" => WeightDTypePolicy::F32,
        "bf16-fast" => WeightDTypePolicy::Bf16Fast,
        other => panic!("--child {other}: expected f32 or bf16-fast"),
    };
    let base: Option<Value> = inputs.map(|p| {
        serde_json::from_str(&std::fs::read_to_string(p).expect("inputs file"))
            .expect("inputs json")
    });
    let tiny = root().join("tests/fixtures/policy/tiny_a15_bf16");
    let vlm = vlm_config_2b(&tiny.join("vlm"));
    let mut cfg_json: Value =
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
    let options = A15Options {
        dtype,
        ..Default::default()
    };
    let (model, _) = A15Policy::load(cfg, &assets, &PolicyWeights::Random { seed: 2026 }, options)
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
    let mut warmup_actions = Vec::new();
    for run in 0..=repeats {
        let chunk = policy
            .infer_with(&obs, &Noise::Seed(0))
            .expect("control step");
        assert!(
            chunk.actions.iter().all(|v| v.is_finite()),
            "non-finite actions"
        );
        eprintln!(
            "{mode} run {run}: total {:.0} ms",
            chunk.header.timings_ms["total"]
        );
        if run == 0 {
            warmup_actions = chunk.actions_model.clone();
            continue; // warm-up
        }
        for (k, v) in chunk.header.timings_ms {
            let e = best.entry(k).or_insert(f64::INFINITY);
            *e = e.min(v);
        }
    }
    let steps: f64 = (0..10).map(|k| best[&format!("step_{k}")]).sum();
    best.insert("steps_total".into(), steps);
    let kernels = cpu_kernels::selected().expect("kernels");
    println!(
        "{}",
        json!({"mode": mode, "stages_ms": best, "peak_rss_mb": peak_rss_mb(), "prompt_len": prompt_len,
               "build_s": build_s, "kernel": if mode == "f32" { kernels.0 } else { kernels.1 },
               "actions_model_max_abs": warmup_actions.iter().fold(0.0f32, |m, v| m.max(v.abs()))})
    );
}

/// Runs `--child mode` as a fresh process of this binary and returns its JSON line. `one_thread`:
/// the child's rayon pool (every GEMM and attention loop) gets one thread, as when the other vCPU
/// is busy with the robot's own work.
fn ours(mode: &str, repeats: usize, inputs: Option<&Path>, one_thread: bool) -> Option<Value> {
    let exe = std::env::current_exe().ok()?;
    let mut cmd = std::process::Command::new(exe);
    cmd.args(["--child", mode, "--repeats", &repeats.to_string()]);
    if one_thread {
        cmd.env("RAYON_NUM_THREADS", "1");
    }
    if let Some(p) = inputs {
        cmd.arg("--inputs").arg(p);
    }
    let out = cmd.stderr(std::process::Stdio::inherit()).output().ok()?;
    if !out.status.success() {
        eprintln!("our {mode} run failed ({})", out.status);
        return None;
    }
    last_json_line(&String::from_utf8_lossy(&out.stdout))
}

fn main() {
    let args = Args::parse();
    if let Some(mode) = &args.child {
        child(mode, args.repeats, args.inputs.as_deref());
        return;
    }
    let threads = rayon::current_num_threads();
    let scratch =
        std::env::temp_dir().join(format!("internvla-control-step-{}", std::process::id()));
    std::fs::create_dir_all(&scratch).expect("scratch dir");
    let (torch_f32, torch_bf16) = if args.no_baseline {
        (None, None)
    } else {
        (
            torch_baseline(args.repeats, "float32"),
            torch_baseline(args.repeats, "bfloat16"),
        )
    };
    let inputs = torch_f32.as_ref().map(|b| {
        let p = scratch.join("inputs.json");
        std::fs::write(&p, b.to_string()).expect("inputs file");
        p
    });
    let mut runs: BTreeMap<String, Value> = BTreeMap::new();
    for mode in &args.modes {
        if let Some(v) = ours(mode, args.repeats, inputs.as_deref(), false) {
            runs.insert(mode.clone(), v);
        }
    }
    let mut one_thread: BTreeMap<String, Value> = BTreeMap::new();
    if !args.no_one_thread {
        for mode in &args.modes {
            eprintln!("{mode} on one thread:");
            if let Some(v) = ours(mode, args.repeats, inputs.as_deref(), true) {
                one_thread.insert(mode.clone(), v);
            }
        }
    }
    // The ceilings of the instruction streams this CPU has: AVX-512 FMA, else AVX2 FMA for f32;
    // AMX, else AVX-512-BF16, else (the portable bf16 kernel widens to f32) the f32 FMA for bf16.
    let f32_kind = if cpu_kernels::peak_gflops(Peak::F32Avx512, 1, 1).is_some() {
        (Peak::F32Avx512, "AVX-512 FMA")
    } else {
        (Peak::F32Avx2, "AVX2 FMA")
    };
    let peak = |kind, t| cpu_kernels::peak_gflops(kind, t, 400).unwrap_or(f64::NAN);
    let (f32_peak, f32_peak1) = (peak(f32_kind.0, threads), peak(f32_kind.0, 1));
    let bf16_peak_on = |t| {
        if let Some(p) = cpu_kernels::peak_gflops(Peak::Bf16Amx, t, 400) {
            (p, "AMX tdpbf16ps")
        } else if let Some(p) = cpu_kernels::peak_gflops(Peak::Bf16Avx512, t, 400) {
            (p, "vdpbf16ps")
        } else {
            (
                peak(f32_kind.0, t),
                "no bf16 instructions here: the f32 FMA peak",
            )
        }
    };
    let (bf16_peak, bf16_label) = bf16_peak_on(threads);
    let bf16_peak1 = bf16_peak_on(1).0;
    let check = preset_check();
    let _ = std::fs::remove_dir_all(&scratch);

    let prompt_len = runs
        .values()
        .find_map(|r| r["prompt_len"].as_u64())
        .unwrap_or(0) as usize;
    let work = flops(prompt_len);
    println!("\nInternVLA-A1.5-2B shapes, one control step on CPU, {threads} threads, 2 views 224×224, prompt {prompt_len} tokens");
    println!("weights: seeded random. Every number: best of {} runs after 1 warm-up, each side in its own process, same run (the machine is shared: noisy)", args.repeats);
    println!(
        "measured peak here: f32 {} {f32_peak:.0} GFLOP/s ({threads} threads; {f32_peak1:.0} on 1), bf16 {bf16_peak:.0} GFLOP/s ({bf16_label})",
        f32_kind.1
    );
    println!("work model (linear + attention FLOPs): vision {:.0} GFLOP, prefix {:.0} GFLOP, expert step {:.0} GFLOP over foresight + actions (PyTorch), {:.0} GFLOP over the actions after a {:.0} GFLOP foresight pass (ours)", work.vision / 1e9, work.prefix / 1e9, work.step / 1e9, work.step_cached / 1e9, work.foresight / 1e9);
    let columns: Vec<parts::Column> = vec![
        ("ours f32", runs.get("f32"), f32_peak, true),
        ("ours bf16-fast", runs.get("bf16-fast"), bf16_peak, true),
        ("torch f32", torch_f32.as_ref(), f32_peak, false),
        ("torch bf16", torch_bf16.as_ref(), bf16_peak, false),
    ];
    parts::print_table(&columns, &work);
    for (name, run, _, _) in &columns {
        if let Some(r) = run {
            println!(
                "{name:<15} peak RSS {:>7.0} MB{}",
                r["peak_rss_mb"].as_f64().unwrap_or(f64::NAN),
                r.get("kernel")
                    .and_then(|k| k.as_str())
                    .map(|k| format!(", GEMM kernel {k}"))
                    .unwrap_or_default()
            );
        }
    }
    parts::print_ratios(&columns);
    if !one_thread.is_empty() {
        println!("\none thread (RAYON_NUM_THREADS=1, the other vCPU free), % of the one-thread peak (f32 {f32_peak1:.0}, bf16 {bf16_peak1:.0} GFLOP/s; target >= 55%):");
        let single: Vec<parts::Column> = vec![
            ("ours f32 1t", one_thread.get("f32"), f32_peak1, true),
            (
                "ours bf16-fast 1t",
                one_thread.get("bf16-fast"),
                bf16_peak1,
                true,
            ),
        ];
        parts::print_table(&single, &work);
    }
    println!("small-preset check (tiny policy bundles, our actions vs their PyTorch f32 goldens, max |Δ|):");
    for line in &check {
        println!("  {line}");
    }
    if let Some(path) = &args.json {
        let stage = |r: Option<&Value>, with_rss: bool| -> Value {
            let s = |k: &str| r.and_then(|r| r["stages_ms"][k].as_f64());
            let mut v = json!({"total_ms": s("total"), "vision_ms": s("vision"), "prefix_ms": s("prefix"),
            "steps_ms": s("steps_total").or_else(|| {
                (0..10).map(|k| s(&format!("step_{k}"))).sum::<Option<f64>>()
            })});
            if with_rss {
                v["peak_rss_mb"] = r.and_then(|r| r["peak_rss_mb"].as_f64()).into();
            }
            v
        };
        let out = json!({
            "threads": threads, "repeats": args.repeats, "prompt_len": prompt_len,
            "peak_gflops": {"f32": f32_peak, "bf16": bf16_peak, "f32_one_thread": f32_peak1, "bf16_one_thread": bf16_peak1},
            "ours": {"f32": stage(runs.get("f32"), true), "bf16_fast": stage(runs.get("bf16-fast"), true)},
            "ours_one_thread": {"f32": stage(one_thread.get("f32"), true), "bf16_fast": stage(one_thread.get("bf16-fast"), true)},
            "torch": {"f32": stage(torch_f32.as_ref(), true), "bf16": stage(torch_bf16.as_ref(), true)},
            "check": check,
        });
        let tmp = path.with_extension("json.tmp");
        std::fs::write(
            &tmp,
            serde_json::to_string_pretty(&out).expect("json") + "\n",
        )
        .expect("write json");
        std::fs::rename(&tmp, path).expect("rename json");
        eprintln!("wrote {}", path.display());
    }
}
