//! `internvla serve --bundle DIR [--embodiment FILE] --name NAME [--urdf FILE]
//! [--max-request-bytes N]`: the zero-copy action service (docs/service.md). Requests and
//! published observations run through the same `Policy` path as `act` and `infer`, safety gates
//! included. Prints one `ready` line on stdout when it serves, runs until SIGINT/SIGTERM.

use anyhow::{Context, Result};
use internvla_model::policy::A15Options;
use internvla_model::Device;
use internvla_runtime::service::{Backend, Server, ServerOptions, DEFAULT_MAX_REQUEST_BYTES};
use internvla_runtime::{Bundle, Embodiment, Policy, PolicyOptions, StateActionMap};
use std::io::Write;
use std::path::PathBuf;

/// Arguments of `serve`.
#[derive(clap::Args)]
pub struct Args {
    /// Policy bundle.
    #[arg(long)]
    pub bundle: PathBuf,
    /// VLM assets; default: BUNDLE/vlm.
    #[arg(long)]
    pub vlm: Option<PathBuf>,
    /// Embodiment TOML (its [safety] table configures the gates); default: the bundle's.
    #[arg(long)]
    pub embodiment: Option<PathBuf>,
    /// Service name: the services are NAME/infer, NAME/observation, NAME/chunk, NAME/chunk_ready.
    #[arg(long)]
    pub name: String,
    /// The robot's URDF for joint limits and FK (overrides the embodiment's safety.urdf).
    #[arg(long)]
    pub urdf: Option<PathBuf>,
    /// Largest observation payload (bytes) accepted; larger requests get an error reply.
    #[arg(long, default_value_t = DEFAULT_MAX_REQUEST_BYTES)]
    pub max_request_bytes: usize,
    /// Control rate (Hz) for the chunks' dt (default: the embodiment's safety.control_hz).
    #[arg(long)]
    pub hz: Option<f64>,
    /// cpu, or wgpu[:N].
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// No model: every reply is a test pattern labelled transport-only in its header (load
    /// tests and transport benchmarks only; never the default).
    #[arg(long)]
    pub transport_only: bool,
}

/// Loads the policy, opens the service, serves until terminated.
pub fn run(args: Args) -> Result<()> {
    let embodiment = args
        .embodiment
        .as_deref()
        .map(Embodiment::from_path)
        .transpose()?;
    let bundle = Bundle::open(&args.bundle, args.vlm.as_deref())?;
    let options = PolicyOptions {
        model: A15Options {
            device: Device::parse(&args.device)?,
            ..Default::default()
        },
        embodiment: embodiment.clone(),
        control_hz: args.hz,
        urdf: args.urdf.clone(),
        ..Default::default()
    };
    let horizon = bundle.config.chunk_size;
    let width = bundle.config.max_action_dim;
    let policy;
    let backend = if args.transport_only {
        let emb = embodiment
            .or_else(|| bundle.embodiment.clone())
            .context("no embodiment: give --embodiment or use a bundle with embodiment.toml")?;
        let map = StateActionMap::new(emb, &bundle.stats, bundle.config.max_state_dim, width)?;
        Backend::TransportOnly {
            horizon,
            dim: map.action_dim,
            model_dim: width,
        }
    } else {
        policy = Policy::load(&bundle, options)?;
        Backend::Policy(&policy)
    };
    let server_options = ServerOptions {
        max_request_bytes: args.max_request_bytes,
        ..ServerOptions::new(&args.name)
    };
    let mut server = Server::open(server_options, horizon, width)?;
    let r = &server.report;
    if r.dead_nodes_of_this_service > 0 || r.cleaned_dead_nodes > 0 {
        eprintln!(
            "internvla serve: cleaned the leftovers of {} dead iceoryx2 node(s) ({} of them used {})",
            r.cleaned_dead_nodes, r.dead_nodes_of_this_service, args.name
        );
    }
    let mode = if args.transport_only {
        "transport-only (no model)"
    } else {
        "policy"
    };
    println!(
        "ready: serving {name}/infer, {name}/observation, {name}/chunk, {name}/chunk_ready ({mode}, bundle {hash})",
        name = args.name,
        hash = bundle.hash
    );
    std::io::stdout().flush().ok();
    server.run(&backend, &|| true)?;
    let r = &server.report;
    eprintln!(
        "internvla serve {}: stopped; {} requests ({} error replies, {} undelivered), {} chunks published, {} observations superseded",
        args.name, r.requests, r.errors, r.undelivered, r.published, r.superseded
    );
    Ok(())
}
