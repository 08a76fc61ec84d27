//! [`Embodiment::starting_toml`]: a commented starting embodiment from a bundle's `stats.json`
//! (`internvla embodiment init`), for official bundles that carry none.

use super::{ControlMode, Embodiment, MAX_VIEWS};
use crate::error::{Result, RuntimeError};
use crate::normalize::NormalizationMode;
use crate::stats::{FeatureStats, Stats};
use std::fmt::Write as _;
#[cfg(test)]
use std::path::Path;

/// `writeln!` into a `String`, which cannot fail.
macro_rules! line {
    ($out:expr) => {
        $out.push('\n')
    };
    ($out:expr, $($arg:tt)*) => {{
        let _ = writeln!($out, $($arg)*);
    }};
}

/// Model slots the embodiment checks `reorder` against.
const MODEL_SLOTS: usize = 32;

/// A TOML basic string (JSON's escapes are TOML's).
fn quoted(s: &str) -> String {
    serde_json::Value::from(s).to_string()
}

fn quoted_list<'a>(items: impl IntoIterator<Item = &'a str>) -> String {
    let items: Vec<String> = items.into_iter().map(quoted).collect();
    format!("[{}]", items.join(", "))
}

fn int_list(items: impl IntoIterator<Item = usize>) -> String {
    let items: Vec<String> = items.into_iter().map(|i| i.to_string()).collect();
    format!("[{}]", items.join(", "))
}

/// The features of one side (state or action) chosen from a robot's statistics.
struct Side<'a> {
    /// Concatenated in this order.
    chosen: Vec<(&'a str, &'a FeatureStats)>,
    /// Keys of the same kind left out because a combined key (`observation.state`, `action`)
    /// covers them.
    alternatives: Vec<(&'a str, &'a FeatureStats)>,
}

impl<'a> Side<'a> {
    /// `combined` when present, else every key containing `word` that `taken` does not hold.
    fn pick(
        features: &'a std::collections::BTreeMap<String, FeatureStats>,
        combined: &[&str],
        word: &str,
        taken: &[&str],
    ) -> Self {
        let like: Vec<(&str, &FeatureStats)> = features
            .iter()
            .map(|(k, f)| (k.as_str(), f))
            .filter(|(k, _)| k.contains(word) && !taken.contains(k))
            .collect();
        match combined.iter().find(|c| features.contains_key(**c)) {
            Some(c) => Side {
                chosen: like.iter().copied().filter(|(k, _)| k == c).collect(),
                alternatives: like.iter().copied().filter(|(k, _)| k != c).collect(),
            },
            None => Side {
                chosen: like,
                alternatives: Vec::new(),
            },
        }
    }

    fn width(&self) -> usize {
        self.chosen.iter().map(|(_, f)| f.width()).sum()
    }

    fn keys(&self) -> Vec<&'a str> {
        self.chosen.iter().map(|(k, _)| *k).collect()
    }

    /// Raw dims of the chosen features whose key contains `word`.
    fn dims_named(&self, word: &str) -> Vec<usize> {
        let mut dims = Vec::new();
        let mut at = 0;
        for (k, f) in &self.chosen {
            if k.contains(word) {
                dims.extend(at..at + f.width());
            }
            at += f.width();
        }
        dims
    }

    /// The `features = [...]` line, after a comment with each feature's width and raw dims.
    fn write_features(&self, w: &mut String, side: &str) {
        let width = self.width();
        line!(w, "# stats.json features concatenated in this order into the raw {side} ({width} values):");
        let mut at = 0;
        for (k, f) in &self.chosen {
            let n = f.width();
            let dims = match n {
                0 => "no dims".to_string(),
                1 => format!("dim {at}"),
                _ => format!("dims {at}..={}", at + n - 1),
            };
            let stats = f.available().join(", ");
            line!(
                w,
                "#   {:<24} width {n:<3} ({dims}; stats: {stats})",
                quoted(k)
            );
            at += n;
        }
        if self.chosen.len() > 1 {
            line!(
                w,
                "# (sorted by key: put them in the order your robot's {side} vector has)"
            );
        }
        if !self.alternatives.is_empty() {
            let alt: Vec<String> = self
                .alternatives
                .iter()
                .map(|(k, f)| format!("{} ({})", quoted(k), f.width()))
                .collect();
            line!(
                w,
                "# Also in stats.json, covered by the key below and not used: {}",
                alt.join(", ")
            );
        }
        line!(w, "features = {}", quoted_list(self.keys()));
        if width > MODEL_SLOTS {
            line!(
                w,
                "# NOTE: {width} values exceed the model's {MODEL_SLOTS} slots; drop a feature."
            );
        }
    }
}

