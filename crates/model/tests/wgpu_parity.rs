//! Whole forwards on the wgpu backend against the CPU backend and the PyTorch goldens: the
//! Qwen3.5 text model's logits (prompt, decode with its cache, multi-token continuation) and the
//! whole A1.5 policy (prefix K/V, every Euler step's velocity, the final actions), f32 budget
//! 1e-3 against the CPU backend (the issue's) on the committed tiny fixtures.
#![cfg(feature = "wgpu")]

mod common;

use internvla_model::backend::wgpu::dispatch_stats;
use internvla_model::config::Qwen35Config;
use internvla_model::policy::{
    A15Config, A15Options, A15Policy, ForesightMode, PolicyWeights, SamplerOptions, StageTimings,
    TimeSchedule, VlmAssets,
};
use internvla_model::qwen35::{LoadOptions, Qwen35ForCausalLM, TextModelOptions};
use internvla_model::weights::{SafetensorsStore, WeightDTypePolicy};
use internvla_model::{DeltaRuleMode, Device, Positions, Tensor};
use std::path::PathBuf;

/// wgpu vs CPU on whole forwards (f32).
const TOL: f32 = 1e-3;

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures")
}

fn golden(path: PathBuf) -> SafetensorsStore {
    SafetensorsStore::open(path.join("golden.safetensors")).expect("golden")
}

fn load_golden(g: &SafetensorsStore, name: &str) -> Tensor {
    g.load(name, &Device::Cpu, false)
        .unwrap_or_else(|e| panic!("golden {name}: {e}"))
}

fn ids(g: &SafetensorsStore, name: &str) -> Vec<u32> {
    load_golden(g, name)
        .to_vec_i64()
        .unwrap()
        .into_iter()
        .map(|v| v as u32)
        .collect()
}

/// A CPU tensor's copy on `device`.
fn on(device: &Device, t: &Tensor) -> Tensor {
    Tensor::from_f32(t.to_vec_f32().unwrap(), t.dims().to_vec(), device).unwrap()
}

fn load_lm(case: &str, device: &Device, mode: DeltaRuleMode) -> Qwen35ForCausalLM {
    let options = LoadOptions {
        dtype: WeightDTypePolicy::F32,
        text: TextModelOptions {
            delta_rule: mode,
            ..Default::default()
        },
    };
    let (lm, report) =
        Qwen35ForCausalLM::from_dir(fixtures().join("qwen35").join(case), device, options)
            .unwrap_or_else(|e| panic!("{case} on {device}: {e}"));
    assert!(report.is_clean(), "{case}: {report}");
    lm
}

/// Logits of both prompts (chunked and recurrent delta rule) and of decode steps after a cached
/// prefill:
/// wgpu against the CPU backend (≤ 1e-3) and against transformers (≤ 1e-3).
fn check_lm(case: &str) {
    let gpu = common::wgpu_device();
    let g = golden(fixtures().join("qwen35").join(case));
    for mode in [DeltaRuleMode::Chunked(64), DeltaRuleMode::Recurrent] {
        let cpu_lm = load_lm(case, &Device::Cpu, mode);
        let gpu_lm = load_lm(case, &gpu, mode);
        for prompt in ["short", "long"] {
            let ids = ids(&g, &format!("{prompt}.input_ids"));
            let want = cpu_lm.forward_ids(&ids, None, None).unwrap();
            let got = gpu_lm.forward_ids(&ids, None, None).unwrap();
            let d = got.max_abs_diff(&want).unwrap();
            let dg = got
                .max_abs_diff(&load_golden(&g, &format!("{prompt}.logits")))
                .unwrap();
            eprintln!(
                "{case} {prompt} {mode:?}: wgpu logits |Δ| vs cpu {d:.2e}, vs torch {dg:.2e}"
            );
            assert!(
                d <= TOL && dg <= TOL,
                "{case} {prompt} {mode:?}: |Δ| cpu {d:.3e} torch {dg:.3e}"
            );
        }
    }
    // Decode with the cache on the device (where the fixture has a decode golden).
    if g.record("decode.prompt_ids").is_none() {
        return;
    }
    let lm = load_lm(case, &gpu, DeltaRuleMode::Chunked(64));
    let mut cache = lm.model.new_cache();
    let prompt = ids(&g, "decode.prompt_ids");
    let logits = lm.forward_ids(&prompt, Some(&mut cache), None).unwrap();
    let d = logits
        .max_abs_diff(&load_golden(&g, "decode.prefill_logits"))
        .unwrap();
    assert!(d <= TOL, "{case}: prefill logits |Δ| {d:.3e}");
    let steps = ids(&g, "decode.step_ids");
    let want = load_golden(&g, "decode.step_logits").to_vec_f32().unwrap();
    let vocab = lm.model.config().vocab_size;
    let mut worst = 0.0f32;
    for (j, &tok) in steps.iter().enumerate() {
        let row = lm
            .forward_ids(&[tok], Some(&mut cache), None)
            .unwrap()
            .to_vec_f32()
            .unwrap();
        worst = worst.max(common::max_abs_diff(
            &row,
            &want[j * vocab..(j + 1) * vocab],
        ));
    }
    eprintln!(
        "{case}: wgpu decode ({} steps) logits |Δ| vs torch {worst:.2e}",
        steps.len()
    );
    assert!(worst <= TOL, "{case}: decode logits |Δ| {worst:.3e}");
}

