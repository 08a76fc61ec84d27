//! `internvla fast encode|decode|fit`: FAST action tokens for people debugging action chunks.
//!
//! Arrays travel as `.npy` (float32 or float64, C order): `(T, D)` for one chunk or `(N, T, D)`
//! for N chunks. Ids travel as JSON: `{"ids": [[...], ...]}` (what `encode` prints), a list of
//! lists, or one flat list. Every output file is written to a temporary name and renamed.

use std::path::{Path, PathBuf};

use crate::io::{npy_f64_bytes, read_npy_f64, write_atomic, write_output};
use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use internvla_model::tokenize::fast::{
    fit, ConfigPolicy, DecodeMode, DecodeNote, FastTokenizer, FitOptions,
};
use serde_json::{json, Value};

/// `internvla fast ...`
#[derive(Args)]
pub struct FastArgs {
    #[command(subcommand)]
    command: FastCommand,
}

#[derive(Subcommand)]
enum FastCommand {
    /// Print the FAST ids of each action chunk (JSON).
    Encode {
        /// FAST tokenizer directory (processor_config.json + tokenizer.json).
        #[arg(long)]
        tokenizer: PathBuf,
        /// Actions .npy, (T, D) or (N, T, D), normalized as for training.
        #[arg(long)]
        actions: PathBuf,
        /// Write the JSON here instead of stdout.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Decode ids (JSON) into action chunks (.npy, float64, (N, T, D)).
    Decode {
        /// FAST tokenizer directory.
        #[arg(long)]
        tokenizer: PathBuf,
        /// Ids JSON: {"ids": [[...]]}, [[...]] or [...].
        #[arg(long)]
        ids: PathBuf,
        /// Time horizon T (default: processor_config.json `time_horizon`).
        #[arg(long)]
        horizon: Option<usize>,
        /// Action dimension D (default: processor_config.json `action_dim`).
        #[arg(long)]
        dim: Option<usize>,
        /// official (zeros on any mismatch), relaxed (pad/truncate), strict (error).
        #[arg(long, default_value = "official")]
        mode: String,
        /// Output .npy.
        #[arg(long)]
        out: PathBuf,
    },
    /// Train a FAST tokenizer on action chunks (the official fit recipe).
    Fit {
        /// Actions .npy, (T, D) or (N, T, D).
        #[arg(long)]
        actions: PathBuf,
        /// BPE vocabulary size.
        #[arg(long, default_value_t = 1024)]
        vocab: usize,
        /// Coefficient scale.
        #[arg(long, default_value_t = 10.0)]
        scale: f64,
        /// Output directory (tokenizer.json, tokenizer_config.json, processor_config.json).
        #[arg(long)]
        out: PathBuf,
    },
}

/// Runs `internvla fast ...`.
pub fn run(args: FastArgs) -> Result<()> {
    match args.command {
        FastCommand::Encode {
            tokenizer,
            actions,
            out,
        } => encode(&tokenizer, &actions, out.as_deref()),
        FastCommand::Decode {
            tokenizer,
            ids,
            horizon,
            dim,
            mode,
            out,
        } => decode(&tokenizer, &ids, horizon, dim, &mode, &out),
        FastCommand::Fit {
            actions,
            vocab,
            scale,
            out,
        } => fit_command(&actions, vocab, scale, &out),
    }
}

fn encode(tokenizer: &Path, actions: &Path, out: Option<&Path>) -> Result<()> {
    let fast = FastTokenizer::from_dir(tokenizer)
        .with_context(|| format!("loading FAST tokenizer {}", tokenizer.display()))?;
    let chunks = Chunks::read(actions)?;
    let mut all = Vec::with_capacity(chunks.count);
    for i in 0..chunks.count {
        let ids = fast
            .encode(chunks.chunk(i), chunks.horizon, chunks.dim)
            .with_context(|| format!("{}: chunk {i}", actions.display()))?;
        all.push(ids);
    }
    let report = json!({ "horizon": chunks.horizon, "dim": chunks.dim, "ids": all });
    write_output(out, &(report.to_string() + "\n"))
}

fn decode(
    tokenizer: &Path,
    ids_path: &Path,
    horizon: Option<usize>,
    dim: Option<usize>,
    mode: &str,
    out: &Path,
) -> Result<()> {
    let mode: DecodeMode = mode.parse()?;
    // The official processor fills missing config keys with its constructor defaults.
    let policy = if mode == DecodeMode::Strict {
        ConfigPolicy::Strict
    } else {
        ConfigPolicy::OfficialDefaults
    };
    let fast = FastTokenizer::from_dir_with(tokenizer, policy)
        .with_context(|| format!("loading FAST tokenizer {}", tokenizer.display()))?;
    let horizon = horizon
        .or(fast.config().time_horizon)
        .context("--horizon is required (processor_config.json has no time_horizon)")?;
    let dim = dim
        .or(fast.config().action_dim)
        .context("--dim is required (processor_config.json has no action_dim)")?;
    let lists = read_ids(ids_path)?;
    let mut values = Vec::with_capacity(lists.len() * horizon * dim);
    let mut notes = Vec::new();
    for (i, ids) in lists.iter().enumerate() {
        let decoded = fast
            .decode_signed(ids, horizon, dim, mode)
            .with_context(|| format!("{}: token list {i}", ids_path.display()))?;
        match &decoded.note {
            Some(DecodeNote::Zeros(reason)) => {
                eprintln!("Error decoding tokens: {reason} (list {i}); using zeros");
                notes.push(json!({"list": i, "zeros": reason}));
            }
            Some(DecodeNote::Padded { found, expected }) => {
                notes.push(json!({"list": i, "padded": [found, expected]}))
            }
            Some(DecodeNote::Truncated { found, expected }) => {
                notes.push(json!({"list": i, "truncated": [found, expected]}))
            }
            None => {}
        }
        values.extend_from_slice(&decoded.actions);
    }
    write_atomic(out, &npy_f64_bytes(&values, &[lists.len(), horizon, dim])?)?;
    println!(
        "{}",
        json!({"out": out.display().to_string(), "chunks": lists.len(), "horizon": horizon, "dim": dim, "notes": notes})
    );
    Ok(())
}

fn fit_command(actions: &Path, vocab: usize, scale: f64, out: &Path) -> Result<()> {
    let chunks = Chunks::read(actions)?;
    let refs: Vec<(&[f64], usize, usize)> = (0..chunks.count)
        .map(|i| (chunks.chunk(i), chunks.horizon, chunks.dim))
        .collect();
    let (fast, report) = fit(
        &refs,
        FitOptions {
            scale,
            vocab_size: vocab,
        },
    )?;
    if let Some(warning) = &report.warning {
        eprintln!("warning: {warning}");
    }
    fast.save(out)
        .with_context(|| format!("writing {}", out.display()))?;
    println!(
        "{}",
        json!({"out": out.display().to_string(), "chunks": report.chunks, "min_token": report.min_token,
               "max_token": report.max_token, "vocab_size": fast.vocab_size()})
    );
    Ok(())
}

// ------------------------------------------------------------------------------- files

/// Action chunks read from a .npy file, as f64.
struct Chunks {
    values: Vec<f64>,
    count: usize,
    horizon: usize,
    dim: usize,
}

impl Chunks {
    fn read(path: &Path) -> Result<Self> {
        let (shape, values) = read_npy_f64(path)?;
        let (count, horizon, dim) = match shape.as_slice() {
            [t, d] => (1, *t, *d),
            [n, t, d] => (*n, *t, *d),
            other => bail!(
                "{}: shape {other:?}, expected (T, D) or (N, T, D)",
                path.display()
            ),
        };
        if count == 0 || horizon == 0 || dim == 0 {
            bail!("{}: shape {shape:?} holds no chunk", path.display());
        }
        Ok(Self {
            values,
            count,
            horizon,
            dim,
        })
    }