/// The first mode whose statistics every chosen feature has.
fn pick_normalization(features: &[(&str, &FeatureStats)]) -> Option<NormalizationMode> {
    let has = |f: &FeatureStats, mode: NormalizationMode| match mode {
        NormalizationMode::MeanStd => f.mean.is_some() && f.std.is_some(),
        NormalizationMode::MinMax => f.min.is_some() && f.max.is_some(),
        NormalizationMode::Q01Q99 => f.q01.is_some() && f.q99.is_some(),
    };
    [
        NormalizationMode::MeanStd,
        NormalizationMode::MinMax,
        NormalizationMode::Q01Q99,
    ]
    .into_iter()
    .find(|&m| features.iter().all(|(_, f)| has(f, m)))
}

fn mode_name(mode: NormalizationMode) -> &'static str {
    match mode {
        NormalizationMode::MeanStd => "mean_std",
        NormalizationMode::MinMax => "min_max",
        NormalizationMode::Q01Q99 => "q01_q99",
    }
}

/// End-effector when a feature key names a pose (`ee`, `eef`, `pose`, `cartesian`,
/// `end_effector`), else joint.
fn guess_control_mode(keys: &[&str]) -> ControlMode {
    let pose = keys.iter().any(|k| {
        k.contains("end_effector")
            || k.split(['.', '_', '-', '/'])
                .any(|t| matches!(t, "ee" | "eef" | "pose" | "cartesian"))
    });
    if pose {
        ControlMode::EndEffector
    } else {
        ControlMode::Joint
    }
}

