//! The bf16 fast mode (`precision = bf16-fast`) on the policy fixture bundles: its actions
//! against the f32 mode's, next to how far PyTorch's own bf16 paths move from PyTorch f32 on the
//! same bundles, inputs and noise (`tests/fixtures/policy/bf16_accuracy.json`, by
//! `python -m internvla_training.fixtures.bf16_accuracy`). The fast mode must be no worse than
//! PyTorch's closer bf16 path (autocast), and must really compute in bf16 (differ from f32).

use internvla_model::policy::{A15Options, ForesightMode, RgbImage, SamplerOptions, TimeSchedule};
use internvla_model::weights::WeightDTypePolicy;
use internvla_runtime::{Bundle, Noise, Observation, Policy, PolicyOptions};
use std::path::PathBuf;

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/policy")
}

struct Golden {
    bytes: Vec<u8>,
    meta: serde_json::Value,
}

impl Golden {
    fn open(case: &str) -> Golden {
        let dir = fixtures().join(case);
        Golden {
            bytes: std::fs::read(dir.join("golden.safetensors")).expect("golden"),
            meta: serde_json::from_str(
                &std::fs::read_to_string(dir.join("golden.json")).expect("json"),
            )
            .expect("golden.json"),
        }
    }
    fn view(&self, name: &str) -> (Vec<usize>, Vec<u8>) {
        let st = safetensors::SafeTensors::deserialize(&self.bytes).expect("safetensors");
        let v = st.tensor(name).unwrap_or_else(|_| panic!("golden {name}"));
        (v.shape().to_vec(), v.data().to_vec())
    }
    fn f32(&self, name: &str) -> Vec<f32> {
        self.view(name)
            .1
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect()
    }
    fn observation(&self) -> Observation {
        let cameras = self.meta["cameras"].as_array().expect("cameras");
        let views = cameras
            .iter()
            .enumerate()
            .map(|(i, cam)| {
                let cam = cam.as_str().expect("camera name").to_string();
                let (shape, data) = self.view(&format!("input.view.{i}"));
                let image = RgbImage::new(cam.clone(), shape[0], shape[1], data).expect("view");
                (cam, image)
            })
            .collect();
        Observation {
            views,
            state: self.f32("input.state"),
            task: self.meta["task"].as_str().expect("task").to_string(),
            control_mode: None,
            stamp_ns: None,
        }
    }
    fn schedule(&self) -> TimeSchedule {
        match self.meta["options"]["schedule"].as_str() {
            Some("exact") => TimeSchedule::Exact,
            _ => TimeSchedule::Accumulated,
        }
    }
}

fn actions(case: &str, dtype: WeightDTypePolicy, g: &Golden) -> Vec<f32> {
    let bundle =
        Bundle::open(fixtures().join(case), None).unwrap_or_else(|e| panic!("{case}: {e}"));
    let options = PolicyOptions {
        model: A15Options {
            dtype,
            ..Default::default()
        },
        sampler: SamplerOptions {
            schedule: g.schedule(),
            foresight: ForesightMode::Recompute,
        },
        ..Default::default()
    };
    let policy = Policy::load(&bundle, options).unwrap_or_else(|e| panic!("{case}: {e}"));
    policy
        .infer_with(&g.observation(), &Noise::Injected(g.f32("input.noise")))
        .unwrap_or_else(|e| panic!("{case}: {e}"))
        .actions_model
}

#[test]
fn fast_mode_is_no_worse_than_pytorch_bf16() {
    let torch: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(fixtures().join("bf16_accuracy.json"))
            .expect("bf16_accuracy.json"),
    )
    .expect("json");
    eprintln!("actions.model [50, 32] vs the same side's f32: max |Δ| (relative to max |a|)");
    eprintln!(
        "{:<14} {:>22} {:>24} {:>22}",
        "bundle", "rust bf16-fast", "torch autocast bf16", "torch bf16 net"
    );
    for case in ["tiny_a15_bf16", "tiny_a15_f32"] {
        let g = Golden::open(case);
        let f32 = actions(case, WeightDTypePolicy::F32, &g);
        let fast = actions(case, WeightDTypePolicy::Bf16Fast, &g);
        let d = f32
            .iter()
            .zip(&fast)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        let scale = f32.iter().map(|a| a.abs()).fold(0.0f32, f32::max);
        let t = &torch["cases"][case];
        let num = |path: &str, key: &str| t[path][key].as_f64().expect("torch number");
        eprintln!(
            "{case:<14} {:>10.3e} ({:>8.2e}) {:>12.3e} ({:>8.2e}) {:>10.3e} ({:>8.2e})",
            d,
            d / scale,
            num("torch_autocast_bf16_vs_f32", "max_abs"),
            num("torch_autocast_bf16_vs_f32", "relative"),
            num("torch_bf16_vs_f32", "max_abs"),
            num("torch_bf16_vs_f32", "relative"),
        );
        assert!(
            fast.iter().all(|v| v.is_finite()),
            "{case}: non-finite fast-mode actions"
        );
        assert!(
            d > 0.0,
            "{case}: the fast mode gave the f32 actions bit for bit (no bf16 compute?)"
        );
        let bar =
            num("torch_autocast_bf16_vs_f32", "max_abs").min(num("torch_bf16_vs_f32", "max_abs"));
        assert!(
            f64::from(d) <= bar,
            "{case}: fast mode moves actions by {d:.3e}, PyTorch bf16 by {bar:.3e}"
        );
    }
}
