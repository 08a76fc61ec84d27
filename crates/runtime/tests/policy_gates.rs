//! The safety gates sit in `Policy`'s one inference path: the fixture bundle (end-effector
//! control) with a `[safety]` table whose workspace box clips, then rejects, then a staleness
//! limit on a live call. What `act`, `infer`, `serve` and Python run is this path.

use internvla_model::policy::RgbImage;
use internvla_runtime::{
    Bundle, ChunkStatus, Embodiment, Noise, Observation, Policy, PolicyOptions,
};
use std::path::PathBuf;

fn bundle_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/policy/tiny_a15_f32")
}

fn policy_with(safety: &str) -> Policy {
    let dir = bundle_dir();
    let text = std::fs::read_to_string(dir.join("embodiment.toml")).unwrap() + safety;
    let embodiment = Embodiment::from_toml(&text, "test embodiment").unwrap();
    let bundle = Bundle::open(&dir, None).unwrap();
    Policy::load(
        &bundle,
        PolicyOptions {
            embodiment: Some(embodiment),
            ..Default::default()
        },
    )
    .unwrap()
}

fn observation(stamp_ns: Option<u64>) -> Observation {
    let frame = RgbImage::open(bundle_dir().join("image.png")).unwrap();
    Observation {
        views: vec![("image".into(), frame)],
        state: vec![0.316, -0.438, 0.353, -1.026, 0.718, -0.395, 0.056],
        task: "pick up the cube".into(),
        control_mode: None,
        stamp_ns,
    }
}

#[test]
fn the_workspace_gate_clips_or_rejects_inside_infer() {
    // A box around the state's x, y, z with a 1 mm margin: the chunk wanders out of it.
    let clip = policy_with(
        "\n[safety]\nworkspace = { min = [0.315, -0.439, 0.352], max = [0.317, -0.437, 0.354], gate = \"clip\" }\n",
    );
    let free = policy_with("");
    let obs = observation(None);
    let loose = free.infer_with(&obs, &Noise::Seed(0)).unwrap();
    assert_eq!(loose.header.status, ChunkStatus::Ok);
    let chunk = clip.infer_with(&obs, &Noise::Seed(0)).unwrap();
    assert_eq!(chunk.header.status, ChunkStatus::Clipped);
    assert!(chunk.header.violations.workspace > 0);
    for row in chunk.actions.chunks(7) {
        assert!(
            (0.315..=0.317).contains(&row[0]) && (0.352..=0.354).contains(&row[2]),
            "{row:?}"
        );
    }
    let ee = chunk.header.end_effector.unwrap();
    assert!((ee[0] - f64::from(chunk.actions[0])).abs() < 1e-12);
    let reject = policy_with(
        "\n[safety]\nworkspace = { min = [0.315, -0.439, 0.352], max = [0.317, -0.437, 0.354], gate = \"reject\" }\n",
    );
    let chunk = reject.infer_with(&obs, &Noise::Seed(0)).unwrap();
    assert_eq!(chunk.header.status, ChunkStatus::Rejected);
    assert!(
        chunk.actions.is_empty(),
        "a rejected chunk carries no actions"
    );
    let model_diff = chunk
        .actions_model
        .iter()
        .zip(&loose.actions_model)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(model_diff <= 1e-5, "the model chunk is kept: {model_diff}");
    assert!(chunk
        .header
        .warnings
        .iter()
        .any(|w| w.contains("workspace")));
}

#[test]
fn staleness_applies_to_live_calls_only() {
    let policy = policy_with("\n[safety]\nmax_age_ms = 50\n");
    let now = 10_000_000_000_000u64;
    let old = observation(Some(now - 200_000_000));
    // Replay (no clock): served.
    assert_eq!(
        policy
            .infer_with(&old, &Noise::Seed(0))
            .unwrap()
            .header
            .status,
        ChunkStatus::Ok
    );
    // Live: 200 ms old, stale, no model run, no actions.
    let stale = policy.infer_at(&old, &Noise::Seed(0), now).unwrap();
    assert_eq!(stale.header.status, ChunkStatus::Stale);
    assert_eq!(stale.header.violations.staleness, 1);
    assert!(stale.actions.is_empty());
}