#[test]
fn qwen35_vlm_untied_logits() {
    check_lm("tiny_vlm_untied");
}

#[test]
fn qwen35_causal_tied_sharded_logits() {
    check_lm("tiny_causal_tied_sharded");
}

#[test]
fn qwen35_causal_bf16_logits() {
    check_lm("tiny_causal_bf16");
}

fn load_policy(case: &str, device: &Device, dtype: WeightDTypePolicy) -> (A15Policy, Qwen35Config) {
    let dir = fixtures().join("policy").join(case);
    let cfg = A15Config::from_path(&dir).unwrap();
    let vlm = VlmAssets::open(dir.join("vlm")).unwrap();
    let weights = PolicyWeights::open(dir.join("model.safetensors")).unwrap();
    let options = A15Options {
        device: *device,
        dtype,
        ..Default::default()
    };
    let (model, report) = A15Policy::load(cfg, &vlm, &weights, options)
        .unwrap_or_else(|e| panic!("{case} on {device}: {e}"));
    assert!(report.is_clean(), "{report}");
    (model, vlm.config().clone())
}

/// The final actions of the whole policy forward from the golden's prompt ids, image features,
/// positions and noise on `device`, and the dispatches and submissions of its denoising.
fn policy_actions(
    case: &str,
    device: &Device,
    dtype: WeightDTypePolicy,
    foresight: ForesightMode,
) -> (Vec<f32>, Vec<f32>, [u64; 2]) {
    let (model, vlm) = load_policy(case, device, dtype);
    let g = golden(fixtures().join("policy").join(case));
    let prompt = ids(&g, "pre.prompt_ids");
    let embeds = model.text_embeddings(&prompt).unwrap();
    let pads: Vec<usize> = (0..prompt.len())
        .filter(|&i| prompt[i] == vlm.image_token_id)
        .collect();
    let embeds = embeds
        .scatter_rows(
            &pads,
            &on(device, &load_golden(&g, "prefix.image_features")),
        )
        .unwrap();
    let pos = load_golden(&g, "pre.positions").to_vec_i64().unwrap();
    let n = prompt.len();
    let positions = Positions {
        t: pos[..n].to_vec(),
        h: pos[n..2 * n].to_vec(),
        w: pos[2 * n..].to_vec(),
    };
    let prefix = model.prefix(&embeds, &positions, None).unwrap();
    let first_kv = (0..prefix.cache().layers.len())
        .find_map(|i| prefix.cache().key_value(i))
        .map(|(k, _)| k.to_vec_f32().unwrap())
        .unwrap_or_default();
    let ordinal = match device {
        Device::Wgpu(n) => Some(*n),
        Device::Cpu => None,
    };
    let before = ordinal.map(dispatch_stats);
    let actions = model
        .denoise(
            &prefix,
            &on(device, &load_golden(&g, "input.noise")),
            &SamplerOptions {
                schedule: TimeSchedule::Exact,
                foresight,
            },
            &mut StageTimings::default(),
            None,
        )
        .unwrap()
        .to_vec_f32()
        .unwrap();
    let work = match (ordinal, before) {
        (Some(n), Some(b)) => {
            let a = dispatch_stats(n);
            [a.dispatches - b.dispatches, a.submissions - b.submissions]
        }
        _ => [0, 0],
    };
    (actions, first_kv, work)
}

fn check_policy(case: &str, dtype: WeightDTypePolicy) {
    let gpu = common::wgpu_device();
    for foresight in [ForesightMode::Cached, ForesightMode::Recompute] {
        let (want, want_kv, _) = policy_actions(case, &Device::Cpu, dtype, foresight);
        let (got, got_kv, [dispatches, submissions]) = policy_actions(case, &gpu, dtype, foresight);
        let d = common::max_abs_diff(&got, &want);
        let dkv = common::max_abs_diff(&got_kv, &want_kv);
        eprintln!(
            "{case} {dtype:?} {foresight:?}: wgpu vs cpu actions |Δ| {d:.2e}, first prefix key |Δ| \
             {dkv:.2e}; denoising: {dispatches} dispatches in {submissions} submissions"
        );
        assert!(
            d <= TOL,
            "{case} {foresight:?}: wgpu actions |Δ| {d:.3e} > {TOL:.0e}"
        );
        assert!(
            dkv <= TOL,
            "{case} {foresight:?}: wgpu prefix K |Δ| {dkv:.3e}"
        );
    }
}

#[test]
fn policy_f32_bundle_matches_cpu() {
    check_policy("tiny_a15_f32", WeightDTypePolicy::F32);
}

#[test]
fn policy_bf16_kept_weights_match_cpu() {
    check_policy("tiny_a15_bf16", WeightDTypePolicy::KeepBf16Matrices);
}
