//! `internvla act`: one action chunk from a policy bundle, camera images and a robot state,
//! printed as JSON (`actions`, `actions_model`, `header`) and optionally written to a file.

use crate::io::{read_npy_f64, write_atomic};
use anyhow::{bail, Context, Result};
use internvla_model::policy::{
    A15Options, ControlMode, ForesightMode, RgbImage, SamplerOptions, TimeSchedule,
    WeightDTypePolicy,
};
use internvla_model::Device;
use internvla_runtime::{Bundle, Embodiment, Noise, Observation, Policy, PolicyOptions};
use std::path::PathBuf;

/// t rounding.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum ScheduleArg {
    /// f32 accumulation (the standard PyTorch path).
    Accumulated,
    /// f32 of the exact k·dt (the optimized backend).
    Exact,
}

/// Weight storage.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum PrecisionArg {
    /// f32 everywhere: the parity target.
    F32,
    /// bf16-stored matrices, f32 compute.
    Bf16,
    /// The fast mode: bf16 weights and bf16 Linear products (AMX-BF16 / AVX-512-BF16 where
    /// the CPU has them) with f32 accumulation; norms, softmax, delta-rule state, sampler f32.
    #[value(name = "bf16-fast")]
    Bf16Fast,
}

/// Foresight reuse.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum ForesightArg {
    /// Computed once per observation.
    Cached,
    /// Recomputed every step (the official form).
    Recompute,
}

/// Arguments of `act`.
#[derive(clap::Args)]
pub struct Args {
    /// Policy bundle (config.json, model.safetensors, stats.json[, embodiment.toml][, vlm/]).
    #[arg(long)]
    pub bundle: PathBuf,
    /// VLM assets (Qwen3.5 config.json, tokenizer.json, chat template, preprocessor_config.json);
    /// default: `BUNDLE/vlm`.
    #[arg(long)]
    pub vlm: Option<PathBuf>,
    /// Embodiment TOML; default: the bundle's embodiment.toml.
    #[arg(long)]
    pub embodiment: Option<PathBuf>,
    /// A camera frame: NAME=PATH (JPEG/PNG), NAME one of the embodiment's cameras. Repeatable.
    #[arg(long = "image", value_name = "NAME=PATH")]
    pub images: Vec<String>,
    /// Raw robot state, comma separated (negative values fine: --state=-0.1,0.2).
    #[arg(long, allow_hyphen_values = true)]
    pub state: String,
    /// The task instruction.
    #[arg(long)]
    pub task: String,
    /// Control mode override (joint, end_effector, vqa).
    #[arg(long, value_parser = parse_mode)]
    pub mode: Option<ControlMode>,
    /// Initial noise, float32/float64 .npy of shape [chunk, max_action_dim].
    #[arg(long, conflicts_with = "seed")]
    pub noise: Option<PathBuf>,
    /// Seed of the initial noise (same seed, same bytes). Default 0.
    #[arg(long)]
    pub seed: Option<u64>,
    /// t rounding.
    #[arg(long, value_enum, default_value = "accumulated")]
    pub schedule: ScheduleArg,
    /// Weight storage and compute precision.
    #[arg(long, value_enum, default_value = "f32")]
    pub precision: PrecisionArg,
    /// Foresight tokens once per observation or every step.
    #[arg(long, value_enum, default_value = "cached")]
    pub foresight: ForesightArg,
    /// cpu, or wgpu[:N].
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Control rate (Hz) for the header's dt.
    #[arg(long)]
    pub hz: Option<f64>,
    /// The robot's URDF for the safety gates (overrides the embodiment's safety.urdf).
    #[arg(long)]
    pub urdf: Option<PathBuf>,
    /// Also write the JSON here (atomically).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

fn parse_mode(s: &str) -> Result<ControlMode> {
    Ok(s.parse()?)
}

fn parse_state(s: &str) -> Result<Vec<f32>> {
    let v: Vec<f32> =
        crate::io::parse_comma_list(s, |t| format!("state value '{t}' is not a number"))?;
    if v.is_empty() {
        bail!("--state is empty");
    }
    Ok(v)
}

/// Loads the policy, runs one step, prints the chunk.
pub fn run(args: Args) -> Result<()> {
    let state = parse_state(&args.state)?;
    let mut views = Vec::new();
    for spec in &args.images {
        let (name, path) = spec
            .split_once('=')
            .with_context(|| format!("--image {spec}: expected NAME=PATH"))?;
        let img = RgbImage::open(path).with_context(|| format!("camera {name}"))?;
        views.push((name.to_string(), img));
    }
    let embodiment = args
        .embodiment
        .as_deref()
        .map(Embodiment::from_path)
        .transpose()?;
    let bundle = Bundle::open(&args.bundle, args.vlm.as_deref())?;
    let options = PolicyOptions {
        model: A15Options {
            device: Device::parse(&args.device)?,
            dtype: match args.precision {
                PrecisionArg::F32 => WeightDTypePolicy::F32,
                PrecisionArg::Bf16 => WeightDTypePolicy::KeepBf16Matrices,
                PrecisionArg::Bf16Fast => WeightDTypePolicy::Bf16Fast,
            },
            ..Default::default()
        },
        sampler: SamplerOptions {
            schedule: match args.schedule {
                ScheduleArg::Accumulated => TimeSchedule::Accumulated,
                ScheduleArg::Exact => TimeSchedule::Exact,
            },
            foresight: match args.foresight {
                ForesightArg::Cached => ForesightMode::Cached,
                ForesightArg::Recompute => ForesightMode::Recompute,
            },
        },
        embodiment,
        control_hz: args.hz,
        urdf: args.urdf.clone(),
    };
    let policy = Policy::load(&bundle, options)?;
    let noise = match &args.noise {
        Some(path) => {
            let (shape, values) = read_npy_f64(path)?;
            let want = [policy.horizon(), bundle.config.max_action_dim];
            if shape != want {
                bail!(
                    "{}: noise has shape {shape:?}, expected {want:?}",
                    path.display()
                );
            }
            Noise::Injected(values.into_iter().map(|v| v as f32).collect())
        }
        None => Noise::Seed(args.seed.unwrap_or(0)),
    };
    let obs = Observation {
        views,
        state,
        task: args.task.clone(),
        control_mode: args.mode,
        stamp_ns: None,
    };
    let chunk = policy.infer_with(&obs, &noise)?;
    let json = serde_json::json!({
        "actions": chunk.rows(),
        "actions_model": chunk.model_rows(),
        "header": chunk.header,
    });
    let text = serde_json::to_string(&json)? + "\n";
    if let Some(out) = &args.out {
        write_atomic(out, text.as_bytes())?;
    }
    print!("{text}");
    Ok(())
}
