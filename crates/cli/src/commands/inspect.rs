//! `internvla inspect DIR`: what a checkpoint holds and whether the model reads it cleanly. DIR
//! is a Hugging Face Qwen3.5 checkpoint, or an InternVLA-A1.5 policy bundle (`config.json` with
//! `"type": "internvla_a1_5"`): then the weight groups, the VLM and expert widths, the stats,
//! where the VLM assets were found, and the policy's strict load report.

use anyhow::{bail, Context, Result};
use internvla_model::config::{LayerType, Qwen35Config, TextModelConfig};
use internvla_model::policy::{
    A15Config, A15Options, A15Policy, PolicyError, PolicyWeights, WeightDTypePolicy, EXPERT_PREFIX,
    IGNORED_FOR_ACTIONS, VLM_PREFIX,
};
use internvla_model::qwen35::{LoadOptions, Qwen35ForCausalLM};
use internvla_model::weights::{SafetensorsStore, TensorRecord};
use internvla_model::{Device, Error};
use internvla_runtime::{Bundle, Embodiment, Stats};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Arguments of `inspect`.
#[derive(clap::Args)]
pub struct Args {
    /// A Hugging Face Qwen3.5 checkpoint directory (config.json + safetensors), or an A1.5
    /// policy bundle (config.json with "type": "internvla_a1_5", model.safetensors, stats.json).
    pub dir: PathBuf,
    /// VLM assets of a policy bundle (Qwen3.5 config.json, tokenizer.json, chat template,
    /// preprocessor_config.json); default: `DIR/vlm`, else the config's vlm_model_name_or_path.
    #[arg(long)]
    pub vlm: Option<PathBuf>,
}

fn human_bytes(n: usize) -> String {
    match n {
        n if n >= 1 << 30 => format!("{:.2} GiB", n as f64 / (1u64 << 30) as f64),
        n if n >= 1 << 20 => format!("{:.2} MiB", n as f64 / (1u64 << 20) as f64),
        n if n >= 1 << 10 => format!("{:.1} KiB", n as f64 / 1024.0),
        n => format!("{n} B"),
    }
}

/// `L` for a Gated DeltaNet layer, `F` for full attention: `LLLFLLLF`.
fn layer_pattern(types: &[LayerType]) -> String {
    types
        .iter()
        .map(|t| {
            if *t == LayerType::FullAttention {
                'F'
            } else {
                'L'
            }
        })
        .collect()
}

/// True when `dir/config.json` says `"type": "internvla_a1_5"`.
fn is_policy_bundle(dir: &Path) -> bool {
    std::fs::read_to_string(dir.join("config.json"))
        .ok()
        .and_then(|text| serde_json::from_str::<serde_json::Value>(&text).ok())
        .is_some_and(|v| v["type"] == "internvla_a1_5")
}

/// Prints the summary; fails (non-zero exit) when the load report is not clean.
pub fn run(args: Args) -> Result<()> {
    if is_policy_bundle(&args.dir) {
        return run_policy(&args.dir, args.vlm.as_deref());
    }
    if args.vlm.is_some() {
        bail!(
            "--vlm is for A1.5 policy bundles; {} is not one (its config.json has no \"type\": \"internvla_a1_5\")",
            args.dir.display()
        );
    }
    let dir = &args.dir;
    let cfg = Qwen35Config::from_path(dir)?;
    let origin = dir.join("config.json").display().to_string();
    let text = cfg.text(&origin)?;
    println!("checkpoint: {}", dir.display());
    println!(
        "model_type: {}",
        cfg.model_type.as_deref().unwrap_or("(none)")
    );
    let pattern = layer_pattern(&text.layer_types);
    println!(
        "text: {} layers [{pattern}] (L = Gated DeltaNet, F = full attention), hidden {}, mlp {}, vocab {}, tied head: {}",
        text.num_layers(),
        text.hidden_size,
        text.intermediate_size,
        text.vocab_size,
        if text.tie_word_embeddings { "yes" } else { "no" }
    );
    println!(
        "  attention: {} q heads / {} kv heads × {}, rotary {} dims (θ {}, mrope {:?})",
        text.num_attention_heads,
        text.num_key_value_heads,
        text.head_dim,
        text.rotary_dim,
        text.rope_theta,
        text.mrope_section
    );
    println!(
        "  gated deltanet: {} key heads × {}, {} value heads × {}, conv kernel {}",
        text.linear_num_key_heads,
        text.linear_key_head_dim,
        text.linear_num_value_heads,
        text.linear_value_head_dim,
        text.conv_kernel
    );
    match &cfg.vision_config {
        Some(v) => println!(
            "vision: depth {}, hidden {}, mlp {}, {} heads, patch {}, temporal {}, merge {}, out {}",
            v.depth, v.hidden_size, v.intermediate_size, v.num_heads, v.patch_size, v.temporal_patch_size, v.spatial_merge_size, v.out_hidden_size
        ),
        None => println!("vision: none (text-only checkpoint)"),
    }
    let store = Arc::new(
        SafetensorsStore::open(dir)
            .with_context(|| format!("reading the weights of {}", dir.display()))?,
    );
    let files: Vec<String> = store
        .files()
        .iter()
        .map(|p| {
            p.file_name()
                .map(|f| f.to_string_lossy().into_owned())
                .unwrap_or_default()
        })
        .collect();
    println!("files: {} ({})", files.len(), files.join(", "));
    let mut dtypes: BTreeMap<String, usize> = BTreeMap::new();
    for name in store.names() {
        if let Some(r) = store.record(name) {
            *dtypes.entry(r.dtype.to_string()).or_default() += 1;
        }
    }
    let dt: Vec<String> = dtypes.iter().map(|(d, n)| format!("{d} {n}")).collect();
    println!(
        "tensors: {}, {} ({})",
        store.len(),
        human_bytes(store.total_bytes()),
        dt.join(", ")
    );
    println!("load report (text model):");
    match Qwen35ForCausalLM::from_store(store, &text, &Device::Cpu, LoadOptions::default()) {
        Ok((_, report)) => {
            print!("{report}");
            println!("  status: clean");
            Ok(())
        }
        Err(Error::Load(report)) => {
            print!("{report}");
            anyhow::bail!("the checkpoint does not match the model (see the load report above)")
        }
        Err(e) => Err(e.into()),
    }
}

