//! `internvla embodiment init --bundle DIR [--robot KEY]`: a commented starting
//! `embodiment.toml` for a bundle that carries none (official bundles do not), built from its
//! `stats.json` and printed to stdout. Only the cameras must be filled in; the rest is a guess
//! from the feature names, explained line by line.

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use internvla_runtime::{Embodiment, Stats};
use std::path::PathBuf;

/// `internvla embodiment ...`
#[derive(Args)]
pub struct EmbodimentArgs {
    #[command(subcommand)]
    command: EmbodimentCommand,
}

#[derive(Subcommand)]
enum EmbodimentCommand {
    /// Print a starting embodiment.toml built from the bundle's stats.json.
    Init {
        /// Policy bundle (only its stats.json is read).
        #[arg(long)]
        bundle: PathBuf,
        /// The stats.json robot key; needed when the file has several robots.
        #[arg(long)]
        robot: Option<String>,
    },
}

/// Runs the subcommand.
pub fn run(args: EmbodimentArgs) -> Result<()> {
    match args.command {
        EmbodimentCommand::Init { bundle, robot } => init(&bundle, robot.as_deref()),
    }
}

fn init(bundle: &std::path::Path, robot: Option<&str>) -> Result<()> {
    if !bundle.is_dir() {
        bail!("bundle {}: not a directory", bundle.display());
    }
    let path = bundle.join("stats.json");
    if !path.is_file() {
        bail!(
            "bundle {}: no stats.json (normalization statistics per robot)",
            bundle.display()
        );
    }
    let stats = Stats::from_path(&path)?;
    let robots = stats.robots();
    if robot.is_none() && robots.len() > 1 {
        // Refused rather than guessed: another robot's statistics would normalize silently.
        bail!(
            "{}: {} robots ({}); pick one with --robot KEY",
            path.display(),
            robots.len(),
            robots.join(", ")
        );
    }
    let text = Embodiment::starting_toml(&stats, robot)
        .with_context(|| format!("bundle {}", bundle.display()))?;
    print!("{text}");
    Ok(())
}
