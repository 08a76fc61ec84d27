//! `internvla infer [EPISODE.mcap | DIR]`: replays recorded episodes through a policy
//! (ecosystem.md §3). Per episode it writes `STEM.internvla.mcap` (the input's channels plus
//! `/internvla/action`, `/internvla/chunk`, `/internvla/inputs/CAMERA`), `STEM.internvla.metrics.json`
//! and `STEM.internvla.png`, and prints the metrics. A directory holding `.mcap` files (and not a
//! rosbag2 directory) is a batch: episodes run in parallel, each exactly as it would alone.
//! Without arguments it runs the bundled demo.

use anyhow::{bail, Context, Result};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use internvla_model::policy::A15Options;
use internvla_model::Device;
use internvla_runtime::episode::{default_out, replay, ReplayOptions, ReplayReport};
use internvla_runtime::{Bundle, Embodiment, Policy, PolicyOptions};
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// The default run: the trained demo policy (`python -m internvla_training demo`) on its first
/// held-out demo episode (paths relative to the repository).
const DEMO_BUNDLE: &str = "examples/demo";
const DEMO_EPISODE: &str = "examples/demo/episodes/heldout_00000.mcap";
const DEMO_EMBODIMENT: &str = "examples/demo/embodiment.toml";

/// Arguments of `infer`.
#[derive(clap::Args)]
pub struct Args {
    /// An episode (.mcap file or rosbag2 directory) or a directory of episodes; default: the demo.
    pub episode: Option<PathBuf>,
    /// Policy bundle; default: the demo bundle.
    #[arg(long)]
    pub bundle: Option<PathBuf>,
    /// VLM assets; default: BUNDLE/vlm.
    #[arg(long)]
    pub vlm: Option<PathBuf>,
    /// Embodiment TOML with the [mcap] map; default: the bundle's (the demo's for the demo).
    #[arg(long)]
    pub embodiment: Option<PathBuf>,
    /// The output MCAP (one episode) or output directory (a batch); default: STEM.internvla.mcap
    /// in the current directory.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// A chunk every N observations; default: the policy's executed horizon (n_action_steps).
    #[arg(long)]
    pub every: Option<usize>,
    /// Seed of the first chunk; chunk k uses S + k.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// cpu, or wgpu[:N].
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Write each aligned observation here (JSON + lossless PNG per camera), for checking a map.
    #[arg(long)]
    pub dump_observations: Option<PathBuf>,
    /// Print a commented starting [mcap] map for this episode and exit.
    #[arg(long, value_name = "EPISODE")]
    pub suggest_map: Option<PathBuf>,
}

/// A path of the repository: as given when it exists from here, else under the checkout the
/// binary was built from.
fn repo_path(rel: &str) -> PathBuf {
    let here = PathBuf::from(rel);
    if here.exists() {
        return here;
    }
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(rel)
}

/// The episodes of `path`: itself, or the `.mcap` files and rosbag2 directories in it.
fn episodes(path: &Path) -> Result<Vec<PathBuf>> {
    if !path.is_dir() || path.join("metadata.yaml").is_file() {
        return Ok(vec![path.to_path_buf()]);
    }
    let mut found: Vec<PathBuf> = std::fs::read_dir(path)
        .with_context(|| format!("reading {}", path.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            let name = p
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            // Our own outputs in the same directory are not episodes.
            let ours = name.contains(".internvla.");
            !ours
                && ((p.is_file() && p.extension().is_some_and(|x| x == "mcap"))
                    || (p.is_dir() && p.join("metadata.yaml").is_file()))
        })
        .collect();
    found.sort();
    if found.is_empty() {
        bail!(
            "{}: no .mcap files or rosbag2 directories in this directory",
            path.display()
        );
    }
    Ok(found)
}