/// The parts of a policy checkpoint, in the order `inspect` lists them.
const GROUPS: [&str; 6] = [
    "VLM text",
    "vision tower",
    "expert",
    "heads",
    "video branch / ignored",
    "others",
];

/// Index into [`GROUPS`] of a policy tensor.
fn group_of(name: &str) -> usize {
    const HEADS: [&str; 5] = [
        "action_in_proj.",
        "action_out_proj.",
        "action_time_mlp_in.",
        "action_time_mlp_out.",
        "learnable_tokens_in_proj.",
    ];
    let ignored = IGNORED_FOR_ACTIONS
        .iter()
        .any(|p| match p.strip_suffix('*') {
            Some(prefix) => name.starts_with(prefix),
            None => name == *p,
        });
    let in_vlm = |part: &str| name.starts_with(&format!("{VLM_PREFIX}.{part}"));
    let head = name
        .strip_prefix("model.")
        .is_some_and(|r| r == "learnable_tokens" || HEADS.iter().any(|h| r.starts_with(h)));
    if ignored {
        4
    } else if in_vlm("model.language_model.") || in_vlm("lm_head.") {
        0
    } else if in_vlm("model.visual.") {
        1
    } else if name.starts_with(&format!("{EXPERT_PREFIX}.")) {
        2
    } else if head {
        3
    } else {
        5
    }
}

/// Tensor count, bytes and dtype counts of a set of tensors.
#[derive(Default)]
struct GroupSummary {
    tensors: usize,
    bytes: usize,
    dtypes: BTreeMap<String, usize>,
}

impl GroupSummary {
    fn add(&mut self, record: &TensorRecord) {
        self.tensors += 1;
        self.bytes += record.shape.iter().product::<usize>() * record.dtype.size().unwrap_or(0);
        *self.dtypes.entry(record.dtype.to_string()).or_default() += 1;
    }

    fn dtypes(&self) -> String {
        let d: Vec<String> = self
            .dtypes
            .iter()
            .map(|(d, n)| format!("{d} {n}"))
            .collect();
        d.join(", ")
    }
}

fn print_text_widths(what: &str, text: &TextModelConfig) {
    println!(
        "{what}: {} layers [{}] (L = Gated DeltaNet, F = full attention), hidden {}, mlp {}",
        text.num_layers(),
        layer_pattern(&text.layer_types),
        text.hidden_size,
        text.intermediate_size,
    );
    println!(
        "  attention: {} q heads / {} kv heads × {}; gated deltanet: {} key heads × {}, {} value heads × {}",
        text.num_attention_heads,
        text.num_key_value_heads,
        text.head_dim,
        text.linear_num_key_heads,
        text.linear_key_head_dim,
        text.linear_num_value_heads,
        text.linear_value_head_dim,
    );
}

