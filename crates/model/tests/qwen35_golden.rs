//! The Qwen3.5 text model against transformers 5.23.0, layer by layer, on the committed fixtures
//! made by `python/training/make_qwen35_fixtures.py` (tiny random checkpoints: asymmetric GDN
//! heads, Dk ≠ Dv, partial rotary, re-randomised norms, tied/untied, sharded, bf16).
//! A failure names the first tap (embed → layer.N.mixer → layer.N → norm → logits) that diverges.

mod common;

use internvla_model::qwen35::{LayerCache, LoadOptions, Qwen35ForCausalLM, TextModelOptions};
use internvla_model::weights::{SafetensorsStore, WeightDTypePolicy};
use internvla_model::Taps;
use internvla_model::{DeltaRuleMode, Device, Tensor};
use std::path::PathBuf;

/// f32 budget of issue 2 for hidden states and logits.
const TOL: f32 = 1e-4;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures/qwen35")
        .join(name)
}

struct Golden(SafetensorsStore);

impl Golden {
    fn open(case: &str) -> Golden {
        Golden(
            SafetensorsStore::open(fixture(case).join("golden.safetensors"))
                .expect("golden.safetensors"),
        )
    }
    fn has(&self, name: &str) -> bool {
        self.0.record(name).is_some()
    }
    fn tensor(&self, name: &str) -> Tensor {
        self.0
            .load(name, &Device::Cpu, false)
            .unwrap_or_else(|e| panic!("golden {name}: {e}"))
    }
    fn ids(&self, name: &str) -> Vec<u32> {
        self.tensor(name)
            .to_vec_i64()
            .unwrap()
            .into_iter()
            .map(|v| v as u32)
            .collect()
    }
}

fn load(case: &str, mode: DeltaRuleMode) -> Qwen35ForCausalLM {
    let options = LoadOptions {
        dtype: WeightDTypePolicy::F32,
        text: TextModelOptions {
            delta_rule: mode,
            ..Default::default()
        },
    };
    let (lm, report) = Qwen35ForCausalLM::from_dir(fixture(case), &Device::Cpu, options)
        .unwrap_or_else(|e| panic!("{case}: {e}"));
    assert!(report.is_clean(), "{case}: {report}");
    lm
}

/// Compares every tap in forward order; panics at the first one over budget.
fn compare_taps(case: &str, prompt: &str, taps: &Taps, golden: &Golden) -> f32 {
    let mut worst = 0.0f32;
    for (name, got) in &taps.entries {
        let key = format!("{prompt}.{name}");
        if !golden.has(&key) {
            continue;
        }
        let want = golden.tensor(&key);
        let d = got
            .max_abs_diff(&want)
            .unwrap_or_else(|e| panic!("{case} {key}: {e}"));
        if std::env::var_os("INTERNVLA_PRINT_TAPS").is_some() {
            eprintln!("  {case} {key}: {d:.3e}");
        }
        assert!(
            d <= TOL,
            "{case}: first divergence at {key}: max |Δ| = {d:.3e} > {TOL:.0e}"
        );
        worst = worst.max(d);
    }
    worst
}

fn check_prompts(case: &str, mode: DeltaRuleMode) {
    let lm = load(case, mode);
    let golden = Golden::open(case);
    for prompt in ["short", "long"] {
        let ids = golden.ids(&format!("{prompt}.input_ids"));
        let mut taps = Taps::default();
        lm.forward_ids(&ids, None, Some(&mut taps)).unwrap();
        let n_layers = lm.model.config().layer_types.len();
        assert_eq!(taps.entries.len(), 2 * n_layers + 3, "taps recorded");
        let worst = compare_taps(case, prompt, &taps, &golden);
        eprintln!(
            "{case} {prompt} ({} tokens, {mode:?}): worst tap |Δ| = {worst:.2e}",
            ids.len()
        );
    }
}

