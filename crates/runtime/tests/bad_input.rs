//! Bad input to the policy (issue 5): each must give a clear error naming what is wrong and what
//! was expected, before anything is computed.

use internvla_model::policy::{ControlMode, RgbImage};
use internvla_runtime::{Bundle, Embodiment, Noise, Observation, Policy, PolicyOptions};
use std::path::{Path, PathBuf};

fn fixture() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/policy/tiny_a15_bf16")
}

fn copy_dir(src: &Path, dst: &Path) {
    std::fs::create_dir_all(dst).unwrap();
    for e in std::fs::read_dir(src).unwrap() {
        let e = e.unwrap();
        let to = dst.join(e.file_name());
        if e.path().is_dir() {
            copy_dir(&e.path(), &to);
        } else {
            std::fs::copy(e.path(), to).unwrap();
        }
    }
}

fn image(h: usize, w: usize) -> RgbImage {
    RgbImage::new(
        "test",
        h,
        w,
        (0..h * w * 3).map(|i| (i * 37 % 251) as u8).collect(),
    )
    .unwrap()
}

fn obs(cameras: &[&str], state: Vec<f32>) -> Observation {
    Observation {
        views: cameras
            .iter()
            .map(|c| (c.to_string(), image(60, 80)))
            .collect(),
        state,
        task: "pick up the cube".into(),
        control_mode: None,
        stamp_ns: None,
    }
}

fn policy() -> Policy {
    Policy::load(
        &Bundle::open(fixture(), None).unwrap(),
        PolicyOptions::default(),
    )
    .unwrap()
}

#[track_caller]
fn assert_err<T>(r: Result<T, internvla_runtime::RuntimeError>, needles: &[&str]) {
    let msg = match r {
        Ok(_) => panic!("expected an error containing {needles:?}"),
        Err(e) => e.to_string(),
    };
    for n in needles {
        assert!(msg.contains(n), "error lacks {n:?}: {msg}");
    }
}

#[test]
fn observation_errors() {
    let p = policy();
    let ok_state = vec![0.0f32; 14];
    assert_err(
        p.infer_with(&obs(&["cam_high"], vec![0.0; 13]), &Noise::Seed(0)),
        &["13 values", "expects 14"],
    );
    let mut nan = ok_state.clone();
    nan[3] = f32::NAN;
    assert_err(
        p.infer_with(&obs(&["cam_high"], nan), &Noise::Seed(0)),
        &["state[3]", "NaN"],
    );
    let mut inf = ok_state.clone();
    inf[0] = f32::NEG_INFINITY;
    assert_err(
        p.infer_with(&obs(&["cam_high"], inf), &Noise::Seed(0)),
        &["state[0]", "-inf"],
    );
    assert_err(
        p.infer_with(&obs(&["cam_top"], ok_state.clone()), &Noise::Seed(0)),
        &[
            "unknown camera \"cam_top\"",
            "cam_high, cam_left_wrist, cam_right_wrist",
        ],
    );
    assert_err(
        p.infer_with(
            &obs(
                &["cam_high", "cam_left_wrist", "cam_right_wrist", "cam_high"],
                ok_state.clone(),
            ),
            &Noise::Seed(0),
        ),
        &["4 views given", "3 slots"],
    );
    assert_err(
        p.infer_with(
            &obs(&["cam_high", "cam_high"], ok_state.clone()),
            &Noise::Seed(0),
        ),
        &["\"cam_high\" is given twice"],
    );
    assert_err(
        p.infer_with(&obs(&[], ok_state.clone()), &Noise::Seed(0)),
        &["no camera view"],
    );
    // A control mode is parsed once, where it enters (CLI flag, embodiment, Python).
    let mode: Result<ControlMode, _> = "torque".parse();
    let msg = mode.expect_err("torque is no control mode").to_string();
    for needle in [
        "unknown control mode \"torque\"",
        "joint, end_effector, vqa",
    ] {
        assert!(msg.contains(needle), "error lacks {needle:?}: {msg}");
    }
    assert_err(
        p.infer_with(
            &obs(&["cam_high"], ok_state.clone()),
            &Noise::Injected(vec![0.0; 10]),
        ),
        &["noise has 10 values", "50×32"],
    );
    // A valid observation after all that still works (nothing was left half-done).
    assert_eq!(
        p.infer_with(&obs(&["cam_left_wrist"], ok_state), &Noise::Seed(1))
            .unwrap()
            .actions
            .len(),
        50 * 14
    );
}

