//! The control-step benchmark's arguments, its work model (FLOPs per stage at the 2B shapes), the
//! printed tables, and the small-preset check against the PyTorch goldens.

use internvla_model::policy::{A15Options, ForesightMode, RgbImage, SamplerOptions, TimeSchedule};
use internvla_model::weights::WeightDTypePolicy;
use internvla_runtime::{Bundle, Noise, Observation, Policy, PolicyOptions};
use serde_json::Value;
use std::path::PathBuf;

/// Command-line arguments (after `cargo bench … --`).
pub struct Args {
    pub repeats: usize,
    pub no_baseline: bool,
    pub no_one_thread: bool,
    pub json: Option<PathBuf>,
    pub modes: Vec<String>,
    pub child: Option<String>,
    pub inputs: Option<PathBuf>,
}

impl Args {
    pub fn parse() -> Args {
        let args: Vec<String> = std::env::args().collect();
        let value = |flag: &str| {
            args.iter()
                .position(|a| a == flag)
                .and_then(|i| args.get(i + 1))
                .cloned()
        };
        Args {
            repeats: value("--repeats")
                .and_then(|v| v.parse().ok())
                .unwrap_or(3usize)
                .max(1),
            no_baseline: args.iter().any(|a| a == "--no-baseline"),
            no_one_thread: args.iter().any(|a| a == "--no-one-thread"),
            json: value("--json").map(PathBuf::from),
            // The fast mode first: the smaller process, and its peak RSS untouched by the other.
            modes: value("--modes")
                .unwrap_or_else(|| "bf16-fast,f32".into())
                .split(',')
                .map(str::to_string)
                .collect(),
            child: value("--child"),
            inputs: value("--inputs").map(PathBuf::from),
        }
    }
}

/// Multiply-add work per stage (FLOPs: 2 per multiply-add) of the linear layers and attention
/// products at the 2B shapes; the Gated DeltaNet recurrence, norms and elementwise ops are left
/// out (a few percent), so GFLOP/s are slight underestimates on every side alike.
pub struct Work {
    pub vision: f64,
    pub prefix: f64,
    /// An Euler step that runs the 50 foresight and 50 action tokens (PyTorch recomputes the
    /// foresight every step).
    pub step: f64,
    /// An Euler step over the 50 action tokens alone, against the cached foresight K/V (ours).
    pub step_cached: f64,
    /// The foresight tokens once, after the prefix (ours, before the steps).
    pub foresight: f64,
}

pub fn flops(prompt_len: usize) -> Work {
    let lin = |tokens: f64, n: f64, k: f64| 2.0 * tokens * n * k;
    // Vision: 2 views of 256 patches (16×16 grid), 24 blocks of hidden 1024 / MLP 4096, the
    // patch embedding (3·2·16·16 inputs) and the 2×2 merger (4096 → 4096 → 2048) on 64 tokens.
    let t = 256.0;
    let block = lin(t, 3.0 * 1024.0, 1024.0)
        + lin(t, 1024.0, 1024.0)
        + 2.0 * lin(t, 4096.0, 1024.0)
        + 4.0 * t * t * 1024.0;
    let view = lin(t, 1024.0, 1536.0)
        + 24.0 * block
        + lin(t / 4.0, 4096.0, 4096.0)
        + lin(t / 4.0, 2048.0, 4096.0);
    // A text stack of `layers` [GDN, GDN, GDN, attention]×6 at hidden h, MLP f over `tokens`
    // queries that see `keys` keys in attention (8 q heads of 256).
    let stack = |h: f64, f: f64, tokens: f64, keys: f64| {
        let mlp = 3.0 * lin(tokens, f, h);
        let gdn = lin(tokens, 6144.0, h)
            + lin(tokens, 2048.0, h)
            + lin(tokens, 32.0, h)
            + lin(tokens, h, 2048.0)
            + mlp;
        let attn = lin(tokens, 4096.0, h)
            + 2.0 * lin(tokens, 512.0, h)
            + lin(tokens, h, 2048.0)
            + mlp
            + 4.0 * tokens * keys * 8.0 * 256.0;
        18.0 * gdn + 6.0 * attn
    };
    let p = prompt_len as f64;
    // Causal prefix: on average each query sees half the prompt.
    let prefix = stack(2048.0, 6144.0, p, p / 2.0);
    // One expert step: 100 suffix tokens (50 foresight + 50 action) over the prefix K/V, plus the
    // action heads on 50 tokens (in 32 → 1024, time MLP 2048 → 1024 → 1024, out 1024 → 32).
    let heads = lin(50.0, 1024.0, 32.0)
        + lin(50.0, 1024.0, 2048.0)
        + lin(50.0, 1024.0, 1024.0)
        + lin(50.0, 32.0, 1024.0);
    let step = stack(1024.0, 3072.0, 100.0, p + 100.0) + heads;
    let step_cached = stack(1024.0, 3072.0, 50.0, p + 100.0) + heads;
    let foresight = stack(1024.0, 3072.0, 50.0, p + 50.0);
    Work {
        vision: 2.0 * view,
        prefix,
        step,
        step_cached,
        foresight,
    }
}

