//! `STEM.internvla.png`: per joint, the recorded action (black) and the executed predicted
//! action (blue) over time, chunk starts as grey vertical lines, one panel per joint stacked
//! top to bottom in the order of the action map's names. Drawn with plotters into an RGB buffer
//! (no font needed: the panels carry no text; the metrics JSON names the joints in this order).

use super::align::AlignedObservation;
use super::episode_err;
use crate::error::{Result, RuntimeError};
use plotters::prelude::*;
use std::path::Path;

const WIDTH: u32 = 1200;
const PANEL: u32 = 110;

fn plot_err(path: &Path, e: impl std::fmt::Display) -> RuntimeError {
    episode_err(path, format!("drawing the plot: {e}"))
}

/// Draws the plot to `path` (PNG).
pub fn plot(
    path: &Path,
    executed: &[(u64, Vec<f32>)],
    obs: &[AlignedObservation],
    recorded: &[Option<Vec<f32>>],
    chunk_starts: &[usize],
    joint_names: &[String],
) -> Result<()> {
    let joints = executed
        .first()
        .map_or(joint_names.len(), |(_, v)| v.len())
        .max(1);
    let height = PANEL * joints as u32;
    let mut buffer = vec![255u8; (WIDTH * height * 3) as usize];
    let t0 = obs.first().map_or(0, |o| o.stamp_ns);
    let secs = |t: u64| (t.saturating_sub(t0)) as f64 * 1e-9;
    let t_end = obs.last().map_or(1.0, |o| secs(o.stamp_ns)).max(1e-3);
    {
        let root = BitMapBackend::with_buffer(&mut buffer, (WIDTH, height)).into_drawing_area();
        let panels = root.split_evenly((joints, 1));
        for (j, panel) in panels.iter().enumerate() {
            let rec: Vec<(f64, f64)> = obs
                .iter()
                .zip(recorded)
                .filter_map(|(o, r)| {
                    r.as_ref()
                        .and_then(|r| r.get(j))
                        .map(|v| (secs(o.stamp_ns), f64::from(*v)))
                })
                .collect();
            let pred: Vec<(f64, f64)> = executed
                .iter()
                .filter_map(|(t, v)| v.get(j).map(|v| (secs(*t), f64::from(*v))))
                .filter(|(_, v)| v.is_finite())
                .collect();
            let (lo, hi) = rec
                .iter()
                .chain(&pred)
                .fold((f64::MAX, f64::MIN), |(lo, hi), (_, v)| {
                    (lo.min(*v), hi.max(*v))
                });
            let (lo, hi) = if lo > hi { (-1.0, 1.0) } else { (lo, hi) };
            let pad = ((hi - lo) * 0.1).max(1e-3);
            let mut chart = ChartBuilder::on(panel)
                .margin(6)
                .build_cartesian_2d(0.0..t_end, (lo - pad)..(hi + pad))
                .map_err(|e| plot_err(path, e))?;
            chart
                .plotting_area()
                .fill(&RGBColor(248, 248, 248))
                .map_err(|e| plot_err(path, e))?;
            for &k in chunk_starts {
                if let Some(o) = obs.get(k) {
                    let x = secs(o.stamp_ns);
                    chart
                        .draw_series(LineSeries::new(
                            [(x, lo - pad), (x, hi + pad)],
                            RGBColor(200, 200, 200),
                        ))
                        .map_err(|e| plot_err(path, e))?;
                }
            }
            chart
                .draw_series(LineSeries::new(rec, BLACK.stroke_width(2)))
                .map_err(|e| plot_err(path, e))?;
            chart
                .draw_series(LineSeries::new(pred, RGBColor(30, 90, 220).stroke_width(2)))
                .map_err(|e| plot_err(path, e))?;
        }
        root.present().map_err(|e| plot_err(path, e))?;
    }
    image::save_buffer_with_format(
        path,
        &buffer,
        WIDTH,
        height,
        image::ExtendedColorType::Rgb8,
        image::ImageFormat::Png,
    )
    .map_err(|e| plot_err(path, e))
}