#[test]
fn unknown_robot_and_missing_stats_key_list_what_exists() {
    let bundle = Bundle::open(fixture(), None).unwrap();
    let text = std::fs::read_to_string(fixture().join("embodiment.toml")).unwrap();
    let e = Embodiment::from_toml(
        &text.replace("robot = \"aloha\"", "robot = \"ur5\""),
        "test",
    )
    .unwrap();
    let r = Policy::load(
        &bundle,
        PolicyOptions {
            embodiment: Some(e),
            ..Default::default()
        },
    );
    assert_err(r, &["no statistics for robot \"ur5\"", "agilex, aloha"]);
    let e = Embodiment::from_toml(
        &text.replace(
            "features = [\"observation.state\"]",
            "features = [\"state\"]",
        ),
        "test",
    )
    .unwrap();
    let r = Policy::load(
        &bundle,
        PolicyOptions {
            embodiment: Some(e),
            ..Default::default()
        },
    );
    assert_err(
        r,
        &[
            "robot \"aloha\" has no feature \"state\"",
            "action, observation.state",
        ],
    );
    let r = Embodiment::from_toml(
        &text.replace("control_mode = \"joint\"", "control_mode = \"cartesian\""),
        "test",
    );
    assert_err(r, &["unknown control_mode \"cartesian\""]);
}

#[test]
fn missing_vlm_asset_is_named() {
    let d = tempfile::tempdir().unwrap();
    copy_dir(&fixture(), d.path());
    std::fs::remove_file(d.path().join("vlm/tokenizer.json")).unwrap();
    assert_err(
        Bundle::open(d.path(), None),
        &["VLM asset directory lacks tokenizer.json"],
    );
    std::fs::remove_dir_all(d.path().join("vlm")).unwrap();
    assert_err(
        Bundle::open(d.path(), None),
        &["VLM assets", "not found", "--vlm"],
    );
    // Given explicitly, the assets are used.
    assert!(Bundle::open(d.path(), Some(&fixture().join("vlm"))).is_ok());
    std::fs::remove_file(d.path().join("stats.json")).unwrap();
    assert_err(
        Bundle::open(d.path(), Some(&fixture().join("vlm"))),
        &["no stats.json"],
    );
}

/// Rewrites the bundle's model.safetensors, changing one tensor's declared shape.
fn reshape_tensor(dir: &Path, name: &str, shape: Vec<usize>) {
    let path = dir.join("model.safetensors");
    let bytes = std::fs::read(&path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let owned: Vec<(String, safetensors::Dtype, Vec<usize>, Vec<u8>)> = st
        .tensors()
        .into_iter()
        .map(|(n, v)| {
            let s = if n == name {
                shape.clone()
            } else {
                v.shape().to_vec()
            };
            (n, v.dtype(), s, v.data().to_vec())
        })
        .collect();
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = owned
        .iter()
        .map(|(n, d, s, b)| {
            (
                n.clone(),
                safetensors::tensor::TensorView::new(*d, s.clone(), b).unwrap(),
            )
        })
        .collect();
    std::fs::write(&path, safetensors::serialize(views, None).unwrap()).unwrap();
}

#[test]
fn tensor_of_wrong_shape_is_reported() {
    let d = tempfile::tempdir().unwrap();
    copy_dir(&fixture(), d.path());
    // action_out_proj.weight is [32, 48]; declare it [48, 32] (same bytes).
    reshape_tensor(d.path(), "model.action_out_proj.weight", vec![48, 32]);
    let r = Policy::load(
        &Bundle::open(d.path(), None).unwrap(),
        PolicyOptions::default(),
    );
    assert_err(
        r,
        &[
            "mis-shaped",
            "model.action_out_proj.weight",
            "expected [32, 48], found [48, 32]",
        ],
    );
}

#[test]
fn expert_heads_that_do_not_match_the_vlm_are_refused() {
    let d = tempfile::tempdir().unwrap();
    copy_dir(&fixture(), d.path());
    // The VLM has 2 kv heads × 32; an expert k_proj of [32, 48] would hold 1 kv head.
    let name = "model.qwen3_5_with_expert.action_expert.layers.3.self_attn.k_proj.weight";
    let bytes = std::fs::read(d.path().join("model.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    assert_eq!(st.tensor(name).unwrap().shape(), [64, 48]);
    drop(st);
    // Shrink the VLM config's kv heads instead, so the expert's (unchanged) weights disagree.
    let cfg_path = d.path().join("vlm/config.json");
    let mut cfg: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&cfg_path).unwrap()).unwrap();
    cfg["text_config"]["num_key_value_heads"] = 1.into();
    std::fs::write(&cfg_path, serde_json::to_string(&cfg).unwrap()).unwrap();
    let r = Policy::load(
        &Bundle::open(d.path(), None).unwrap(),
        PolicyOptions::default(),
    );
    assert_err(
        r,
        &[
            "expert",
            "k_proj",
            "[64, 48]",
            "[32, 48]",
            "heads do not match the VLM",
        ],
    );
}

#[test]
fn bad_policy_config_is_refused() {
    let d = tempfile::tempdir().unwrap();
    copy_dir(&fixture(), d.path());
    let p = d.path().join("config.json");
    let text = std::fs::read_to_string(&p).unwrap();
    std::fs::write(&p, text.replace("\"internvla_a1_5\"", "\"pi0\"")).unwrap();
    assert_err(
        Bundle::open(d.path(), None),
        &["type is \"pi0\"", "internvla_a1_5"],
    );
    std::fs::write(
        &p,
        text.replace("\"tokenize_state\": true", "\"tokenize_state\": false"),
    )
    .unwrap();
    assert_err(Bundle::open(d.path(), None), &["tokenize_state = false"]);
}
