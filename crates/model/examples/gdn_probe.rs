//! Times the pieces of one Gated DeltaNet layer at Qwen3.5-2B shapes (T = 612).
use internvla_model::config::Qwen35Config;
use internvla_model::qwen35::GatedDeltaNet;
use internvla_model::weights::{synthetic, WeightDTypePolicy};
use internvla_model::{DeltaRuleMode, Device, Tensor};
use std::time::Instant;
fn time<T>(label: &str, f: impl Fn() -> T) -> T {
    let mut best = f64::MAX;
    let mut out = f();
    for _ in 0..5 {
        let t = Instant::now();
        out = f();
        best = best.min(t.elapsed().as_secs_f64());
    }
    println!("{label:<28} {:8.2} ms", best * 1e3);
    out
}
fn main() {
    let json = r#"{"model_type": "qwen3_5_text", "vocab_size": 1024, "hidden_size": 2048, "intermediate_size": 6144,
        "num_hidden_layers": 4, "num_attention_heads": 8, "num_key_value_heads": 2, "head_dim": 256,
        "linear_num_key_heads": 16, "linear_num_value_heads": 16, "linear_key_head_dim": 128, "linear_value_head_dim": 128,
        "rope_parameters": {"rope_type": "default", "rope_theta": 1e7, "partial_rotary_factor": 0.25, "mrope_section": [11, 11, 10]}}"#;
    let cfg = Qwen35Config::from_json(json, "x")
        .unwrap()
        .text("x")
        .unwrap();
    let gdn = synthetic::synthesize(&Device::Cpu, 1, WeightDTypePolicy::F32, |w| {
        GatedDeltaNet::load(&w.pp("linear_attn"), &cfg)
    })
    .unwrap();
    let t = 612;
    let x = Tensor::from_f32(
        (0..t * 2048)
            .map(|i| ((i % 13) as f32 - 6.0) * 0.1)
            .collect(),
        [t, 2048],
        &Device::Cpu,
    )
    .unwrap();
    time("whole layer", || {
        gdn.forward(&x, None, DeltaRuleMode::Chunked(64)).unwrap()
    });
    let w = Tensor::from_f32(vec![0.01; 6144 * 2048], [6144, 2048], &Device::Cpu).unwrap();
    let mixed = time("linear 2048->6144", || x.linear(&w, None).unwrap());
    let cw = Tensor::from_f32(vec![0.1; 6144 * 4], [6144, 4], &Device::Cpu).unwrap();
    let (conv, _) = time("conv+silu", || mixed.causal_conv1d_silu(&cw, None).unwrap());
    let q = time("narrow q", || conv.narrow(1, 0, 2048).unwrap())
        .reshape([t, 16, 128])
        .unwrap();
    let qn = time("l2norm", || q.l2_norm(1e-6).unwrap());
    time("affine", || qn.affine(0.1, 0.0).unwrap());
    let z = q.reshape([t * 16, 128]).unwrap();
    let nw = Tensor::from_f32(vec![1.0; 128], [128], &Device::Cpu).unwrap();
    time("gated rms norm", || {
        z.gated_rms_norm(&z, &nw, 1e-6).unwrap()
    });
    let a = Tensor::from_f32(vec![0.3; t * 16], [t, 16], &Device::Cpu).unwrap();
    time("sigmoid [T,16]", || a.sigmoid().unwrap());
    let big = Tensor::from_f32(vec![0.3; t * 6144], [t, 6144], &Device::Cpu).unwrap();
    time("silu [T,6144]", || big.silu().unwrap());
    time("mul [T,6144]", || big.mul(&big).unwrap());
    time("add [T,2048]", || x.add(&x).unwrap());
    let h = Tensor::from_f32(vec![1.0; 2048], [2048], &Device::Cpu).unwrap();
    time("rms norm [T,2048]", || x.rms_norm(&h, 1e-6).unwrap());
}
