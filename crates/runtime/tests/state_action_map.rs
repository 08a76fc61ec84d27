//! Embodiment, statistics, normalization and post-processing: the maps and every bad input.

use internvla_runtime::{Embodiment, NormalizationMode, Normalizer, StateActionMap, Stats};

const ALOHA: &str = r#"
name = "aloha"
robot = "aloha"
control_mode = "joint"
cameras = ["cam_high", "cam_left_wrist", "cam_right_wrist"]
[state]
features = ["observation.state"]
reorder = [0, 1, 2, 3, 4, 5, 7, 8, 9, 10, 11, 12, 13, 15]
[action]
features = ["action"]
reorder = [0, 1, 2, 3, 4, 5, 7, 8, 9, 10, 11, 12, 13, 15]
delta = [true, true, true, true, true, true, false, true, true, true, true, true, true, false]
gripper = [6, 13]
"#;

fn stats_json(dim: usize) -> String {
    let v = |f: &dyn Fn(usize) -> f64| {
        serde_json::to_string(&(0..dim).map(f).collect::<Vec<_>>()).unwrap()
    };
    let block = format!(
        r#"{{"mean": {}, "std": {}, "min": {}, "max": {}, "q01": {}, "q99": {}}}"#,
        v(&|i| 0.1 * i as f64),
        v(&|i| 0.5 + 0.05 * i as f64),
        v(&|i| -1.0 - i as f64),
        v(&|i| 1.0 + i as f64),
        v(&|i| -0.9 - i as f64),
        v(&|i| 0.9 + i as f64)
    );
    format!(
        r#"{{"aloha": {{"observation.state": {block}, "action": {block}, "count": {{"n": 5}}}}, "panda": {{}}}}"#
    )
}

fn aloha_map() -> StateActionMap {
    let e = Embodiment::from_toml(ALOHA, "aloha.toml").unwrap();
    StateActionMap::new(e, &Stats::from_json(&stats_json(14)).unwrap(), 32, 32).unwrap()
}

#[test]
fn normalization_modes_round_trip() {
    let stats = Stats::from_json(&stats_json(3))
        .unwrap()
        .concat("aloha", &["action".into()])
        .unwrap();
    let x = [0.3f32, -2.0, 4.5];
    for mode in [
        NormalizationMode::MeanStd,
        NormalizationMode::MinMax,
        NormalizationMode::Q01Q99,
    ] {
        let n = Normalizer::new(mode, &stats, 3, "action").unwrap();
        let y = n.normalize(&x);
        let back = n.unnormalize(&y);
        for (a, b) in x.iter().zip(&back) {
            assert!((a - b).abs() < 1e-5, "{mode:?}: {a} vs {b}");
        }
    }
    // mean_std is (x − mean)/(std + 1e-6); min_max maps min → −1 and max → +1.
    let n = Normalizer::new(NormalizationMode::MeanStd, &stats, 3, "action").unwrap();
    assert!((n.normalize(&[1.1])[0] - ((1.1f64 - 0.0) / (0.5 + 1e-6)) as f32).abs() < 1e-6);
    let n = Normalizer::new(NormalizationMode::MinMax, &stats, 3, "action").unwrap();
    let y = n.normalize(&[-1.0, 2.0]);
    assert!(
        (y[0] + 1.0).abs() < 1e-5 && (y[1] - 1.0).abs() < 1e-5,
        "{y:?}"
    );
}

#[test]
fn prompt_state_is_normalized_and_padded_in_raw_order() {
    let m = aloha_map();
    let raw: Vec<f32> = (0..14).map(|i| i as f32 * 0.2).collect();
    let s = m.prompt_state(&raw).unwrap();
    assert_eq!(s.len(), 32);
    assert!((s[13] - ((13.0f64 * 0.2 - 1.3) / (0.5 + 0.65 + 1e-6)) as f32).abs() < 1e-5);
    assert!(s[14..].iter().all(|&v| v == 0.0), "padding is zero");
}

