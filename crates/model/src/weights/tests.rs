//! The load report and its placeholders: a missing or mis-shaped weight is reported without
//! allocating a tensor of its size, and nothing can compute with the placeholder.

use super::{SafetensorsStore, WeightDTypePolicy, WeightLoader};
use crate::config::Qwen35Config;
use crate::nn::Linear;
use crate::qwen35::{LoadOptions, Qwen35ForCausalLM};
use crate::{AttentionMask, Device, Error, Result, Tensor};
use std::path::PathBuf;
use std::sync::Arc;

const CPU: Device = Device::Cpu;

/// Writes f32 tensors to a fresh safetensors file with the `safetensors` crate.
fn checkpoint(tag: &str, tensors: &[(&str, Vec<usize>)]) -> PathBuf {
    let data: Vec<(String, Vec<usize>, Vec<u8>)> = tensors
        .iter()
        .map(|(name, shape)| {
            let n: usize = shape.iter().product();
            let bytes = (0..n).flat_map(|i| (i as f32).to_le_bytes()).collect();
            (name.to_string(), shape.clone(), bytes)
        })
        .collect();
    let views = data.iter().map(|(name, shape, bytes)| {
        let view =
            safetensors::tensor::TensorView::new(safetensors::Dtype::F32, shape.clone(), bytes)
                .expect("tensor view");
        (name.clone(), view)
    });
    let path = std::env::temp_dir().join(format!(
        "internvla-weights-{tag}-{}.safetensors",
        std::process::id()
    ));
    safetensors::serialize_to_file(views, None, &path).expect("write checkpoint");
    path
}

fn absent_err<T: std::fmt::Debug>(r: Result<T>, name: &str, what: &str) {
    match r {
        Err(Error::AbsentWeight { name: n, .. }) if n == name => {}
        other => panic!("{what}: expected an absent-weight error naming {name}, got {other:?}"),
    }
}

#[test]
fn a_missing_or_mis_shaped_big_weight_is_reported_without_allocating() {
    let path = checkpoint(
        "big",
        &[("head.bias", vec![8]), ("proj.weight", vec![3, 4])],
    );
    let store = Arc::new(SafetensorsStore::open(&path).unwrap());
    let loader = WeightLoader::new(store, CPU, WeightDTypePolicy::F32);
    let root = loader.root();
    // A 250k × 8192 f32 weight would be 8 GB as a zero tensor.
    let head = Linear::load(&root.pp("head"), 250_000, 8192, false).unwrap();
    assert_eq!(head.weight.dims(), [250_000, 8192]);
    assert_eq!(head.weight.storage_bytes(), 0);
    assert!(!head.weight.is_packed_for_linear());
    // Stored [3, 4], asked for [4096, 4096]: mis-shaped, also no data.
    let proj = root.get("proj.weight", &[4096, 4096]).unwrap();
    assert_eq!(
        (proj.dims(), proj.storage_bytes()),
        ([4096, 4096].as_slice(), 0)
    );
    // A tensor that is there loads as usual.
    let bias = root.get_f32("head.bias", &[8]).unwrap();
    assert_eq!(bias.storage_bytes(), 8 * 4);

    let report = loader.finish(&[]);
    assert_eq!(
        report.missing,
        vec![("head.weight".to_string(), vec![250_000, 8192])]
    );
    assert_eq!(
        report.mis_shaped,
        vec![("proj.weight".to_string(), vec![4096, 4096], vec![3, 4])]
    );
    match loader.finish_strict(&[]) {
        Err(Error::Load(r)) => assert!(r.to_string().contains("head.weight"), "{r}"),
        other => panic!("expected a load error, got {other:?}"),
    }
    std::fs::remove_file(&path).ok();
}

