//! One episode through a policy: read → align on the grid → a chunk every `every` observations
//! (seed S + k for the k-th chunk) → output MCAP, metrics JSON and plot, each written to a
//! temporary file and renamed at the end, so a failed run leaves nothing behind.

use super::align::{align, AlignedObservation};
use super::episode_err;
use super::map::McapMap;
use super::metrics::{compute, ChunkRun, Metrics};
use super::output::{write, Additions};
use super::plot::plot;
use super::read::EpisodeFiles;
use crate::error::{Result, RuntimeError};
use crate::observation::{Noise, Observation};
use crate::policy::Policy;
use internvla_model::policy::A15Policy;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// How an episode is replayed.
#[derive(Clone, Debug, Default)]
pub struct ReplayOptions {
    /// A chunk every this many observations (default: the policy's executed horizon).
    pub every: Option<usize>,
    /// Seed of chunk 0; chunk k uses seed + k.
    pub seed: u64,
    /// The output MCAP (default: `STEM.internvla.mcap` in the current directory).
    pub out: Option<PathBuf>,
    /// Also write each aligned observation here (JSON + lossless PNG per camera).
    pub dump_observations: Option<PathBuf>,
}

/// Where the outputs went, and the metrics.
#[derive(Clone, Debug)]
pub struct ReplayReport {
    /// The output MCAP.
    pub out: PathBuf,
    /// The metrics JSON.
    pub metrics_path: PathBuf,
    /// The plot.
    pub plot_path: PathBuf,
    /// The metrics.
    pub metrics: Metrics,
}

/// `STEM.internvla.mcap` in the current directory for `episode` (a file or a directory).
pub fn default_out(episode: &Path) -> PathBuf {
    let stem = episode
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "episode".into());
    PathBuf::from(format!("{stem}.internvla.mcap"))
}

/// `OUT` without `.mcap` + `suffix`.
fn sibling(out: &Path, suffix: &str) -> PathBuf {
    let name = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let base = name.strip_suffix(".mcap").unwrap_or(&name);
    out.with_file_name(format!("{base}{suffix}"))
}

/// A file written through `NAME.tmp-PID` and renamed into place on `commit`; removed if
/// dropped uncommitted.
struct Staged {
    tmp: PathBuf,
    dest: PathBuf,
    committed: bool,
}

impl Staged {
    fn new(dest: &Path) -> Staged {
        let name = dest
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        Staged {
            tmp: dest.with_file_name(format!(".{name}.tmp-{}", std::process::id())),
            dest: dest.to_path_buf(),
            committed: false,
        }
    }
    fn commit(mut self) -> Result<()> {
        std::fs::rename(&self.tmp, &self.dest).map_err(|e| RuntimeError::io(&self.dest, e))?;
        self.committed = true;
        Ok(())
    }
}

impl Drop for Staged {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

fn same_file(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(x), Ok(y)) => x == y || y.starts_with(&x),
        _ => false,
    }
}

/// The embodiment's `[mcap]` map, or how to get one.
pub fn map_of(policy: &Policy, episode: &Path) -> Result<McapMap> {
    let emb = policy.embodiment();
    let map = emb.mcap.clone().ok_or_else(|| {
        episode_err(
            episode,
            format!(
                "the embodiment {} has no [mcap] section mapping topics to cameras and state; \
                 `internvla infer --suggest-map {}` prints a starting one",
                emb.name,
                episode.display()
            ),
        )
    })?;
    Ok(map)
}