#[test]
fn actions_are_unreordered_unnormalized_reabsolutized_and_clipped() {
    let m = aloha_map();
    let state: Vec<f32> = (0..14).map(|i| 10.0 + i as f32).collect();
    // Model slot j holds value j/100 (slots 6, 14, 16.. are unused by aloha).
    let row: Vec<f32> = (0..32).map(|j| j as f32 / 100.0).collect();
    let out = m.actions_out(&[row.clone(), row].concat(), &state).unwrap();
    assert_eq!(out.len(), 2 * 14);
    let reorder = [0usize, 1, 2, 3, 4, 5, 7, 8, 9, 10, 11, 12, 13, 15];
    for i in 0..14 {
        let unnorm = (reorder[i] as f64 / 100.0) * (0.5 + 0.05 * i as f64 + 1e-6) + 0.1 * i as f64;
        let want = if i == 6 || i == 13 {
            unnorm.clamp(0.0, 1.0)
        } else {
            unnorm + state[i] as f64
        };
        assert!(
            (out[i] as f64 - want).abs() < 1e-4,
            "dim {i}: {} vs {want}",
            out[i]
        );
        assert_eq!(out[i], out[14 + i]);
    }
}

#[test]
fn wrong_state_dimension_and_nan_are_refused() {
    let m = aloha_map();
    let e = m.prompt_state(&[0.0; 13]).unwrap_err().to_string();
    assert!(e.contains("13 values") && e.contains("expects 14"), "{e}");
    let mut s = vec![0.0f32; 14];
    s[4] = f32::NAN;
    let e = m.prompt_state(&s).unwrap_err().to_string();
    assert!(e.contains("state[4]") && e.contains("NaN"), "{e}");
    s[4] = f32::INFINITY;
    assert!(m.actions_out(&[0.0; 32], &s).is_err());
}

#[test]
fn missing_stats_key_lists_the_keys_that_exist() {
    let stats = Stats::from_json(&stats_json(14)).unwrap();
    let e = ALOHA.replace("robot = \"aloha\"", "robot = \"franka\"");
    let err = StateActionMap::new(Embodiment::from_toml(&e, "x").unwrap(), &stats, 32, 32)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("\"franka\"") && err.contains("aloha, panda"),
        "{err}"
    );
    let e = ALOHA.replace("features = [\"action\"]", "features = [\"actions\"]");
    let err = StateActionMap::new(Embodiment::from_toml(&e, "x").unwrap(), &stats, 32, 32)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("no feature \"actions\"") && err.contains("action, observation.state"),
        "{err}"
    );
}

#[test]
fn bad_embodiments_are_refused_with_the_reason() {
    let cases = [
        (
            ALOHA.replace("\"cam_right_wrist\"]", "\"cam_right_wrist\", \"cam_low\"]"),
            "4 cameras",
        ),
        (
            ALOHA.replace("control_mode = \"joint\"", "control_mode = \"torque\""),
            "unknown control_mode \"torque\"; known: joint, end_effector, vqa",
        ),
        (
            ALOHA.replace("13, 15]\n[action]", "13, 40]\n[action]"),
            "slot 40 is outside",
        ),
        (
            ALOHA.replace("13, 15]\n[action]", "13, 13]\n[action]"),
            "slot 13 twice",
        ),
        (
            ALOHA.replace("gripper = [6, 13]", "gripper = [6, 13]\ntypo = 1"),
            "unknown field `typo`",
        ),
        (
            ALOHA.replace("delta = [true, ", "delta = ["),
            "action.delta has 13 entries",
        ),
    ];
    for (text, want) in cases {
        let err = Embodiment::from_toml(&text, "bad.toml")
            .map(|_| ())
            .unwrap_err()
            .to_string();
        assert!(err.contains(want), "expected {want:?} in: {err}");
    }
    let e = Embodiment::from_toml(ALOHA, "aloha.toml").unwrap();
    let err = e.slot_of("cam_low").unwrap_err().to_string();
    assert!(
        err.contains("cam_high, cam_left_wrist, cam_right_wrist"),
        "{err}"
    );
    assert_eq!(e.slot_of("cam_left_wrist").unwrap(), 1);
}
