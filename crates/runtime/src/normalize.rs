//! Normalization of states and actions (official_model.md §2.3; openpi/lerobot conventions):
//! `mean_std` (x−mean)/(std+1e-6), `min_max` and `q01_q99` mapping [lo, hi] to [−1, 1] with 1e-6
//! added to the span. Inverses undo each exactly; dims past the stats length pass through.

use crate::error::{Result, RuntimeError};
use crate::stats::FeatureStats;

/// Which statistics normalize a feature.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Deserialize, serde::Serialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum NormalizationMode {
    /// (x − mean) / (std + 1e-6): the official default.
    #[default]
    MeanStd,
    /// 2 (x − min) / (max − min + 1e-6) − 1.
    MinMax,
    /// 2 (x − q01) / (q99 − q01 + 1e-6) − 1.
    Q01Q99,
}

/// Per-dimension affine normalization x_n = (x − offset) / scale (then −1 for range modes).
#[derive(Clone, Debug)]
pub struct Normalizer {
    mode: NormalizationMode,
    offset: Vec<f64>,
    scale: Vec<f64>,
    /// [min, max] per dim, for clipping unnormalized values.
    pub range: Option<(Vec<f64>, Vec<f64>)>,
}

const EPS: f64 = 1e-6;

impl Normalizer {
    /// Builds from statistics; `what` names the feature in errors; `dim` is the expected width.
    pub fn new(
        mode: NormalizationMode,
        stats: &FeatureStats,
        dim: usize,
        what: &str,
    ) -> Result<Self> {
        let need = |v: &Option<Vec<f64>>, name: &str| -> Result<Vec<f64>> {
            let v = v.clone().ok_or_else(|| {
                RuntimeError::Stats(format!(
                    "{what}: normalization {mode:?} needs \"{name}\", which is missing"
                ))
            })?;
            if v.len() != dim {
                return Err(RuntimeError::Stats(format!(
                    "{what}: \"{name}\" has {} values, the embodiment has {dim} dims",
                    v.len()
                )));
            }
            Ok(v)
        };
        let (offset, scale) = match mode {
            NormalizationMode::MeanStd => {
                let std = need(&stats.std, "std")?;
                (
                    need(&stats.mean, "mean")?,
                    std.iter().map(|s| s + EPS).collect(),
                )
            }
            NormalizationMode::MinMax => {
                let (lo, hi) = (need(&stats.min, "min")?, need(&stats.max, "max")?);
                let span = lo
                    .iter()
                    .zip(&hi)
                    .map(|(l, h)| (h - l + EPS) / 2.0)
                    .collect();
                (lo, span)
            }
            NormalizationMode::Q01Q99 => {
                let (lo, hi) = (need(&stats.q01, "q01")?, need(&stats.q99, "q99")?);
                let span = lo
                    .iter()
                    .zip(&hi)
                    .map(|(l, h)| (h - l + EPS) / 2.0)
                    .collect();
                (lo, span)
            }
        };
        let range = match (&stats.min, &stats.max) {
            (Some(lo), Some(hi)) if lo.len() == dim && hi.len() == dim => {
                Some((lo.clone(), hi.clone()))
            }
            _ => None,
        };
        Ok(Normalizer {
            mode,
            offset,
            scale,
            range,
        })
    }

    fn shift(&self) -> f64 {
        if self.mode == NormalizationMode::MeanStd {
            0.0
        } else {
            1.0
        }
    }

    /// Normalizes raw values (f64 arithmetic, f32 result).
    pub fn normalize(&self, x: &[f32]) -> Vec<f32> {
        x.iter()
            .enumerate()
            .map(|(i, &v)| match (self.offset.get(i), self.scale.get(i)) {
                (Some(o), Some(s)) => ((v as f64 - o) / s - self.shift()) as f32,
                _ => v,
            })
            .collect()
    }

    /// Undoes [`Normalizer::normalize`].
    pub fn unnormalize(&self, x: &[f32]) -> Vec<f32> {
        x.iter()
            .enumerate()
            .map(|(i, &v)| match (self.offset.get(i), self.scale.get(i)) {
                (Some(o), Some(s)) => ((v as f64 + self.shift()) * s + o) as f32,
                _ => v,
            })
            .collect()
    }
}
