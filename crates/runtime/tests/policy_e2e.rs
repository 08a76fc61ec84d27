//! The whole control step through `Policy` on the bundles exported by the PyTorch reference
//! (`python/training/make_policy_fixtures.py`): raw camera frames and raw state in, raw actions
//! out. Token ids and positions must be identical; pixels ≤ 1e-5; actions ≤ 1e-4 (f32).

use internvla_model::policy::{ForesightMode, RgbImage, SamplerOptions, TimeSchedule};
use internvla_runtime::{Bundle, Noise, Observation, Policy, PolicyOptions};
use std::path::PathBuf;

fn case_dir(case: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures/policy")
        .join(case)
}

struct Golden {
    bytes: Vec<u8>,
    meta: serde_json::Value,
}

impl Golden {
    fn open(case: &str) -> Golden {
        let dir = case_dir(case);
        Golden {
            bytes: std::fs::read(dir.join("golden.safetensors")).unwrap(),
            meta: serde_json::from_str(&std::fs::read_to_string(dir.join("golden.json")).unwrap())
                .unwrap(),
        }
    }
    fn view(&self, name: &str) -> (Vec<usize>, Vec<u8>) {
        let st = safetensors::SafeTensors::deserialize(&self.bytes).unwrap();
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
    fn i64(&self, name: &str) -> Vec<i64> {
        self.view(name)
            .1
            .chunks_exact(8)
            .map(|c| i64::from_le_bytes(c.try_into().unwrap()))
            .collect()
    }
    fn observation(&self) -> Observation {
        let cameras: Vec<String> = self.meta["cameras"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c.as_str().unwrap().to_string())
            .collect();
        let views = cameras
            .iter()
            .enumerate()
            .map(|(i, cam)| {
                let (shape, data) = self.view(&format!("input.view.{i}"));
                (
                    cam.clone(),
                    RgbImage::new(cam.clone(), shape[0], shape[1], data).unwrap(),
                )
            })
            .collect();
        Observation {
            views,
            state: self.f32("input.state"),
            task: self.meta["task"].as_str().unwrap().to_string(),
            control_mode: None,
            stamp_ns: Some(123),
        }
    }
    fn schedule(&self) -> TimeSchedule {
        match self.meta["options"]["schedule"].as_str().unwrap() {
            "exact" => TimeSchedule::Exact,
            _ => TimeSchedule::Accumulated,
        }
    }
}

fn max_abs(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "lengths differ");
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

fn run_case(case: &str, foresight: ForesightMode) {
    let g = Golden::open(case);
    let bundle = Bundle::open(case_dir(case), None).unwrap_or_else(|e| panic!("{case}: {e}"));
    let options = PolicyOptions {
        sampler: SamplerOptions {
            schedule: g.schedule(),
            foresight,
        },
        control_hz: Some(30.0),
        ..Default::default()
    };
    let policy = Policy::load(&bundle, options).unwrap_or_else(|e| panic!("{case}: {e}"));
    let obs = g.observation();
    let prepared = policy.prepare(&obs).unwrap();
    let want_ids: Vec<u32> = g
        .i64("pre.prompt_ids")
        .into_iter()
        .map(|v| v as u32)
        .collect();
    assert_eq!(prepared.ids, want_ids, "{case}: prompt token ids");
    let pos = g.i64("pre.positions");
    let n = want_ids.len();
    assert_eq!(
        (
            &prepared.positions.t[..],
            &prepared.positions.h[..],
            &prepared.positions.w[..]
        ),
        (&pos[..n], &pos[n..2 * n], &pos[2 * n..]),
        "{case}: positions"
    );
    let pixels: Vec<f32> = prepared
        .patches
        .iter()
        .flat_map(|p| p.pixel_values.iter().copied())
        .collect();
    let d = max_abs(&pixels, &g.f32("pre.pixel_values"));
    assert!(d <= 1e-5, "{case}: pixel values |Δ| {d:.3e}");
    let d = max_abs(&prepared.state, &g.f32("pre.state_normalized"));
    assert!(d <= 1e-6, "{case}: normalized state |Δ| {d:.3e}");
    let chunk = policy
        .infer_with(&obs, &Noise::Injected(g.f32("input.noise")))
        .unwrap();
    let dm = max_abs(&chunk.actions_model, &g.f32("actions.model"));
    let da = max_abs(&chunk.actions, &g.f32("actions.output"));
    assert!(
        dm <= 1e-4 && da <= 1e-4,
        "{case}: actions |Δ| model {dm:.3e}, output {da:.3e}"
    );
    assert_eq!(chunk.header.horizon, 50);
    assert_eq!(chunk.header.observation_stamp_ns, Some(123));
    assert_eq!(chunk.header.dt, Some(1.0 / 30.0));
    assert_eq!(chunk.header.bundle_hash.len(), 32);
    for stage in [
        "preprocess",
        "vision",
        "prefix",
        "step_0",
        "step_9",
        "post",
        "total",
    ] {
        assert!(
            chunk.header.timings_ms.contains_key(stage),
            "timing {stage}"
        );
    }
    eprintln!("{case} {foresight:?}: pixels ok, ids identical, actions |Δ| model {dm:.2e} output {da:.2e}, {:.0} ms", chunk.header.timings_ms["total"]);
}

#[test]
fn bf16_bundle_two_views_end_to_end() {
    run_case("tiny_a15_bf16", ForesightMode::Cached);
}

#[test]
fn bf16_bundle_official_recompute_end_to_end() {
    run_case("tiny_a15_bf16", ForesightMode::Recompute);
}

#[test]
fn f32_bundle_one_view_end_to_end() {
    run_case("tiny_a15_f32", ForesightMode::Cached);
}

#[test]
fn seeded_noise_replays_bit_for_bit() {
    let g = Golden::open("tiny_a15_f32");
    let bundle = Bundle::open(case_dir("tiny_a15_f32"), None).unwrap();
    let policy = Policy::load(&bundle, PolicyOptions::default()).unwrap();
    let obs = g.observation();
    let a = policy.infer_with(&obs, &Noise::Seed(7)).unwrap();
    let b = policy.infer_with(&obs, &Noise::Seed(7)).unwrap();
    let c = policy.infer_with(&obs, &Noise::Seed(8)).unwrap();
    assert_eq!(a.actions, b.actions, "same seed, same bytes");
    assert_ne!(a.actions, c.actions);
    assert_eq!(
        (a.header.sequence, b.header.sequence, c.header.sequence),
        (0, 1, 2)
    );
}

#[test]
fn a_missing_camera_runs_on_fewer_views_and_is_marked() {
    // The official code drops views it is not given; so do we, but the header says so.
    let g = Golden::open("tiny_a15_bf16");
    let bundle = Bundle::open(case_dir("tiny_a15_bf16"), None).unwrap();
    let policy = Policy::load(&bundle, PolicyOptions::default()).unwrap();
    let obs = g.observation();
    let given: Vec<String> = obs.views.iter().map(|(n, _)| n.clone()).collect();
    let missing: Vec<&String> = policy
        .embodiment()
        .cameras
        .iter()
        .filter(|c| !given.contains(c))
        .collect();
    assert!(
        !missing.is_empty(),
        "the golden observation leaves a camera out"
    );
    let chunk = policy.infer_with(&obs, &Noise::Seed(0)).unwrap();
    assert_eq!(
        chunk.header.warnings.len(),
        missing.len(),
        "{:?}",
        chunk.header.warnings
    );
    for (warning, camera) in chunk.header.warnings.iter().zip(&missing) {
        assert!(warning.contains(&format!("\"{camera}\"")), "{warning}");
    }
    let f32_case = Golden::open("tiny_a15_f32");
    let bundle = Bundle::open(case_dir("tiny_a15_f32"), None).unwrap();
    let policy = Policy::load(&bundle, PolicyOptions::default()).unwrap();
    let chunk = policy
        .infer_with(&f32_case.observation(), &Noise::Seed(0))
        .unwrap();
    assert!(
        chunk.header.warnings.is_empty(),
        "{:?}",
        chunk.header.warnings
    );
}