    fn chunk(&self, i: usize) -> &[f64] {
        let n = self.horizon * self.dim;
        &self.values[i * n..(i + 1) * n]
    }
}

/// Id lists from JSON: `{"ids": [[...]]}`, `[[...]]` or one flat `[...]`; ids may be negative.
fn read_ids(path: &Path) -> Result<Vec<Vec<i64>>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let value: Value = serde_json::from_str(&text)
        .with_context(|| format!("{}: malformed JSON", path.display()))?;
    let lists = match &value {
        Value::Object(map) => map
            .get("ids")
            .with_context(|| format!("{}: object without \"ids\"", path.display()))?,
        other => other,
    };
    let Value::Array(items) = lists else {
        bail!("{}: ids must be a list", path.display())
    };
    let as_ids = |v: &Value| -> Result<Vec<i64>> {
        let Value::Array(ids) = v else {
            bail!(
                "{}: a token list must be a list of integers",
                path.display()
            )
        };
        ids.iter()
            .map(|id| {
                id.as_i64()
                    .with_context(|| format!("{}: id {id} is not an integer", path.display()))
            })
            .collect()
    };
    if items.iter().all(Value::is_array) && !items.is_empty() {
        items.iter().map(as_ids).collect()
    } else {
        Ok(vec![as_ids(lists)?])
    }
}
