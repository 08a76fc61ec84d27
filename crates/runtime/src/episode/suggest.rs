//! `internvla infer --suggest-map EPISODE`: a commented starting `[mcap]` map from the channels
//! an episode holds (image topics as cameras, JointState / array topics as state and action
//! candidates, String topics as the instruction), with message counts and rates.

use super::episode_err;
use super::read::EpisodeFiles;
use crate::error::Result;
use std::collections::BTreeMap;
use std::fmt::Write;
use std::path::Path;

#[derive(Default)]
struct Topic {
    schema: String,
    encoding: String,
    count: usize,
    first: u64,
    last: u64,
    names: Vec<String>,
}

fn toml_str(s: &str) -> String {
    serde_json::to_string(s).unwrap_or_else(|_| format!("\"{s}\""))
}

/// The suggested map as TOML text.
pub fn suggest_map(path: &Path) -> Result<String> {
    let files = EpisodeFiles::open(path)?;
    let mut topics: BTreeMap<String, Topic> = BTreeMap::new();
    for (file, bytes) in &files.maps {
        let stream = mcap::MessageStream::new(bytes)
            .map_err(|e| episode_err(file, format!("cannot read: {e}")))?;
        for message in stream {
            let message = message.map_err(|e| episode_err(file, format!("cannot read: {e}")))?;
            let t = topics.entry(message.channel.topic.clone()).or_default();
            if t.count == 0 {
                t.schema = message
                    .channel
                    .schema
                    .as_ref()
                    .map(|s| s.name.clone())
                    .unwrap_or_default();
                t.encoding = message.channel.message_encoding.clone();
                t.first = message.log_time;
                if t.schema == "sensor_msgs/msg/JointState" {
                    if let Ok(js) = cdr::deserialize::<super::decode::JointStateMsg>(&message.data)
                    {
                        t.names = js.name;
                    }
                }
            }
            t.count += 1;
            t.first = t.first.min(message.log_time);
            t.last = t.last.max(message.log_time);
        }
    }
    let rate = |t: &Topic| {
        if t.count > 1 && t.last > t.first {
            (t.count - 1) as f64 / ((t.last - t.first) as f64 * 1e-9)
        } else {
            0.0
        }
    };
    let is_image = |s: &str| {
        matches!(
            s,
            "sensor_msgs/msg/Image"
                | "sensor_msgs/msg/CompressedImage"
                | "foxglove.RawImage"
                | "foxglove.CompressedImage"
        )
    };
    let is_vector = |s: &str| {
        matches!(
            s,
            "sensor_msgs/msg/JointState"
                | "std_msgs/msg/Float64MultiArray"
                | "trajectory_msgs/msg/JointTrajectory"
        )
    };
    let mut out = String::new();
    let _ = writeln!(out, "# [mcap] map suggested from {} — check every line, then paste it into the embodiment TOML.", path.display());
    let _ = writeln!(out, "# Topics found:");
    for (name, t) in &topics {
        let _ = writeln!(
            out,
            "#   {name}: {} ({}), {} messages, {:.1} Hz",
            t.schema,
            t.encoding,
            t.count,
            rate(t)
        );
    }
    let state_rate = topics
        .values()
        .filter(|t| is_vector(&t.schema))
        .map(rate)
        .fold(0.0, f64::max);
    let grid = if state_rate >= 1.0 {
        state_rate.min(30.0).round()
    } else {
        10.0
    };
    let _ = writeln!(out, "[mcap]");
    let _ = writeln!(out, "rate_hz = {grid}              # the policy's control rate; observations are aligned on this grid");
    let _ = writeln!(out, "time = \"header\"           # header stamps (log time where a message has none), or \"log\"");
    let _ = writeln!(out, "max_skew_ms = 50          # grid times whose sources are further apart are skipped and counted");
    match topics
        .iter()
        .find(|(_, t)| t.schema == "std_msgs/msg/String")
    {
        Some((name, _)) => {
            let _ = writeln!(out, "instruction = {{ topic = {} }}", toml_str(name));
        }
        None => {
            let _ = writeln!(out, "instruction = {{ text = \"describe the task here\" }}   # or {{ metadata = \"task\" }}");
        }
    }
    let _ = writeln!(out, "[mcap.cameras]            # embodiment camera name = topic (≤ 3: primary, left wrist, right wrist)");
    for (i, (name, _)) in topics
        .iter()
        .filter(|(_, t)| is_image(&t.schema))
        .enumerate()
    {
        let _ = writeln!(
            out,
            "{}camera_{i} = {}",
            if i < 3 { "" } else { "# " },
            toml_str(name)
        );
    }
    let vectors: Vec<(&String, &Topic)> = topics
        .iter()
        .filter(|(_, t)| is_vector(&t.schema))
        .collect();
    for (side, pick) in [("state", vectors.first()), ("action", vectors.get(1))] {
        let _ = writeln!(
            out,
            "[mcap.{side}]{}",
            if side == "action" {
                "             # recorded actions, optional (for metrics)"
            } else {
                ""
            }
        );
        match pick {
            Some((name, t)) => {
                let _ = writeln!(out, "topic = {}", toml_str(name));
                if t.schema == "std_msgs/msg/Float64MultiArray" {
                    let _ = writeln!(out, "field = \"data\"");
                } else {
                    let _ = writeln!(
                        out,
                        "field = \"position\"        # position, velocity or effort"
                    );
                    let names: Vec<String> = t.names.iter().map(|n| toml_str(n)).collect();
                    let _ = writeln!(out, "names = [{}]", names.join(", "));
                }
            }
            None => {
                let _ = writeln!(
                    out,
                    "# topic = \"/robot/{side}\"   (no JointState or array topic found)"
                );
            }
        }
    }
    Ok(out)
}