/// Runs the command.
pub fn run(args: Args) -> Result<()> {
    if let Some(ep) = &args.suggest_map {
        print!("{}", internvla_runtime::episode::suggest::suggest_map(ep)?);
        return Ok(());
    }
    let demo = args.episode.is_none();
    let episode = args
        .episode
        .clone()
        .unwrap_or_else(|| repo_path(DEMO_EPISODE));
    let bundle_dir = match (&args.bundle, demo) {
        (Some(b), _) => b.clone(),
        (None, true) => repo_path(DEMO_BUNDLE),
        (None, false) => bail!("--bundle is needed for an episode of your own"),
    };
    let embodiment_path = match (&args.embodiment, demo) {
        (Some(e), _) => Some(e.clone()),
        (None, true) if args.bundle.is_none() => Some(repo_path(DEMO_EMBODIMENT)),
        _ => None,
    };
    let embodiment = embodiment_path
        .as_deref()
        .map(Embodiment::from_path)
        .transpose()?;
    let bundle = Bundle::open(&bundle_dir, args.vlm.as_deref())?;
    let options = PolicyOptions {
        model: A15Options {
            device: Device::parse(&args.device)?,
            ..Default::default()
        },
        embodiment,
        ..Default::default()
    };
    let policy = Policy::load(&bundle, options)?;
    let list = episodes(&episode)?;
    let batch = list.len() > 1 || (episode.is_dir() && !episode.join("metadata.yaml").is_file());
    let out_for = |ep: &Path| -> PathBuf {
        match (&args.out, batch) {
            (Some(dir), true) => dir.join(default_out(ep)),
            (Some(file), false) => file.clone(),
            (None, _) => default_out(ep),
        }
    };
    if batch {
        if let Some(dir) = &args.out {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
    }
    let bars = MultiProgress::new();
    let style =
        ProgressStyle::with_template("{prefix:>24} [{bar:30}] {pos}/{len} chunks {elapsed}")
            .map(|s| s.progress_chars("=> "))
            .unwrap_or_else(|_| ProgressStyle::default_bar());
    let run_one = |ep: &PathBuf| -> Result<ReplayReport> {
        let bar = bars.add(ProgressBar::new(0).with_style(style.clone()));
        bar.set_prefix(
            ep.file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
        );
        let options = ReplayOptions {
            every: args.every,
            seed: args.seed,
            out: Some(out_for(ep)),
            dump_observations: args.dump_observations.as_ref().map(|d| {
                if batch {
                    d.join(ep.file_stem().unwrap_or_default())
                } else {
                    d.clone()
                }
            }),
        };
        let report = replay(&policy, ep, &options, &mut |done, total| {
            bar.set_length(total as u64);
            bar.set_position(done as u64);
        });
        bar.finish_and_clear();
        Ok(report?)
    };
    // Episodes in parallel when there are several; each runs exactly as it would alone.
    let results: Vec<(PathBuf, Result<ReplayReport>)> = if list.len() > 1 {
        list.par_iter()
            .map(|ep| (ep.clone(), run_one(ep)))
            .collect()
    } else {
        list.iter().map(|ep| (ep.clone(), run_one(ep))).collect()
    };
    let mut failed = Vec::new();
    let mut reports = Vec::new();
    for (ep, result) in results {
        match result {
            Ok(r) => {
                print!("{}", r.metrics.table());
                println!(
                    "  wrote {}, {}, {}",
                    r.out.display(),
                    r.metrics_path.display(),
                    r.plot_path.display()
                );
                reports.push(r);
            }
            Err(e) => {
                eprintln!("error: {}: {e:#}", ep.display());
                failed.push(ep);
            }
        }
    }
    if batch {
        let aggregate = aggregate(&reports);
        println!(
            "{} episodes, {} failed; aggregate mse {} over {} chunks",
            list.len(),
            failed.len(),
            aggregate["mse"],
            aggregate["chunks"]
        );
        let dir = args.out.clone().unwrap_or_else(|| PathBuf::from("."));
        let path = dir.join("batch.internvla.metrics.json");
        crate::io::write_atomic(
            &path,
            (serde_json::to_string_pretty(&aggregate)? + "\n").as_bytes(),
        )?;
        println!("  wrote {}", path.display());
    }
    if !failed.is_empty() {
        bail!("{} of {} episodes failed", failed.len(), list.len());
    }
    Ok(())
}

/// Per-episode metrics and their aggregate weighted by the executed (observation) count.
fn aggregate(reports: &[ReplayReport]) -> serde_json::Value {
    let weight = |r: &ReplayReport| r.metrics.observations as f64;
    let total: f64 = reports.iter().map(weight).sum();
    let mean = |f: &dyn Fn(&ReplayReport) -> Option<f64>| -> Option<f64> {
        let with: Vec<(f64, f64)> = reports
            .iter()
            .filter_map(|r| f(r).map(|v| (v, weight(r))))
            .collect();
        let w: f64 = with.iter().map(|(_, w)| w).sum();
        (w > 0.0).then(|| with.iter().map(|(v, w)| v * w).sum::<f64>() / w)
    };
    serde_json::json!({
        "episodes": reports.iter().map(|r| serde_json::json!({"episode": r.metrics.episode, "out": r.out, "metrics": r.metrics})).collect::<Vec<_>>(),
        "observations": total,
        "chunks": reports.iter().map(|r| r.metrics.chunks).sum::<usize>(),
        "mse": mean(&|r| r.metrics.mse),
        "mae": mean(&|r| r.metrics.mae),
        "mse_mean_predictor": mean(&|r| r.metrics.mse_mean_predictor),
        "first_action_mse": mean(&|r| r.metrics.first_action_mse),
    })
}
