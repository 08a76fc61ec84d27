//! The A1.5 policy forward against the PyTorch reference (`python/training/a15_policy.py`,
//! fixtures by `make_policy_fixtures.py`): from the reference's prompt ids, image features and
//! positions, the prefix K/V of every full-attention layer, each Euler step's velocity and the
//! final normalized actions, f32 budget 1e-4.

mod common;

use internvla_model::config::Qwen35Config;
use internvla_model::policy::{
    A15Config, A15Options, A15Policy, ForesightMode, PolicyWeights, SamplerOptions, StageTimings,
    TimeSchedule, VlmAssets,
};
use internvla_model::weights::{SafetensorsStore, WeightDTypePolicy};
use internvla_model::{Device, Positions, RopeFrequencies, Taps, Tensor};
use std::path::PathBuf;

const TOL: f32 = 1e-4;
const CPU: Device = Device::Cpu;

fn bundle(case: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures/policy")
        .join(case)
}

struct Golden(SafetensorsStore);

impl Golden {
    fn open(case: &str) -> Golden {
        Golden(SafetensorsStore::open(bundle(case).join("golden.safetensors")).expect("golden"))
    }
    fn t(&self, name: &str) -> Tensor {
        self.0
            .load(name, &CPU, false)
            .unwrap_or_else(|e| panic!("golden {name}: {e}"))
    }
    fn i64(&self, name: &str) -> Vec<i64> {
        self.t(name).to_vec_i64().unwrap()
    }
}

fn load(case: &str, options: A15Options) -> (A15Policy, Qwen35Config) {
    let dir = bundle(case);
    let cfg = A15Config::from_path(&dir).unwrap();
    let vlm = VlmAssets::open(dir.join("vlm")).unwrap();
    let weights = PolicyWeights::open(dir.join("model.safetensors")).unwrap();
    let (model, report) =
        A15Policy::load(cfg, &vlm, &weights, options).unwrap_or_else(|e| panic!("{case}: {e}"));
    assert!(report.is_clean(), "{report}");
    (model, vlm.config().clone())
}

/// Prompt embeddings with the reference's image features in the pad rows, and its positions.
fn prefix_inputs(model: &A15Policy, vlm: &Qwen35Config, g: &Golden) -> (Tensor, Positions) {
    let ids: Vec<u32> = g
        .i64("pre.prompt_ids")
        .into_iter()
        .map(|v| v as u32)
        .collect();
    let embeds = model.text_embeddings(&ids).unwrap();
    let pads: Vec<usize> = ids
        .iter()
        .enumerate()
        .filter(|(_, &t)| t == vlm.image_token_id)
        .map(|(i, _)| i)
        .collect();
    let embeds = embeds
        .scatter_rows(&pads, &g.t("prefix.image_features"))
        .unwrap();
    let pos = g.i64("pre.positions");
    let n = ids.len();
    let positions = Positions {
        t: pos[..n].to_vec(),
        h: pos[n..2 * n].to_vec(),
        w: pos[2 * n..].to_vec(),
    };
    (embeds, positions)
}

fn check(case: &str, schedule: TimeSchedule, foresight: ForesightMode, options: A15Options) -> f32 {
    let (model, vlm) = load(case, options);
    let g = Golden::open(case);
    let (embeds, positions) = prefix_inputs(&model, &vlm, &g);
    let prefix = model.prefix(&embeds, &positions, None).unwrap();
    for i in 0..prefix.cache().layers.len() {
        if let Some((k, v)) = prefix.cache().key_value(i) {
            let dk = k
                .transpose(0, 1)
                .unwrap()
                .max_abs_diff(&g.t(&format!("prefix.kv.{i}.key")))
                .unwrap();
            let dv = v
                .transpose(0, 1)
                .unwrap()
                .max_abs_diff(&g.t(&format!("prefix.kv.{i}.value")))
                .unwrap();
            assert!(
                dk <= TOL && dv <= TOL,
                "{case}: prefix K/V of layer {i}: |Δk| {dk:.3e} |Δv| {dv:.3e}"
            );
        }
    }
    let mut taps = Taps::default();
    let options = SamplerOptions {
        schedule,
        foresight,
    };
    let actions = model
        .denoise(
            &prefix,
            &g.t("input.noise"),
            &options,
            &mut StageTimings::default(),
            Some(&mut taps),
        )
        .unwrap();
    let d = taps
        .get("suffix.foresight")
        .unwrap()
        .max_abs_diff(&g.t("suffix.foresight"))
        .unwrap();
    assert!(d <= TOL, "{case}: foresight tokens |Δ| {d:.3e}");
    for k in 0..model.config().num_inference_steps {
        for name in ["t", "time_embedding", "x", "velocity"] {
            let key = format!("step.{k}.{name}");
            let want = if name == "time_embedding" {
                format!("suffix.time_embedding.{k}")
            } else {
                key.clone()
            };
            let d = taps.get(&key).unwrap().max_abs_diff(&g.t(&want)).unwrap();
            let tol = if name == "t" { 0.0 } else { TOL };
            assert!(
                d <= tol,
                "{case} ({foresight:?}): first divergence at {key}: |Δ| {d:.3e}"
            );
        }
    }
    let d = actions.max_abs_diff(&g.t("actions.model")).unwrap();
    assert!(d <= TOL, "{case}: final actions |Δ| {d:.3e}");
    eprintln!("{case} {foresight:?}: actions |Δ| = {d:.2e}");
    d
}

