//! Observations on the control grid: t_k = start + k/rate_hz from the latest first sample to the
//! earliest last sample of the mapped sources; each source contributes its nearest sample, and a
//! grid time whose sources are further than `max_skew_ms` from it is skipped and counted.

use super::episode_err;
use super::map::McapMap;
use super::read::{EpisodeStreams, Sample};
use crate::error::Result;
use internvla_model::policy::RgbImage;
use std::collections::BTreeMap;

/// One observation on the grid.
#[derive(Clone, Debug)]
pub struct AlignedObservation {
    /// Grid index.
    pub index: usize,
    /// Grid time (ns).
    pub stamp_ns: u64,
    /// Camera frames by embodiment camera name.
    pub frames: Vec<(String, RgbImage)>,
    /// The raw state.
    pub state: Vec<f32>,
    /// The recorded action at this time, when mapped and within the skew limit.
    pub action: Option<Vec<f64>>,
    /// The task instruction.
    pub instruction: String,
}

/// The aligned episode and what was skipped, by reason.
#[derive(Clone, Debug, Default)]
pub struct Alignment {
    /// Observations in time order.
    pub observations: Vec<AlignedObservation>,
    /// Grid times skipped, by reason.
    pub skipped: BTreeMap<String, usize>,
}

fn nearest(samples: &[Sample], t: u64) -> Option<(&Sample, u64)> {
    let i = samples.partition_point(|s| s.stamp_ns < t);
    let candidates = [i.checked_sub(1), (i < samples.len()).then_some(i)];
    candidates
        .into_iter()
        .flatten()
        .map(|j| (&samples[j], samples[j].stamp_ns.abs_diff(t)))
        .min_by_key(|(_, d)| *d)
}

/// Aligns the streams on the map's grid, decoding only the samples it uses.
pub fn align(streams: &EpisodeStreams, map: &McapMap) -> Result<Alignment> {
    let err = |msg: String| episode_err(&streams.path, msg);
    let mut sources: Vec<(String, &[Sample])> = streams
        .cameras
        .iter()
        .map(|(cam, (_, s))| (format!("camera {cam}"), s.as_slice()))
        .collect();
    sources.push(("state".into(), streams.state.1.as_slice()));
    let mut span = (0u64, u64::MAX);
    for (what, samples) in &sources {
        let (Some(first), Some(last)) = (samples.first(), samples.last()) else {
            return Err(err(format!("{what} has no messages")));
        };
        span = (span.0.max(first.stamp_ns), span.1.min(last.stamp_ns));
    }
    if span.0 > span.1 {
        return Err(err(
            "the cameras and the state do not overlap in time: no observation can be aligned"
                .into(),
        ));
    }
    let period = 1e9 / map.rate_hz;
    let max_skew = (map.max_skew_ms * 1e6) as u64;
    let instruction_at = |t: u64| -> Option<String> {
        if let Some(text) = &map.instruction.text {
            return Some(text.clone());
        }
        if let Some(key) = &map.instruction.metadata {
            return streams.metadata.values().find_map(|m| m.get(key).cloned());
        }
        let i = streams.instructions.partition_point(|(time, _)| *time <= t);
        streams
            .instructions
            .get(i.saturating_sub(1))
            .map(|(_, text)| text.clone())
    };
    if let Some(key) = &map.instruction.metadata {
        if instruction_at(span.0).is_none() {
            let names: Vec<&String> = streams.metadata.keys().collect();
            return Err(err(format!(
                "instruction: no metadata record has the key \"{key}\" (records: {names:?})"
            )));
        }
    }
    let mut out = Alignment::default();
    let steps = ((span.1 - span.0) as f64 / period).floor() as usize + 1;
    'grid: for k in 0..steps {
        let t = span.0 + (k as f64 * period).round() as u64;
        // Every source within the skew limit, or the grid time is skipped.
        for (what, samples) in &sources {
            match nearest(samples, t) {
                Some((_, d)) if d <= max_skew => {}
                _ => {
                    *out.skipped
                        .entry(format!("{what} further than max_skew_ms"))
                        .or_default() += 1;
                    continue 'grid;
                }
            }
        }
        let mut frames = Vec::with_capacity(streams.cameras.len());
        for (cam, (_, samples)) in &streams.cameras {
            if let Some((sample, _)) = nearest(samples, t) {
                frames.push((cam.clone(), streams.frame(cam, sample)?));
            }
        }
        let Some((state_sample, _)) = nearest(&streams.state.1, t) else {
            continue;
        };
        let state = streams.vector(&streams.state.0, &map.state, state_sample)?;
        if let Some(bad) = state.iter().position(|v| !v.is_finite()) {
            *out.skipped
                .entry(format!("state[{bad}] is NaN or infinite"))
                .or_default() += 1;
            continue;
        }
        let action = match (&streams.action, &map.action) {
            (Some((decoder, samples)), Some(src)) => match nearest(samples, t) {
                Some((sample, d)) if d <= max_skew => Some(streams.vector(decoder, src, sample)?),
                _ => None,
            },
            _ => None,
        };
        let Some(instruction) = instruction_at(t) else {
            *out.skipped.entry("no instruction yet".into()).or_default() += 1;
            continue;
        };
        out.observations.push(AlignedObservation {
            index: out.observations.len(),
            stamp_ns: t,
            frames,
            state: state.iter().map(|&v| v as f32).collect(),
            action,
            instruction,
        });
    }
    if out.observations.is_empty() {
        let reasons: Vec<String> = out
            .skipped
            .iter()
            .map(|(r, n)| format!("{n}× {r}"))
            .collect();
        return Err(err(format!(
            "no observation could be aligned on the {} Hz grid (skipped: {})",
            map.rate_hz,
            if reasons.is_empty() {
                "none".to_string()
            } else {
                reasons.join(", ")
            }
        )));
    }
    Ok(out)
}
