//! `internvla`: the command line of the InternVLA-A1.5 runtime. One file per subcommand.
use clap::{Parser, Subcommand};

/// mimalloc keeps freed pages for reuse; glibc hands large blocks back to the OS and every
/// activation of a 2B-shaped forward then page-faults fresh memory (5-15% of a forward).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

mod commands;
mod images;
mod io;

#[derive(Parser)]
#[command(
    name = "internvla",
    version,
    about = "InternVLA-A1.5 inference runtime"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Summarise a Qwen3.5 checkpoint or an A1.5 policy bundle and check that it loads cleanly.
    Inspect(commands::inspect::Args),
    /// Logits of a Qwen3.5 checkpoint for token ids (+ greedy decode steps), to .npy/.safetensors.
    Logits(commands::logits::Args),
    /// One action chunk from a policy bundle, camera images and a state (JSON).
    Act(commands::act::Args),
    /// Render the A1.5 prompt of one observation and print its token ids (JSON).
    Prompt(commands::prompt::PromptArgs),
    /// FAST action tokens: encode, decode, fit.
    Fast(commands::fast::FastArgs),
    /// Embodiment files: `init` prints a starting one from a bundle's stats.json.
    Embodiment(commands::embodiment::EmbodimentArgs),
    /// Replay recorded MCAP episodes through a policy: predicted vs recorded actions as MCAP
    /// channels, metrics and a plot. Without arguments, the bundled demo.
    Infer(commands::infer::Args),
    /// What this machine and build can run on: the GEMM kernels each precision gets on this CPU
    /// (AMX-BF16, AVX-512-BF16, AVX-512, AVX2, scalar) and why, GPU adapters (features, limits, a
    /// smoke test) and the device each command uses.
    Doctor(commands::doctor::Args),
    /// The zero-copy action service over iceoryx2 shared memory (docs/service.md).
    Serve(commands::serve::Args),
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Inspect(a) => commands::inspect::run(a),
        Command::Logits(a) => commands::logits::run(a),
        Command::Act(a) => commands::act::run(a),
        Command::Prompt(a) => commands::prompt::run(a),
        Command::Fast(a) => commands::fast::run(a),
        Command::Embodiment(a) => commands::embodiment::run(a),
        Command::Infer(a) => commands::infer::run(a),
        Command::Doctor(a) => commands::doctor::run(a),
        Command::Serve(a) => commands::serve::run(a),
    }
}

fn main() -> std::process::ExitCode {
    match run(Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            // The whole cause chain on one screen, without a backtrace.
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
