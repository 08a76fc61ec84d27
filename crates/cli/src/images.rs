//! Images on the command line: decoded from JPEG/PNG files and turned into patch rows by the Qwen
//! image processor of the checkpoint (its `preprocessor_config.json`), with the resize kernel the
//! user picks.

use anyhow::{bail, Context, Result};
use internvla_model::config::Qwen35VisionConfig;
use internvla_model::vision::{
    resize_with_pad, ImagePatches, Preprocessor, PreprocessorConfig, RgbImage,
};
use std::path::{Path, PathBuf};

/// Which transformers backend the bicubic resize reproduces.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum ResizeArg {
    /// The torchvision processor on float input (`pixels/255`, `do_rescale=False`):
    /// antialiased bicubic on floats, no clamp. What the official InternVLA chain runs.
    Float,
    /// The PIL processor on uint8 input: Pillow's 8-bit bicubic, bit-exact.
    Pil,
}

/// How `--image` files become patch rows.
pub struct ImageOptions<'a> {
    /// The files, in prompt order.
    pub paths: &'a [PathBuf],
    /// preprocessor_config.json; default: the one in the model directory.
    pub preprocessor: Option<&'a Path>,
    /// Resize kernel.
    pub resize: ResizeArg,
    /// Resize-with-pad to this square side first (224 for InternVLA-A1.5); float path only.
    pub pad_to: Option<usize>,
}

/// Reads the processor config and checks it agrees with the tower.
fn processor(
    model: &Path,
    explicit: Option<&Path>,
    vision: &Qwen35VisionConfig,
) -> Result<Preprocessor> {
    let path = explicit
        .map(Path::to_path_buf)
        .unwrap_or_else(|| model.join("preprocessor_config.json"));
    let cfg = if path.exists() {
        PreprocessorConfig::from_file(&path)?
    } else if explicit.is_some() {
        bail!("{}: no such preprocessor config", path.display());
    } else {
        eprintln!(
            "note: {} not found; using the Qwen3.5 processor defaults with the tower's patch sizes",
            path.display()
        );
        PreprocessorConfig {
            patch_size: vision.patch_size,
            temporal_patch_size: vision.temporal_patch_size,
            merge_size: vision.spatial_merge_size,
            ..PreprocessorConfig::qwen35()
        }
    };
    let fits = cfg.patch_size == vision.patch_size
        && cfg.temporal_patch_size == vision.temporal_patch_size
        && cfg.merge_size == vision.spatial_merge_size;
    if !fits {
        bail!(
            "{}: patch {} / temporal {} / merge {} do not match the vision tower's {} / {} / {}",
            path.display(),
            cfg.patch_size,
            cfg.temporal_patch_size,
            cfg.merge_size,
            vision.patch_size,
            vision.temporal_patch_size,
            vision.spatial_merge_size
        );
    }
    Ok(Preprocessor::new(cfg)?)
}

/// Decodes and preprocesses every `--image`.
pub fn load(
    model: &Path,
    vision: &Qwen35VisionConfig,
    opts: &ImageOptions<'_>,
) -> Result<Vec<ImagePatches>> {
    let proc = processor(model, opts.preprocessor, vision)?;
    opts.paths
        .iter()
        .map(|p| {
            let img = RgbImage::open(p)?;
            let patches = match (opts.resize, opts.pad_to) {
                (ResizeArg::Float, None) => proc.preprocess_float(&img.to_float())?,
                (ResizeArg::Float, Some(side)) => {
                    proc.preprocess_float(&resize_with_pad(&img.to_float(), side, side)?)?
                }
                (ResizeArg::Pil, None) => proc.preprocess_pil(&img)?,
                (ResizeArg::Pil, Some(_)) => {
                    bail!("--pad-to runs on floats; use it with --image-resize float")
                }
            };
            Ok(patches)
        })
        .collect::<Result<Vec<_>>>()
        .context("preparing --image inputs")
}