/// `inspect` of an A1.5 policy bundle.
fn run_policy(dir: &Path, vlm: Option<&Path>) -> Result<()> {
    // 1. the policy config
    let config = A15Config::from_path(dir)?;
    println!("policy bundle: {}", dir.display());
    println!(
        "config: type {}, dtype {}, chunk {} × {} actions (state {}), {} Euler steps, {} foresight tokens, FAST ids {}..={}",
        config.kind,
        config.dtype,
        config.chunk_size,
        config.max_action_dim,
        config.max_state_dim,
        config.num_inference_steps,
        config.num_learnable_tokens,
        config.action_token_min,
        config.action_token_max
    );
    // 2. the weights, grouped by the part of the model that reads them
    let weights_path = dir.join("model.safetensors");
    if !weights_path.is_file() {
        bail!("bundle {}: no model.safetensors", dir.display());
    }
    let weights = PolicyWeights::open(&weights_path)
        .with_context(|| format!("reading the weights of {}", dir.display()))?;
    let mut total = GroupSummary::default();
    let mut groups: Vec<GroupSummary> = GROUPS.iter().map(|_| GroupSummary::default()).collect();
    for (name, record) in weights.records() {
        groups[group_of(name)].add(record);
        total.add(record);
    }
    println!(
        "weights: model.safetensors, {} tensors, {} ({})",
        total.tensors,
        human_bytes(total.bytes),
        total.dtypes()
    );
    for (title, g) in GROUPS.iter().zip(&groups) {
        if g.tensors == 0 && *title == "others" {
            continue;
        }
        println!(
            "  {:<23} {:>5} tensors {:>11}  ({})",
            format!("{title}:"),
            g.tensors,
            human_bytes(g.bytes),
            if g.tensors == 0 {
                "none".into()
            } else {
                g.dtypes()
            }
        );
    }
    // 3. statistics and embodiment (read here too, so they show even when the VLM is missing)
    match Stats::from_path(&dir.join("stats.json")) {
        Ok(stats) => {
            let robots = stats.robots();
            println!("stats.json: {} robot(s)", robots.len());
            for robot in robots {
                let features: Vec<String> = stats
                    .features(robot)
                    .map(|f| {
                        f.iter()
                            .map(|(k, s)| format!("{k} ({})", s.width()))
                            .collect()
                    })
                    .unwrap_or_default();
                println!("  {robot}: {}", features.join(", "));
            }
        }
        Err(e) => println!("stats.json: {e}"),
    }
    let emb_path = dir.join("embodiment.toml");
    if emb_path.is_file() {
        match Embodiment::from_path(&emb_path) {
            Ok(e) => println!(
                "embodiment.toml: yes (name {}, robot {}, control mode {}, cameras {})",
                e.name,
                e.robot,
                e.control_mode,
                e.cameras.join(", ")
            ),
            Err(e) => println!("embodiment.toml: invalid: {e}"),
        }
    } else {
        println!(
            "embodiment.toml: none (`internvla embodiment init --bundle {}` prints a starting one)",
            dir.display()
        );
    }
    // 4. the VLM assets, as `act` finds them
    let bundle = Bundle::open(dir, vlm).context("opening the bundle as `internvla act` does")?;
    let vlm_dir = bundle.vlm.dir();
    let source = if vlm.is_some() {
        "--vlm"
    } else if vlm_dir == dir.join("vlm") {
        "the bundle's vlm/"
    } else {
        "config.json vlm_model_name_or_path"
    };
    println!("vlm assets: {} (from {source})", vlm_dir.display());
    let found = |f: &str| {
        if vlm_dir.join(f).is_file() {
            "found"
        } else {
            "missing"
        }
    };
    let template = if vlm_dir.join("chat_template.jinja").is_file() {
        "chat_template.jinja".to_string()
    } else {
        let in_config = std::fs::read_to_string(vlm_dir.join("tokenizer_config.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .is_some_and(|v| v.get("chat_template").is_some());
        if in_config {
            "tokenizer_config.json (chat_template)".to_string()
        } else {
            "missing".to_string()
        }
    };
    println!(
        "  config.json: {}, tokenizer.json: {}, chat template: {template}, preprocessor_config.json: {}",
        found("config.json"),
        found("tokenizer.json"),
        found("preprocessor_config.json")
    );
    // 5. widths of the VLM and the expert
    let vlm_cfg = bundle.vlm.config();
    let origin = vlm_dir.join("config.json").display().to_string();
    let text = vlm_cfg.text(&origin)?;
    print_text_widths("vlm text", &text);
    println!(
        "  vocab {}, tied head: {}",
        text.vocab_size,
        if text.tie_word_embeddings {
            "yes"
        } else {
            "no"
        }
    );
    if let Some(v) = &vlm_cfg.vision_config {
        println!(
            "vision: depth {}, hidden {}, mlp {}, {} heads, patch {}, temporal {}, merge {}, out {}",
            v.depth,
            v.hidden_size,
            v.intermediate_size,
            v.num_heads,
            v.patch_size,
            v.temporal_patch_size,
            v.spatial_merge_size,
            v.out_hidden_size
        );
    }
    print_text_widths("expert", &config.expert_config(&text));
    // 6. the strict load report; bf16 matrices stay bf16, so a 2B bundle loads in half the
    // memory (the report is the same).
    println!("load report (policy):");
    let options = A15Options {
        dtype: WeightDTypePolicy::KeepBf16Matrices,
        ..A15Options::default()
    };
    match A15Policy::load(config, &bundle.vlm, &bundle.weights, options) {
        Ok((_, report)) => {
            print!("{report}");
            println!("  status: clean");
            Ok(())
        }
        Err(PolicyError::Model(Error::Load(report))) => {
            print!("{report}");
            bail!("the bundle's weights do not match the policy (see the load report above)")
        }
        Err(e) => Err(e).context("loading the policy"),
    }
}
