//! `internvla embodiment init` (issue 9, item 7b): the starting TOML printed for the fixture
//! bundles parses once the cameras are filled in and resolves against the same stats; bad input
//! fails with a clear message, a non-zero exit and nothing on stdout.

use internvla_runtime::{Embodiment, StateActionMap, Stats};
use std::path::{Path, PathBuf};
use std::process::Command;

fn bundle(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures/policy")
        .join(name)
}

/// (success, stdout, stderr)
fn init(dir: &Path, robot: Option<&str>) -> (bool, String, String) {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_internvla"));
    cmd.args(["embodiment", "init", "--bundle", dir.to_str().unwrap()]);
    if let Some(r) = robot {
        cmd.args(["--robot", r]);
    }
    let out = cmd.output().expect("run internvla");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        !stderr.contains("panicked"),
        "internvla panicked:\n{stderr}"
    );
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr,
    )
}

/// Generates, fills the camera placeholder, parses and resolves against the bundle's stats.
fn generate_and_resolve(name: &str, robot: Option<&str>) -> (String, StateActionMap) {
    let dir = bundle(name);
    let (ok, text, err) = init(&dir, robot);
    assert!(ok, "{err}");
    // Refused until the cameras are filled in.
    let unfilled = Embodiment::from_toml(&text, "starting.toml").unwrap_err();
    assert!(
        unfilled.to_string().contains("cameras is empty"),
        "{unfilled}"
    );
    assert_eq!(text.matches("cameras = []").count(), 1, "{text}");
    let filled = text.replace("cameras = []", r#"cameras = ["front", "wrist"]"#);
    let e = Embodiment::from_toml(&filled, "starting.toml").unwrap();
    let stats = Stats::from_path(&dir.join("stats.json")).unwrap();
    let map = StateActionMap::new(e, &stats, 32, 32).unwrap();
    (text, map)
}

#[test]
fn split_feature_keys_of_the_f32_bundle() {
    let (text, map) = generate_and_resolve("tiny_a15_f32", None);
    let e = &map.embodiment;
    assert_eq!((e.name.as_str(), e.robot.as_str()), ("panda", "panda"));
    assert_eq!(e.control_mode.as_str(), "end_effector");
    assert_eq!(e.state.features, ["state.ee_pose", "state.gripper"]);
    assert_eq!(e.action.features, ["action.ee_pose", "action.gripper"]);
    assert_eq!((map.state_dim, map.action_dim), (7, 7));
    assert_eq!(e.cameras, ["front", "wrist"]);
    for line in [
        r#"#   "state.ee_pose"          width 6   (dims 0..=5; stats: mean, std, min, max, q01, q99)"#,
        r#"#   "action.gripper"         width 1   (dim 6; "#,
        "normalization = \"mean_std\"",
        "# delta = [true, true, true, true, true, true, false]",
        "# gripper = [6]",
        "# clip_to_stats = true",
        "slot 0 = primary",
    ] {
        assert!(text.contains(line), "lacks {line:?}:\n{text}");
    }
}

#[test]
fn each_robot_of_the_bf16_bundle() {
    for robot in ["aloha", "agilex"] {
        let (text, map) = generate_and_resolve("tiny_a15_bf16", Some(robot));
        assert_eq!(map.embodiment.robot, robot);
        assert_eq!(map.embodiment.state.features, ["observation.state"]);
        assert_eq!(map.embodiment.action.features, ["action"]);
        assert_eq!((map.state_dim, map.action_dim), (14, 14));
        assert!(text.contains("# Other robots in stats.json"), "{text}");
    }
}

#[test]
fn several_robots_without_robot_are_refused_with_the_list() {
    let (ok, out, err) = init(&bundle("tiny_a15_bf16"), None);
    assert!(!ok && out.is_empty(), "{out}");
    assert!(
        err.contains("2 robots (agilex, aloha)") && err.contains("--robot KEY"),
        "{err}"
    );
}

#[test]
fn unknown_robot_lists_the_known_ones() {
    let (ok, out, err) = init(&bundle("tiny_a15_bf16"), Some("ur5"));
    assert!(!ok && out.is_empty(), "{out}");
    assert!(
        err.contains("\"ur5\"") && err.contains("the file has: agilex, aloha"),
        "{err}"
    );
}

#[test]
fn stats_without_robots() {
    let d = tempfile::tempdir().unwrap();
    std::fs::write(d.path().join("stats.json"), "{}").unwrap();
    let (ok, out, err) = init(d.path(), None);
    assert!(!ok && out.is_empty(), "{out}");
    assert!(err.contains("no robots"), "{err}");
}

#[test]
fn missing_bundle_dir_and_missing_stats() {
    let d = tempfile::tempdir().unwrap();
    let (ok, out, err) = init(&d.path().join("nope"), None);
    assert!(!ok && out.is_empty(), "{out}");
    assert!(
        err.contains("nope") && err.contains("not a directory"),
        "{err}"
    );
    let (ok, out, err) = init(d.path(), None);
    assert!(!ok && out.is_empty(), "{out}");
    assert!(err.contains("no stats.json"), "{err}");
}

#[test]
fn malformed_stats_json() {
    let d = tempfile::tempdir().unwrap();
    std::fs::write(d.path().join("stats.json"), "[1, 2]").unwrap();
    let (ok, out, err) = init(d.path(), None);
    assert!(!ok && out.is_empty(), "{out}");
    assert!(err.contains("stats.json"), "{err}");
}