fn check_decode(case: &str) {
    let lm = load(case, DeltaRuleMode::Chunked(64));
    let golden = Golden::open(case);
    let prompt = golden.ids("decode.prompt_ids");
    let mut cache = lm.model.new_cache();
    let logits = lm.forward_ids(&prompt, Some(&mut cache), None).unwrap();
    let d = logits
        .max_abs_diff(&golden.tensor("decode.prefill_logits"))
        .unwrap();
    assert!(d <= TOL, "{case} prefill logits |Δ| = {d:.3e}");
    // The cache right after the prefill, layer by layer (transformers stores conv state as
    // [conv_dim, K] and K/V as [kv_heads, T, head_dim]; ours are token-major).
    for (i, layer) in cache.layers.iter().enumerate() {
        match layer.as_ref().expect("every layer cached") {
            LayerCache::Linear {
                conv_state,
                recurrent_state,
            } => {
                let conv = conv_state.transpose(0, 1).unwrap();
                let d1 = conv
                    .max_abs_diff(&golden.tensor(&format!("decode.cache.{i}.conv_state")))
                    .unwrap();
                let d2 = recurrent_state
                    .max_abs_diff(&golden.tensor(&format!("decode.cache.{i}.recurrent_state")))
                    .unwrap();
                assert!(
                    d1 <= TOL && d2 <= TOL,
                    "{case} cache layer {i}: conv |Δ| {d1:.3e}, recurrent |Δ| {d2:.3e}"
                );
            }
            LayerCache::Full { key, value } => {
                let k = key.transpose(0, 1).unwrap();
                let v = value.transpose(0, 1).unwrap();
                let d1 = k
                    .max_abs_diff(&golden.tensor(&format!("decode.cache.{i}.key")))
                    .unwrap();
                let d2 = v
                    .max_abs_diff(&golden.tensor(&format!("decode.cache.{i}.value")))
                    .unwrap();
                assert!(
                    d1 <= TOL && d2 <= TOL,
                    "{case} cache layer {i}: key |Δ| {d1:.3e}, value |Δ| {d2:.3e}"
                );
            }
        }
    }
    let steps = golden.ids("decode.step_ids");
    let want = golden.tensor("decode.step_logits").to_vec_f32().unwrap();
    let vocab = lm.model.config().vocab_size;
    let mut prev = logits.to_vec_f32().unwrap()[(prompt.len() - 1) * vocab..].to_vec();
    let mut worst = 0.0f32;
    for (j, &tok) in steps.iter().enumerate() {
        // The fed token is the greedy choice of the previous row: identical ids.
        let argmax = prev
            .iter()
            .enumerate()
            .fold(0, |b, (i, &v)| if v > prev[b] { i } else { b }) as u32;
        assert_eq!(argmax, tok, "{case}: greedy token of decode step {j}");
        let row = lm
            .forward_ids(&[tok], Some(&mut cache), None)
            .unwrap()
            .to_vec_f32()
            .unwrap();
        let d = common::max_abs_diff(&row, &want[j * vocab..(j + 1) * vocab]);
        assert!(d <= TOL, "{case}: decode step {j} logits |Δ| = {d:.3e}");
        worst = worst.max(d);
        prev = row;
    }
    assert_eq!(cache.seq_len, prompt.len() + steps.len());
    eprintln!(
        "{case}: prefill |Δ| {d:.2e}, {} decode steps worst |Δ| {worst:.2e}",
        steps.len()
    );
}

fn check_continue(case: &str) {
    let lm = load(case, DeltaRuleMode::Chunked(64));
    let golden = Golden::open(case);
    let mut cache = lm.model.new_cache();
    lm.forward_ids(&golden.ids("continue.prompt_ids"), Some(&mut cache), None)
        .unwrap();
    let chunk = lm
        .forward_ids(&golden.ids("continue.chunk_ids"), Some(&mut cache), None)
        .unwrap();
    let d = chunk
        .max_abs_diff(&golden.tensor("continue.chunk_logits"))
        .unwrap();
    assert!(
        d <= TOL,
        "{case}: multi-token continuation logits |Δ| = {d:.3e}"
    );
}

#[test]
fn vlm_untied_prompts_chunked() {
    check_prompts("tiny_vlm_untied", DeltaRuleMode::Chunked(64));
}

#[test]
fn vlm_untied_prompts_recurrent() {
    check_prompts("tiny_vlm_untied", DeltaRuleMode::Recurrent);
}

#[test]
fn vlm_untied_decode_and_cache() {
    check_decode("tiny_vlm_untied");
}

#[test]
fn vlm_untied_multi_token_continuation() {
    check_continue("tiny_vlm_untied");
}

#[test]
fn causal_tied_sharded_prompts() {
    check_prompts("tiny_causal_tied_sharded", DeltaRuleMode::Chunked(64));
    check_prompts("tiny_causal_tied_sharded", DeltaRuleMode::Recurrent);
}

#[test]
fn causal_tied_sharded_decode_and_continuation() {
    check_decode("tiny_causal_tied_sharded");
    check_continue("tiny_causal_tied_sharded");
}

#[test]
fn causal_bf16_checkpoint_prompts() {
    check_prompts("tiny_causal_bf16", DeltaRuleMode::Chunked(64));
}

#[test]
fn bf16_kept_weights_match_widened_weights() {
    // Keeping bf16 matrices (widened inside GEMM) is the same arithmetic as widening at load.
    let case = "tiny_causal_bf16";
    let golden = Golden::open(case);
    let ids = golden.ids("long.input_ids");
    let options = LoadOptions {
        dtype: WeightDTypePolicy::KeepBf16Matrices,
        ..Default::default()
    };
    let (lm, _) = Qwen35ForCausalLM::from_dir(fixture(case), &Device::Cpu, options).unwrap();
    let logits = lm.forward_ids(&ids, None, None).unwrap();
    let d = logits.max_abs_diff(&golden.tensor("long.logits")).unwrap();
    assert!(d <= TOL, "bf16-kept logits |Δ| = {d:.3e}");
}