fn stage(run: &Value, key: &str) -> Option<f64> {
    run["stages_ms"][key].as_f64()
}

/// One column of the tables: its name, its run's JSON line, the peak its GFLOP/s are a fraction
/// of, and whether it caches the foresight (its steps then do `Work::step_cached`).
pub type Column<'a> = (&'a str, Option<&'a Value>, f64, bool);

/// Per stage: ms, GFLOP/s (of the work that side does), % of the peak of that side's precision.
pub fn print_table(columns: &[Column], work: &Work) {
    print!("{:<10}", "stage");
    for (name, _, _, _) in columns {
        print!(" {:>24}", format!("{name} ms (GF/s, %pk)"));
    }
    println!();
    let rows = ["preprocess", "vision", "prefix", "foresight"]
        .into_iter()
        .map(String::from)
        .chain((0..10).map(|k| format!("step_{k}")))
        .chain(["steps", "total"].map(String::from));
    for key in rows {
        print!("{key:<10}");
        for (_, run, peak, cached) in columns {
            let step = if *cached { work.step_cached } else { work.step };
            let flop = match key.as_str() {
                "vision" => work.vision,
                "prefix" => work.prefix,
                "foresight" if *cached => work.foresight,
                k if k.starts_with("step_") => step,
                "steps" => 10.0 * step,
                "total" => {
                    work.vision
                        + work.prefix
                        + 10.0 * step
                        + if *cached { work.foresight } else { 0.0 }
                }
                _ => 0.0,
            };
            let ms = run.and_then(|r| match key.as_str() {
                "steps" => (0..10)
                    .map(|k| stage(r, &format!("step_{k}")))
                    .sum::<Option<f64>>(),
                k => stage(r, k),
            });
            let cell = match ms {
                Some(ms) if flop > 0.0 => {
                    let gf = flop / ms / 1e6;
                    format!("{ms:.0} ({gf:.0}, {:.0}%)", 100.0 * gf / peak)
                }
                Some(ms) => format!("{ms:.1}"),
                None => "-".into(),
            };
            print!(" {cell:>24}");
        }
        println!();
    }
}

