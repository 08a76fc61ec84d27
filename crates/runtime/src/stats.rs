//! `stats.json`: `{robot: {feature_key: {mean, std, min, max, q01, q99, …}}}` in the raw
//! (un-reordered, un-padded) dimension order (official_model.md §2.3).

use crate::error::{Result, RuntimeError};
use std::collections::BTreeMap;
use std::path::Path;

/// Per-dimension statistics of one feature.
#[derive(Clone, Debug, Default, serde::Deserialize)]
pub struct FeatureStats {
    /// Mean.
    #[serde(default)]
    pub mean: Option<Vec<f64>>,
    /// Standard deviation.
    #[serde(default)]
    pub std: Option<Vec<f64>>,
    /// Minimum.
    #[serde(default)]
    pub min: Option<Vec<f64>>,
    /// Maximum.
    #[serde(default)]
    pub max: Option<Vec<f64>>,
    /// 1st percentile.
    #[serde(default)]
    pub q01: Option<Vec<f64>>,
    /// 99th percentile.
    #[serde(default)]
    pub q99: Option<Vec<f64>>,
}

impl FeatureStats {
    /// The names of the statistics present, in the file's order (`mean`, `std`, `min`, `max`,
    /// `q01`, `q99`).
    pub fn available(&self) -> Vec<&'static str> {
        self.fields()
            .into_iter()
            .filter_map(|(name, v)| v.map(|_| name))
            .collect()
    }

    /// Width of the feature: the length of its first statistic present (0 when none is).
    pub fn width(&self) -> usize {
        self.fields()
            .into_iter()
            .find_map(|(_, v)| v.map(Vec::len))
            .unwrap_or(0)
    }

    fn fields(&self) -> [(&'static str, Option<&Vec<f64>>); 6] {
        [
            ("mean", self.mean.as_ref()),
            ("std", self.std.as_ref()),
            ("min", self.min.as_ref()),
            ("max", self.max.as_ref()),
            ("q01", self.q01.as_ref()),
            ("q99", self.q99.as_ref()),
        ]
    }
}

/// All robots' statistics.
#[derive(Clone, Debug, Default)]
pub struct Stats {
    robots: BTreeMap<String, BTreeMap<String, FeatureStats>>,
}

impl Stats {
    /// Reads stats.json.
    pub fn from_path(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| RuntimeError::io(path, e))?;
        Self::from_json(&text)
    }

    /// Parses stats.json text. Entries that are not feature statistics (e.g. a `count` scalar)
    /// are skipped.
    pub fn from_json(text: &str) -> Result<Self> {
        let raw: BTreeMap<String, BTreeMap<String, serde_json::Value>> = serde_json::from_str(text)
            .map_err(|e| {
                RuntimeError::Stats(format!("not {{robot: {{feature: {{stat: [..]}}}}}}: {e}"))
            })?;
        let mut robots = BTreeMap::new();
        for (robot, features) in raw {
            let mut parsed = BTreeMap::new();
            for (key, v) in features {
                match serde_json::from_value::<FeatureStats>(v) {
                    Ok(fs)
                        if fs.mean.is_some()
                            || fs.std.is_some()
                            || fs.min.is_some()
                            || fs.max.is_some()
                            || fs.q01.is_some()
                            || fs.q99.is_some() =>
                    {
                        parsed.insert(key, fs);
                    }
                    _ => {}
                }
            }
            robots.insert(robot, parsed);
        }
        Ok(Stats { robots })
    }

    /// Robot keys present.
    pub fn robots(&self) -> Vec<&str> {
        self.robots.keys().map(String::as_str).collect()
    }

    /// The features of one robot by key (sorted by key), or an error listing the robots the file
    /// has.
    pub fn features(&self, robot: &str) -> Result<&BTreeMap<String, FeatureStats>> {
        self.robots.get(robot).ok_or_else(|| {
            RuntimeError::Stats(if self.robots.is_empty() {
                format!("no statistics for robot \"{robot}\"; the file has no robots")
            } else {
                format!(
                    "no statistics for robot \"{robot}\"; the file has: {}",
                    self.robots().join(", ")
                )
            })
        })
    }

    /// The features of `robot` concatenated in order (e.g. split A1 keys), as one block.
    pub fn concat(&self, robot: &str, features: &[String]) -> Result<FeatureStats> {
        let r = self.features(robot)?;
        let mut out = FeatureStats::default();
        for f in features {
            let fs = r.get(f).ok_or_else(|| {
                let have: Vec<&str> = r.keys().map(String::as_str).collect();
                RuntimeError::Stats(format!(
                    "robot \"{robot}\" has no feature \"{f}\"; it has: {}",
                    have.join(", ")
                ))
            })?;
            for (dst, src) in [
                (&mut out.mean, &fs.mean),
                (&mut out.std, &fs.std),
                (&mut out.min, &fs.min),
                (&mut out.max, &fs.max),
                (&mut out.q01, &fs.q01),
                (&mut out.q99, &fs.q99),
            ] {
                match (dst.as_mut(), src) {
                    (Some(d), Some(s)) => d.extend_from_slice(s),
                    (None, Some(s)) if f == &features[0] => *dst = Some(s.clone()),
                    // A stat missing in one of the concatenated features makes it unusable.
                    _ => *dst = None,
                }
            }
        }
        Ok(out)
    }
}