#[test]
fn every_op_that_reads_a_placeholder_fails_naming_it() {
    let store = Arc::new(SafetensorsStore::empty());
    let loader = WeightLoader::new(store, CPU, WeightDTypePolicy::F32);
    let w = loader.root().pp("layer").get("weight", &[4, 4]).unwrap();
    let norm = loader.root().get_f32("norm.weight", &[4]).unwrap();
    let name = "layer.weight";
    let x = Tensor::from_f32(vec![1.0; 16], [4, 4], &CPU).unwrap();
    let row = Tensor::from_f32(vec![1.0; 4], [4], &CPU).unwrap();
    absent_err(w.to_vec_f32(), name, "to_vec_f32");
    absent_err(x.linear(&w, None), name, "linear weight");
    absent_err(w.linear(&x, None), name, "linear input");
    absent_err(x.linear(&x, Some(&norm)), "norm.weight", "linear bias");
    absent_err(x.matmul(&w), name, "matmul rhs");
    absent_err(w.add(&row), name, "add lhs");
    absent_err(x.mul(&w), name, "mul rhs");
    absent_err(x.rms_norm(&norm, 1e-6), "norm.weight", "rms_norm weight");
    absent_err(w.embedding(&[0]), name, "embedding");
    absent_err(w.transpose(0, 1), name, "transpose");
    absent_err(Tensor::cat(&[&x, &w], 0), name, "cat");
    let q = Tensor::from_f32(vec![0.5; 4], [1, 1, 4], &CPU).unwrap();
    let k = w.reshape([4, 1, 4]).unwrap();
    absent_err(
        Tensor::attention(&q, &k, &k, AttentionMask::None, 1.0),
        name,
        "attention",
    );
    // Shape-only transforms model code applies at load keep it a placeholder, still data-less
    // and still failing when read.
    let shifted = w.affine(1.0, 1.0).unwrap().exp().unwrap().neg().unwrap();
    assert_eq!(
        (shifted.dims(), shifted.storage_bytes()),
        ([4, 4].as_slice(), 0)
    );
    absent_err(shifted.to_vec_f32(), name, "to_vec_f32 after affine");
    let cast = w.to_dtype(crate::DType::BF16).unwrap();
    assert_eq!(
        (cast.dtype(), cast.storage_bytes()),
        (crate::DType::BF16, 0)
    );
    absent_err(
        x.linear(&cast.prepare_linear_weight().unwrap(), None),
        name,
        "prepared",
    );
}

#[test]
fn a_model_from_an_empty_checkpoint_lists_every_weight() {
    // Loading goes through the load-time transforms (the zero-centered norms' +1, −exp(A_log))
    // of every layer on placeholders and ends in one report naming all the weights.
    let json = r#"{"model_type": "qwen3_5_text", "vocab_size": 64, "hidden_size": 16,
        "intermediate_size": 32, "num_hidden_layers": 4, "num_attention_heads": 4,
        "num_key_value_heads": 2, "head_dim": 8, "linear_num_key_heads": 2,
        "linear_num_value_heads": 4, "linear_key_head_dim": 4, "linear_value_head_dim": 6,
        "rope_parameters": {"partial_rotary_factor": 0.5, "mrope_section": [1, 1, 0]}}"#;
    let cfg = Qwen35Config::from_json(json, "t")
        .and_then(|c| c.text("t"))
        .unwrap();
    let store = Arc::new(SafetensorsStore::empty());
    match Qwen35ForCausalLM::from_store(store, &cfg, &CPU, LoadOptions::default()) {
        Err(Error::Load(report)) => {
            let names: Vec<&str> = report.missing.iter().map(|(n, _)| n.as_str()).collect();
            for want in [
                "model.embed_tokens.weight",
                "model.layers.0.input_layernorm.weight",
                "model.layers.0.linear_attn.A_log",
                "model.layers.3.self_attn.q_norm.weight",
                "model.norm.weight",
            ] {
                assert!(names.contains(&want), "{want} not in {names:?}");
            }
            assert!(report.mis_shaped.is_empty() && report.unexpected.is_empty());
        }
        Err(e) => panic!("expected the load report, got {e}"),
        Ok(_) => panic!("an empty checkpoint loaded"),
    }
}