impl Embodiment {
    /// A commented starting embodiment for one robot of `stats` (what `internvla embodiment
    /// init` prints): the robot key, a control mode guessed from the feature names, the first
    /// normalization the statistics support, the state features (`observation.state`, else every
    /// key containing "state") and action features (`action`, else every key containing
    /// "action") with their widths, and `reorder`/`delta`/`gripper`/`clip_to_stats` commented
    /// out with what they mean. `cameras` is left empty, so the file is refused until the user
    /// names their cameras.
    ///
    /// Without `robot`, a file with one robot uses it; a file with several is refused with the
    /// list (a wrong stats key would normalize silently with another robot's statistics).
    pub fn starting_toml(stats: &Stats, robot: Option<&str>) -> Result<String> {
        let robots = stats.robots();
        let robot = match (robot, robots.as_slice()) {
            (_, []) => {
                return Err(RuntimeError::Stats(
                    "the file has no robots (expected {robot: {feature: {mean, std, min, max, q01, q99}}})".into(),
                ))
            }
            (Some(r), _) => r,
            (None, [only]) => only,
            (None, several) => {
                return Err(RuntimeError::Stats(format!(
                    "{} robots in the file ({}): name the one this embodiment is for",
                    several.len(),
                    several.join(", ")
                )))
            }
        };
        let features = stats.features(robot)?;
        let have = || {
            let k: Vec<String> = features
                .iter()
                .map(|(k, f)| format!("{k} ({})", f.width()))
                .collect();
            if k.is_empty() {
                "no feature statistics".to_string()
            } else {
                k.join(", ")
            }
        };
        let state = Side::pick(features, &["observation.state", "state"], "state", &[]);
        let action = Side::pick(features, &["action"], "action", &state.keys());
        for (side, picked, rule) in [
            (
                "state",
                &state,
                "observation.state or a key containing \"state\"",
            ),
            ("action", &action, "action or a key containing \"action\""),
        ] {
            if picked.chosen.is_empty() {
                return Err(RuntimeError::Stats(format!(
                    "robot \"{robot}\" has no {side} feature ({rule}); it has: {}",
                    have()
                )));
            }
        }
        let used: Vec<(&str, &FeatureStats)> =
            state.chosen.iter().chain(&action.chosen).copied().collect();
        let normalization = pick_normalization(&used).ok_or_else(|| {
            RuntimeError::Stats(format!(
                "robot \"{robot}\": no normalization is possible, the features lack mean+std, min+max and q01+q99 alike; it has: {}",
                have()
            ))
        })?;

        let mut out = String::new();
        let w = &mut out;
        // 1. top level: names, mode, normalization, cameras
        line!(w, "# Starting embodiment for robot {}, generated from stats.json by `internvla embodiment init`.", quoted(robot));
        line!(
            w,
            "# Check every line and fill in `cameras` (the file is refused while it is empty)."
        );
        line!(
            w,
            "# The format is documented at the top of crates/runtime/src/embodiment/mod.rs."
        );
        if robots.len() > 1 {
            let other: Vec<&str> = robots.iter().copied().filter(|r| *r != robot).collect();
            line!(
                w,
                "# Other robots in stats.json (--robot KEY): {}",
                other.join(", ")
            );
        }
        line!(w);
        line!(w, "name = {}  # for logs", quoted(robot));
        line!(w, "robot = {}  # the stats.json key", quoted(robot));
        line!(w, "# The prompt's `Control Mode: <…>`: joint | end_effector | vqa. Guessed from the feature");
        line!(
            w,
            "# names: set it to what the policy was trained with for this robot."
        );
        let keys: Vec<&str> = used.iter().map(|(k, _)| *k).collect();
        line!(
            w,
            "control_mode = {}",
            quoted(guess_control_mode(&keys).as_str())
        );
        let common: Vec<&str> = ["mean", "std", "min", "max", "q01", "q99"]
            .into_iter()
            .filter(|s| used.iter().all(|(_, f)| f.available().contains(s)))
            .collect();
        line!(w, "# mean_std (the official default; needs mean, std) | min_max (min, max) | q01_q99 (q01, q99).");
        line!(
            w,
            "# This robot's state and action features all have: {}.",
            common.join(", ")
        );
        line!(w, "normalization = {}", quoted(mode_name(normalization)));
        line!(w, "# Your camera names in view-slot order, at most {MAX_VIEWS}: slot 0 = primary (third-person");
        line!(
            w,
            "# or head), slot 1 = left (or only) wrist, slot 2 = right wrist. They are the NAME in"
        );
        line!(
            w,
            "# `--image NAME=PATH`; the model only sees the slot. For example:"
        );
        line!(
            w,
            "#   cameras = [\"cam_high\", \"cam_left_wrist\", \"cam_right_wrist\"]"
        );
        let image_keys: Vec<&str> = features
            .keys()
            .filter_map(|k| k.strip_prefix("observation.images."))
            .collect();
        if !image_keys.is_empty() {
            line!(
                w,
                "# stats.json has image features named {}",
                quoted_list(image_keys)
            );
        }
        line!(w, "cameras = []  # FILL IN");
        let others: Vec<String> = features
            .iter()
            .filter(|(k, _)| {
                ![&state, &action].iter().any(|side| {
                    side.chosen
                        .iter()
                        .chain(&side.alternatives)
                        .any(|(c, _)| c == k)
                })
            })
            .map(|(k, f)| format!("{} ({})", quoted(k), f.width()))
            .collect();
        if !others.is_empty() {
            line!(
                w,
                "# Other features in stats.json, neither state nor action: {}",
                others.join(", ")
            );
        }
        // 2. [state]
        line!(w);
        line!(w, "[state]");
        state.write_features(w, "state");
        line!(w, "# Model slot (0..{}) of each raw dim; identity when absent. Only needed when the policy", MODEL_SLOTS - 1);
        line!(
            w,
            "# was trained with a slot layout (ALOHA's 14 dims go to slots 0-5, 7-13, 15)."
        );
        line!(w, "# reorder = {}", int_list(0..state.width()));
        // 3. [action]
        let (state_dim, action_dim) = (state.width(), action.width());
        line!(w);
        line!(w, "[action]");
        action.write_features(w, "action");
        line!(
            w,
            "# Model slot of each raw dim, as for the state (usually the same list)."
        );
        line!(w, "# reorder = {}", int_list(0..action_dim));
        let grippers = action.dims_named("gripper");
        line!(
            w,
            "# Per raw action dim: true when the policy predicts it as a delta from the state at"
        );
        line!(
            w,
            "# chunk start (absolute otherwise, the default). Take it from the training config."
        );
        if state_dim == action_dim {
            line!(
                w,
                "# Deltas need the state and action widths to match (here both {action_dim})."
            );
        } else {
            line!(w, "# Deltas need the state and action widths to match (here {state_dim} and {action_dim}: they do not).");
        }
        let delta: Vec<&str> = (0..action_dim)
            .map(|i| {
                if grippers.contains(&i) {
                    "false"
                } else {
                    "true"
                }
            })
            .collect();
        line!(w, "# delta = [{}]", delta.join(", "));
        line!(
            w,
            "# Raw action dims that are grippers: always absolute, clipped to [0, 1]."
        );
        if grippers.is_empty() {
            line!(w, "# No feature is named \"gripper\"; ALOHA's are [6, 13].");
        } else {
            line!(w, "# (the dims of the features named \"gripper\")");
        }
        line!(w, "# gripper = {}", int_list(grippers));
        line!(
            w,
            "# Clip unnormalized actions to the stats' [min, max] (needs min and max)."
        );
        line!(w, "# clip_to_stats = true");
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::state_action_map::StateActionMap;

    fn fixture_stats(bundle: &str) -> Stats {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../tests/fixtures/policy")
            .join(bundle)
            .join("stats.json");
        Stats::from_path(&path).unwrap()
    }

    /// The starting text with `cameras` filled in, parsed and resolved against `stats`.
    fn filled(text: &str, stats: &Stats) -> StateActionMap {
        assert_eq!(text.matches("cameras = []").count(), 1, "{text}");
        let text = text.replace("cameras = []", r#"cameras = ["front"]"#);
        let e = Embodiment::from_toml(&text, "starting.toml").unwrap();
        StateActionMap::new(e, stats, 32, 32).unwrap()
    }

    #[test]
    fn starting_toml_of_split_keys() {
        let stats = fixture_stats("tiny_a15_f32");
        let text = Embodiment::starting_toml(&stats, None).unwrap();
        let map = filled(&text, &stats);
        let e = &map.embodiment;
        assert_eq!(e.robot, "panda");
        assert_eq!(e.control_mode, ControlMode::EndEffector);
        assert_eq!(e.normalization, NormalizationMode::MeanStd);
        assert_eq!(e.state.features, ["state.ee_pose", "state.gripper"]);
        assert_eq!(e.action.features, ["action.ee_pose", "action.gripper"]);
        assert_eq!((map.state_dim, map.action_dim), (7, 7));
        assert!(e.action.delta.is_none() && e.action.gripper.is_empty());
        assert!(text.contains("# gripper = [6]"), "{text}");
        assert!(text.contains("# delta = [true, true, true, true, true, true, false]"));
    }

    #[test]
    fn starting_toml_of_combined_keys() {
        let stats = fixture_stats("tiny_a15_bf16");
        let text = Embodiment::starting_toml(&stats, Some("aloha")).unwrap();
        let map = filled(&text, &stats);
        assert_eq!(map.embodiment.control_mode, ControlMode::Joint);
        assert_eq!(map.embodiment.state.features, ["observation.state"]);
        assert_eq!(map.embodiment.action.features, ["action"]);
        assert_eq!((map.state_dim, map.action_dim), (14, 14));
    }

    #[test]
    fn unfilled_cameras_are_refused() {
        let stats = fixture_stats("tiny_a15_bf16");
        let text = Embodiment::starting_toml(&stats, Some("agilex")).unwrap();
        let err = Embodiment::from_toml(&text, "starting.toml").unwrap_err();
        assert!(err.to_string().contains("cameras is empty"), "{err}");
    }

    #[test]
    fn combined_key_wins_and_others_are_listed() {
        let block = r#"{"mean": [0, 0], "std": [1, 1], "min": [-1, -1], "max": [1, 1]}"#;
        let json = format!(
            r#"{{"r": {{"observation.state": {block}, "observation.state.arm": {block},
                "action": {block}, "observation.images.top": {block}, "velocity": {block}}}}}"#
        );
        let stats = Stats::from_json(&json).unwrap();
        let text = Embodiment::starting_toml(&stats, None).unwrap();
        let map = filled(&text, &stats);
        assert_eq!(map.embodiment.state.features, ["observation.state"]);
        assert!(
            text.contains(r#"not used: "observation.state.arm" (2)"#),
            "{text}"
        );
        assert!(text.contains(r#"image features named ["top"]"#), "{text}");
        assert!(
            text.contains(
                r#"neither state nor action: "observation.images.top" (2), "velocity" (2)"#
            ),
            "{text}"
        );
        assert!(text.contains("all have: mean, std, min, max."), "{text}");
    }

    #[test]
    fn min_max_when_mean_std_is_missing() {
        let block = r#"{"min": [-1], "max": [1]}"#;
        let json = format!(r#"{{"r": {{"state": {block}, "action": {block}}}}}"#);
        let stats = Stats::from_json(&json).unwrap();
        let text = Embodiment::starting_toml(&stats, None).unwrap();
        assert_eq!(
            filled(&text, &stats).embodiment.normalization,
            NormalizationMode::MinMax
        );
    }

    #[test]
    fn bad_robots_are_named() {
        let msg = |json: &str, robot: Option<&str>| {
            let stats = Stats::from_json(json).unwrap();
            Embodiment::starting_toml(&stats, robot)
                .unwrap_err()
                .to_string()
        };
        assert!(msg("{}", None).contains("no robots"));
        let two = r#"{"a": {"state": {"mean": [0]}}, "b": {"state": {"mean": [0]}}}"#;
        let m = msg(two, None);
        assert!(m.contains("2 robots in the file (a, b)"), "{m}");
        let m = msg(two, Some("c"));
        assert!(
            m.contains("\"c\"") && m.contains("the file has: a, b"),
            "{m}"
        );
        let m = msg(r#"{"a": {"state": {"mean": [0]}}}"#, None);
        assert!(
            m.contains("no action feature") && m.contains("state (1)"),
            "{m}"
        );
    }
}
