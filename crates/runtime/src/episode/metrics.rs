//! Predicted against recorded actions (ecosystem.md §3): errors overall, per joint and per
//! horizon index, the first action, the seam between chunks, gripper agreement, latency.

use std::collections::BTreeMap;

/// Error of one joint.
#[derive(Clone, Debug, serde::Serialize)]
pub struct JointError {
    /// The joint (the action map's name, or `a{i}`).
    pub name: String,
    /// Mean squared error.
    pub mse: f64,
    /// Mean absolute error.
    pub mae: f64,
}

/// The step between the last executed action of a chunk and the first of the next (max over
/// joints of the absolute difference), over all seams.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct SeamJump {
    /// Mean over seams.
    pub mean: f64,
    /// Largest.
    pub max: f64,
}

/// Latency of the policy call (ms) after the first (warm-up) chunk.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Latency {
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
}

/// The metrics of one replayed episode (`STEM.internvla.metrics.json`).
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Metrics {
    /// The episode.
    pub episode: String,
    /// Mean squared error of executed actions against recorded ones (None without recorded actions).
    pub mse: Option<f64>,
    /// Mean absolute error.
    pub mae: Option<f64>,
    /// MSE of always predicting the episode's mean recorded action.
    pub mse_mean_predictor: Option<f64>,
    /// Per joint.
    pub per_joint: Vec<JointError>,
    /// MSE of the whole chunk by horizon index (where a recorded action exists).
    pub per_horizon_mse: Vec<Option<f64>>,
    /// MSE of each chunk's first action.
    pub first_action_mse: Option<f64>,
    /// Chunk-seam jumps.
    pub seam_jump: SeamJump,
    /// Fraction of executed steps whose gripper state (> 0.5) agrees with the recording.
    pub gripper_agreement: Option<f64>,
    /// Policy latency.
    pub latency_ms: Latency,
    /// Non-finite predicted values.
    pub nan_count: usize,
    /// Predicted values clipped by the stats or gripper range.
    pub clip_count: usize,
    /// Grid times skipped, by reason.
    pub skipped: BTreeMap<String, usize>,
    /// Aligned observations.
    pub observations: usize,
    /// Chunks run.
    pub chunks: usize,
}