/// Speed-ups of our modes over each PyTorch baseline, per headline stage.
pub fn print_ratios(columns: &[Column]) {
    let [ours_f32, ours_fast, torch_f32, torch_bf16] = [0, 1, 2, 3].map(|i| columns[i].1);
    println!("speed-up (PyTorch ms / ours ms, same run):");
    for (name, ours) in [("f32", ours_f32), ("bf16-fast", ours_fast)] {
        for (base_name, base) in [("torch f32", torch_f32), ("torch bf16", torch_bf16)] {
            let (Some(o), Some(b)) = (ours, base) else {
                continue;
            };
            let r = |k: &str| match (stage(b, k), stage(o, k)) {
                (Some(b), Some(o)) => format!("{:.2}x", b / o),
                _ => "-".into(),
            };
            let steps = |v: &Value| {
                (0..10)
                    .map(|k| stage(v, &format!("step_{k}")))
                    .sum::<Option<f64>>()
            };
            let s = match (steps(b), steps(o)) {
                (Some(b), Some(o)) => format!("{:.2}x", b / o),
                _ => "-".into(),
            };
            println!(
                "  ours {name:<9} vs {base_name:<10}: total {}, vision {}, prefix {}, 10 steps {s}",
                r("total"),
                r("vision"),
                r("prefix")
            );
        }
    }
}

/// The tiny policy bundles through `Policy` in both our precisions, from the golden raw frames,
/// state and noise, against the PyTorch f32 golden actions (`actions.model`): the 2B run above
/// uses random weights of its own on each side, so this is where both sides meet on one model.
pub fn preset_check() -> Vec<String> {
    let mut lines = Vec::new();
    for case in ["tiny_a15_f32", "tiny_a15_bf16"] {
        match check_case(case) {
            Ok(line) => lines.push(line),
            Err(e) => lines.push(format!("{case}: check failed: {e}")),
        }
    }
    lines
}

fn check_case(case: &str) -> Result<String, String> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures/policy")
        .join(case);
    let bytes = std::fs::read(dir.join("golden.safetensors")).map_err(|e| e.to_string())?;
    let meta: Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("golden.json")).map_err(|e| e.to_string())?,
    )
    .map_err(|e| e.to_string())?;
    let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| e.to_string())?;
    let f32s = |name: &str| -> Result<Vec<f32>, String> {
        let t = st.tensor(name).map_err(|e| format!("{name}: {e}"))?;
        Ok(t.data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect())
    };
    let mut views = Vec::new();
    for (i, cam) in meta["cameras"]
        .as_array()
        .ok_or("cameras")?
        .iter()
        .enumerate()
    {
        let cam = cam.as_str().ok_or("camera name")?.to_string();
        let t = st
            .tensor(&format!("input.view.{i}"))
            .map_err(|e| e.to_string())?;
        let image = RgbImage::new(cam.clone(), t.shape()[0], t.shape()[1], t.data().to_vec())
            .map_err(|e| e.to_string())?;
        views.push((cam, image));
    }
    let obs = Observation {
        views,
        state: f32s("input.state")?,
        task: meta["task"].as_str().ok_or("task")?.to_string(),
        control_mode: None,
        stamp_ns: None,
    };
    let schedule = match meta["options"]["schedule"].as_str() {
        Some("exact") => TimeSchedule::Exact,
        _ => TimeSchedule::Accumulated,
    };
    let golden = f32s("actions.model")?;
    let noise = f32s("input.noise")?;
    let bundle = Bundle::open(&dir, None).map_err(|e| e.to_string())?;
    let mut parts = Vec::new();
    for (name, dtype) in [
        ("f32", WeightDTypePolicy::F32),
        ("bf16-fast", WeightDTypePolicy::Bf16Fast),
    ] {
        let options = PolicyOptions {
            model: A15Options {
                dtype,
                ..Default::default()
            },
            sampler: SamplerOptions {
                schedule,
                foresight: ForesightMode::Recompute,
            },
            ..Default::default()
        };
        let policy = Policy::load(&bundle, options).map_err(|e| e.to_string())?;
        let chunk = policy
            .infer_with(&obs, &Noise::Injected(noise.clone()))
            .map_err(|e| e.to_string())?;
        let d = chunk
            .actions_model
            .iter()
            .zip(&golden)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        parts.push(format!("{name} {d:.2e}"));
    }
    Ok(format!("{case}: {} (f32 budget 1e-4; bf16-fast vs PyTorch bf16 in tests/fixtures/policy/bf16_accuracy.json)", parts.join(", ")))
}