/// Replays one episode. `progress(done, total)` is called after each chunk.
pub fn replay(
    policy: &Policy,
    episode: &Path,
    options: &ReplayOptions,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<ReplayReport> {
    let files = EpisodeFiles::open(episode)?;
    let map = map_of(policy, episode)?;
    let out = options.out.clone().unwrap_or_else(|| default_out(episode));
    let metrics_path = sibling(&out, ".metrics.json");
    let plot_path = sibling(&out, ".png");
    for target in [&out, &metrics_path, &plot_path] {
        if same_file(episode, target) {
            return Err(episode_err(
                episode,
                format!("the output {} would overwrite the input", target.display()),
            ));
        }
    }
    // 1. Read and align.
    let streams = files.streams(&map)?;
    let alignment = align(&streams, &map)?;
    let obs = &alignment.observations;
    if let Some(dir) = &options.dump_observations {
        dump(dir, obs)?;
    }
    // 2. A chunk every `every` observations.
    let every = options
        .every
        .unwrap_or_else(|| policy.executed_horizon())
        .max(1);
    let starts: Vec<usize> = (0..obs.len()).step_by(every).collect();
    let mut chunk_actions: Vec<Vec<Vec<f32>>> = Vec::with_capacity(starts.len());
    let mut runs_meta = Vec::with_capacity(starts.len());
    let mut additions = Additions {
        actions: Vec::new(),
        joint_names: &[],
        chunks: Vec::new(),
        inputs: Vec::new(),
        metadata: BTreeMap::new(),
    };
    for (c, &k) in starts.iter().enumerate() {
        let o = &obs[k];
        let observation = Observation {
            views: o.frames.clone(),
            state: o.state.clone(),
            task: o.instruction.clone(),
            control_mode: None,
            stamp_ns: Some(o.stamp_ns),
        };
        let seed = options.seed + c as u64;
        let chunk = policy
            .infer_with(&observation, &Noise::Seed(seed))
            .map_err(|e| {
                episode_err(
                    episode,
                    format!("observation {k} (t = {} ns): {e}", o.stamp_ns),
                )
            })?;
        let rows = chunk.rows();
        let json = serde_json::json!({
            "observation_stamp_ns": o.stamp_ns,
            "seed": seed,
            "actions": rows,
            "timings_ms": chunk.header.timings_ms,
        });
        additions.chunks.push((o.stamp_ns, json.to_string()));
        for (camera, frame) in &o.frames {
            additions
                .inputs
                .push((camera.clone(), o.stamp_ns, A15Policy::padded_view(frame)?));
        }
        for (j, row) in rows.iter().take(every).enumerate() {
            if let Some(at) = obs.get(k + j) {
                additions.actions.push((at.stamp_ns, row.clone()));
            }
        }
        runs_meta.push((
            k,
            chunk.header.timings_ms.get("total").copied().unwrap_or(0.0),
            chunk.header.clipped,
        ));
        chunk_actions.push(rows);
        progress(c + 1, starts.len());
    }
    // 3. Metrics.
    let recorded: Vec<Option<Vec<f64>>> = obs.iter().map(|o| o.action.clone()).collect();
    let joint_names: Vec<String> = match map.action.as_ref().and_then(|a| a.names.clone()) {
        Some(names) => names,
        None => (0..policy.action_dim()).map(|i| format!("a{i}")).collect(),
    };
    let runs: Vec<ChunkRun<'_>> = runs_meta
        .iter()
        .zip(&chunk_actions)
        .map(|(&(observation, total_ms, clipped), actions)| ChunkRun {
            observation,
            actions,
            total_ms,
            clipped,
        })
        .collect();
    let mut metrics = compute(
        &runs,
        &recorded,
        every,
        &joint_names,
        &policy.embodiment().action.gripper,
    );
    metrics.episode = episode.display().to_string();
    metrics.observations = obs.len();
    metrics.skipped = alignment.skipped.clone();
    // 4. Outputs, each staged and renamed at the end.
    additions.joint_names = &joint_names;
    additions.metadata = BTreeMap::from([
        ("bundle_hash".to_string(), policy.bundle_hash().to_string()),
        ("embodiment".to_string(), policy.embodiment().name.clone()),
        (
            "runtime_version".to_string(),
            env!("CARGO_PKG_VERSION").to_string(),
        ),
        ("episode".to_string(), episode.display().to_string()),
        ("every".to_string(), every.to_string()),
        ("seed".to_string(), options.seed.to_string()),
    ]);
    let staged_out = Staged::new(&out);
    write(&files, &additions, &staged_out.tmp)?;
    let staged_metrics = Staged::new(&metrics_path);
    let json =
        serde_json::to_string_pretty(&metrics).map_err(|e| episode_err(episode, e.to_string()))?;
    std::fs::write(&staged_metrics.tmp, json + "\n")
        .map_err(|e| RuntimeError::io(&metrics_path, e))?;
    let staged_plot = Staged::new(&plot_path);
    let recorded_f32: Vec<Option<Vec<f32>>> = recorded
        .iter()
        .map(|r| r.as_ref().map(|v| v.iter().map(|&x| x as f32).collect()))
        .collect();
    plot(
        &staged_plot.tmp,
        &additions.actions,
        obs,
        &recorded_f32,
        &starts,
        &joint_names,
    )?;
    staged_out.commit()?;
    staged_metrics.commit()?;
    staged_plot.commit()?;
    Ok(ReplayReport {
        out,
        metrics_path,
        plot_path,
        metrics,
    })
}

/// `DIR/obs_{k:04}.json` and `DIR/obs_{k:04}_{camera}.png` for each aligned observation.
fn dump(dir: &Path, obs: &[AlignedObservation]) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| RuntimeError::io(dir, e))?;
    for o in obs {
        let json = serde_json::json!({
            "stamp_ns": o.stamp_ns,
            "state": o.state,
            "action": o.action,
            "instruction": o.instruction,
            "cameras": o.frames.iter().map(|(c, _)| c).collect::<Vec<_>>(),
        });
        let path = dir.join(format!("obs_{:04}.json", o.index));
        std::fs::write(&path, json.to_string() + "\n").map_err(|e| RuntimeError::io(&path, e))?;
        for (camera, frame) in &o.frames {
            let path = dir.join(format!("obs_{:04}_{camera}.png", o.index));
            image::save_buffer(
                &path,
                frame.data(),
                frame.width() as u32,
                frame.height() as u32,
                image::ExtendedColorType::Rgb8,
            )
            .map_err(|e| episode_err(&path, format!("writing the PNG: {e}")))?;
        }
    }
    Ok(())
}