/// One chunk as the replay ran it.
pub struct ChunkRun<'a> {
    /// Index of the observation it was computed from.
    pub observation: usize,
    /// Raw actions [horizon][D].
    pub actions: &'a [Vec<f32>],
    /// Wall time of the call (ms).
    pub total_ms: f64,
    /// Values clipped.
    pub clipped: usize,
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// Computes the metrics: `recorded[k]` is the recorded action at observation k, `executed` the
/// number of actions of each chunk that run before the next chunk.
pub fn compute(
    chunks: &[ChunkRun<'_>],
    recorded: &[Option<Vec<f64>>],
    executed: usize,
    joint_names: &[String],
    grippers: &[usize],
) -> Metrics {
    let dim = chunks
        .first()
        .and_then(|c| c.actions.first())
        .map_or(0, Vec::len);
    let name = |i: usize| {
        joint_names
            .get(i)
            .cloned()
            .unwrap_or_else(|| format!("a{i}"))
    };
    let mut m = Metrics {
        chunks: chunks.len(),
        nan_count: chunks
            .iter()
            .flat_map(|c| c.actions.iter().flatten())
            .filter(|v| !v.is_finite())
            .count(),
        clip_count: chunks.iter().map(|c| c.clipped).sum(),
        ..Default::default()
    };
    // Executed (predicted, recorded) pairs.
    let mut pairs: Vec<(&[f32], &[f64])> = Vec::new();
    let horizon = chunks.first().map_or(0, |c| c.actions.len());
    let mut per_horizon: Vec<(f64, usize)> = vec![(0.0, 0); horizon];
    let mut first: (f64, usize) = (0.0, 0);
    for c in chunks {
        for (j, a) in c.actions.iter().enumerate() {
            let Some(Some(rec)) = recorded.get(c.observation + j) else {
                continue;
            };
            if rec.len() != a.len() {
                continue;
            }
            let se: f64 = a
                .iter()
                .zip(rec)
                .map(|(p, r)| (f64::from(*p) - r).powi(2))
                .sum::<f64>()
                / dim.max(1) as f64;
            per_horizon[j].0 += se;
            per_horizon[j].1 += 1;
            if j == 0 {
                first.0 += se;
                first.1 += 1;
            }
            if j < executed {
                pairs.push((a, rec));
            }
        }
    }
    m.per_horizon_mse = per_horizon
        .iter()
        .map(|&(s, n)| (n > 0).then(|| s / n as f64))
        .collect();
    m.first_action_mse = (first.1 > 0).then(|| first.0 / first.1 as f64);
    if !pairs.is_empty() {
        let n = pairs.len() as f64;
        let mut mean = vec![0.0; dim];
        for (_, r) in &pairs {
            for (m, v) in mean.iter_mut().zip(r.iter()) {
                *m += v / n;
            }
        }
        let mut sq = vec![0.0; dim];
        let mut ab = vec![0.0; dim];
        let mut mean_sq = 0.0;
        for (p, r) in &pairs {
            for i in 0..dim {
                let e = f64::from(p[i]) - r[i];
                sq[i] += e * e / n;
                ab[i] += e.abs() / n;
                mean_sq += (r[i] - mean[i]).powi(2) / (n * dim as f64);
            }
        }
        m.mse = Some(sq.iter().sum::<f64>() / dim as f64);
        m.mae = Some(ab.iter().sum::<f64>() / dim as f64);
        m.mse_mean_predictor = Some(mean_sq);
        m.per_joint = (0..dim)
            .map(|i| JointError {
                name: name(i),
                mse: sq[i],
                mae: ab[i],
            })
            .collect();
        if !grippers.is_empty() {
            let mut agree = 0usize;
            let mut total = 0usize;
            for (p, r) in &pairs {
                for &g in grippers.iter().filter(|&&g| g < dim) {
                    agree += usize::from((p[g] > 0.5) == (r[g] > 0.5));
                    total += 1;
                }
            }
            m.gripper_agreement = (total > 0).then(|| agree as f64 / total as f64);
        }
    }
    let jumps: Vec<f64> = chunks
        .windows(2)
        .filter_map(|w| {
            let last = w[0].actions.get(executed.checked_sub(1)?)?;
            let next = w[1].actions.first()?;
            Some(
                last.iter()
                    .zip(next)
                    .map(|(a, b)| f64::from((a - b).abs()))
                    .fold(0.0, f64::max),
            )
        })
        .collect();
    if !jumps.is_empty() {
        m.seam_jump = SeamJump {
            mean: jumps.iter().sum::<f64>() / jumps.len() as f64,
            max: jumps.iter().copied().fold(0.0, f64::max),
        };
    }
    let mut latencies: Vec<f64> = chunks.iter().skip(1).map(|c| c.total_ms).collect();
    if latencies.is_empty() {
        latencies = chunks.iter().map(|c| c.total_ms).collect();
    }
    latencies.sort_by(f64::total_cmp);
    m.latency_ms = Latency {
        p50: percentile(&latencies, 0.5),
        p99: percentile(&latencies, 0.99),
    };
    m
}

impl Metrics {
    /// The table printed on stdout.
    pub fn table(&self) -> String {
        let f = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.6}"));
        let mut s = format!(
            "episode {}\n  observations {}  chunks {}  skipped {}\n  mse {}  mae {}  mse(mean predictor) {}  first-action mse {}\n  seam jump mean {:.4} max {:.4}  gripper agreement {}  latency p50 {:.1} ms p99 {:.1} ms  nan {}  clipped {}\n",
            self.episode,
            self.observations,
            self.chunks,
            self.skipped.values().sum::<usize>(),
            f(self.mse),
            f(self.mae),
            f(self.mse_mean_predictor),
            f(self.first_action_mse),
            self.seam_jump.mean,
            self.seam_jump.max,
            self.gripper_agreement.map_or("-".to_string(), |g| format!("{:.1}%", 100.0 * g)),
            self.latency_ms.p50,
            self.latency_ms.p99,
            self.nan_count,
            self.clip_count
        );
        if !self.per_joint.is_empty() {
            s.push_str("  joint            mse         mae\n");
            for j in &self.per_joint {
                s.push_str(&format!(
                    "  {:<12} {:>10.6} {:>11.6}\n",
                    j.name, j.mse, j.mae
                ));
            }
        }
        for (reason, n) in &self.skipped {
            s.push_str(&format!("  skipped {n}: {reason}\n"));
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_computed_errors_seams_grippers_and_latency() {
        // Two chunks of horizon 3, 2 executed each, over 4 observations; joint 1 is a gripper.
        let a = vec![vec![1.0f32, 1.0], vec![2.0, 0.0], vec![9.0, 9.0]];
        let b = vec![vec![2.5f32, 0.0], vec![4.0, 1.0], vec![5.0, 1.0]];
        let chunks = [
            ChunkRun {
                observation: 0,
                actions: &a,
                total_ms: 100.0,
                clipped: 1,
            },
            ChunkRun {
                observation: 2,
                actions: &b,
                total_ms: 20.0,
                clipped: 2,
            },
        ];
        let recorded = vec![
            Some(vec![1.0, 1.0]),
            Some(vec![1.0, 1.0]),
            Some(vec![3.0, 0.0]),
            None,
        ];
        let m = compute(&chunks, &recorded, 2, &["x".into(), "grip".into()], &[1]);
        // Executed pairs: (1,1)-(1,1), (2,0)-(1,1), (2.5,0)-(3,0); obs 3 has no recording.
        // Squared errors: x [0, 1, 0.25], grip [0, 1, 0] → per joint mean over 3 pairs.
        assert!((m.per_joint[0].mse - 1.25 / 3.0).abs() < 1e-12);
        assert!((m.per_joint[1].mse - 1.0 / 3.0).abs() < 1e-12);
        assert!((m.mse.unwrap() - (1.25 / 3.0 + 1.0 / 3.0) / 2.0).abs() < 1e-12);
        assert!((m.mae.unwrap() - ((1.5 / 3.0) + (1.0 / 3.0)) / 2.0).abs() < 1e-12);
        // Mean recorded action (5/3, 2/3): the mean predictor's squared error.
        let mean_sq = ((1.0f64 - 5.0 / 3.0).powi(2) * 2.0
            + (3.0f64 - 5.0 / 3.0).powi(2)
            + (1.0f64 - 2.0 / 3.0).powi(2) * 2.0
            + (2.0f64 / 3.0).powi(2))
            / 6.0;
        assert!((m.mse_mean_predictor.unwrap() - mean_sq).abs() < 1e-12);
        // First actions: (1,1) vs (1,1) → 0; (2.5,0) vs (3,0) → 0.125.
        assert!((m.first_action_mse.unwrap() - 0.0625).abs() < 1e-12);
        // Horizon index 2 of chunk 0 meets obs 2: (9,9) vs (3,0) → (36 + 81) / 2.
        assert!((m.per_horizon_mse[2].unwrap() - 58.5).abs() < 1e-12);
        // Seam: last executed of chunk 0 (2,0) → first of chunk 1 (2.5,0): max |Δ| 0.5.
        assert!((m.seam_jump.max - 0.5).abs() < 1e-6 && (m.seam_jump.mean - 0.5).abs() < 1e-6);
        // Gripper > 0.5 agrees on pairs 1 and 3, not 2.
        assert!((m.gripper_agreement.unwrap() - 2.0 / 3.0).abs() < 1e-12);
        // Latency after the warm-up chunk only; clip counts add up.
        assert_eq!(
            (m.latency_ms.p50, m.clip_count, m.nan_count, m.chunks),
            (20.0, 3, 0, 2)
        );
    }

    #[test]
    fn without_recorded_actions_there_are_no_errors() {
        let a = vec![vec![f32::NAN, 1.0]];
        let chunks = [ChunkRun {
            observation: 0,
            actions: &a,
            total_ms: 5.0,
            clipped: 0,
        }];
        let m = compute(&chunks, &[None], 1, &[], &[]);
        assert_eq!(
            (m.mse, m.mae, m.first_action_mse, m.nan_count),
            (None, None, None, 1)
        );
        assert_eq!(m.per_joint.len(), 0);
        assert!(m.table().contains("mse -"));
    }
}