#[test]
fn bf16_bundle_official_recompute() {
    check(
        "tiny_a15_bf16",
        TimeSchedule::Accumulated,
        ForesightMode::Recompute,
        A15Options::default(),
    );
}

#[test]
fn bf16_bundle_cached_foresight() {
    check(
        "tiny_a15_bf16",
        TimeSchedule::Accumulated,
        ForesightMode::Cached,
        A15Options::default(),
    );
}

#[test]
fn f32_bundle_exact_schedule() {
    check(
        "tiny_a15_f32",
        TimeSchedule::Exact,
        ForesightMode::Cached,
        A15Options::default(),
    );
    check(
        "tiny_a15_f32",
        TimeSchedule::Exact,
        ForesightMode::Recompute,
        A15Options::default(),
    );
}

#[test]
fn bf16_stored_weights_keep_parity() {
    // bf16 values widened in GEMM are the same numbers as widened at load.
    let opts = A15Options {
        dtype: WeightDTypePolicy::KeepBf16Matrices,
        ..Default::default()
    };
    check(
        "tiny_a15_bf16",
        TimeSchedule::Accumulated,
        ForesightMode::Cached,
        opts,
    );
}

#[test]
fn cached_foresight_equals_recompute() {
    let (model, vlm) = load("tiny_a15_bf16", A15Options::default());
    let g = Golden::open("tiny_a15_bf16");
    let (embeds, positions) = prefix_inputs(&model, &vlm, &g);
    let prefix = model.prefix(&embeds, &positions, None).unwrap();
    let noise = g.t("input.noise");
    let run = |foresight| {
        model
            .denoise(
                &prefix,
                &noise,
                &SamplerOptions {
                    schedule: TimeSchedule::Accumulated,
                    foresight,
                },
                &mut StageTimings::default(),
                None,
            )
            .unwrap()
    };
    let d = run(ForesightMode::Cached)
        .max_abs_diff(&run(ForesightMode::Recompute))
        .unwrap();
    assert!(d <= 1e-5, "cached vs recomputed foresight |Δ| = {d:.3e}");
    eprintln!("cached vs recomputed foresight: {d:.2e}");
}

#[test]
fn rotary_rounding_is_selectable_and_matters() {
    // The official bf16-constructed policy rounds inv_freq to bf16; exact frequencies differ
    // visibly (the reference measured 3e-3 on actions), so the default must be the rounded one.
    let g = Golden::open("tiny_a15_bf16");
    let exact = A15Options {
        rope: Some(RopeFrequencies::Exact),
        ..Default::default()
    };
    let (model, vlm) = load("tiny_a15_bf16", exact);
    let (embeds, positions) = prefix_inputs(&model, &vlm, &g);
    let prefix = model.prefix(&embeds, &positions, None).unwrap();
    let a = model
        .denoise(
            &prefix,
            &g.t("input.noise"),
            &SamplerOptions::default(),
            &mut StageTimings::default(),
            None,
        )
        .unwrap();
    let d = a.max_abs_diff(&g.t("actions.model")).unwrap();
    assert!(
        d > 1e-3,
        "exact rotary should differ from the bf16-rounded golden, |Δ| = {d:.3e}"
    );
}
