//! FAST encode + decode of (50, 32) action chunks: Rust (criterion, and a best-of-N loop) against
//! the Python reference (internvla_ref.fast = the official processor's code path, through
//! transformers' PreTrainedTokenizerFast and scipy) timed in the same run on the same chunks.
//!
//! `cargo bench -p internvla-model --bench fast`. Python is `$INTERNVLA_PYTHON`, else `.venv/bin/python`,
//! else `python3`; without numpy/scipy/transformers the baseline is skipped and said so.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use criterion::{black_box, Criterion};
use internvla_model::tokenize::fast::{DecodeMode, FastTokenizer};

const HORIZON: usize = 50;
const DIM: usize = 32;
const CHUNKS: usize = 200;
/// Best of this many runs of all chunks: Rust's runs take ~10 ms, short enough that a burst of the
/// shared machine's noise spoils several in a row, so it gets more of them than Python's ~170 ms.
const RUST_RUNS: usize = 31;
const PYTHON_RUNS: usize = 7;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// Smooth random-walk chunks in [-1, 1]-ish, float32 values (xorshift; deterministic).
fn chunks() -> Vec<Vec<f64>> {
    let mut state = 0x2545_F491_4F6C_DD1Du64;
    let mut uniform = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    (0..CHUNKS)
        .map(|_| {
            let mut x: Vec<f64> = (0..DIM).map(|_| (uniform() * 2.0 - 1.0) * 0.7).collect();
            let mut out = Vec::with_capacity(HORIZON * DIM);
            for _ in 0..HORIZON {
                for v in x.iter_mut() {
                    *v += (uniform() * 2.0 - 1.0) * 0.08;
                    out.push(f64::from(*v as f32));
                }
            }
            out
        })
        .collect()
}

fn write_npy(path: &Path, chunks: &[Vec<f64>]) {
    let mut header = format!(
        "{{'descr': '<f8', 'fortran_order': False, 'shape': ({}, {HORIZON}, {DIM}), }}",
        chunks.len()
    );
    while (11 + header.len()) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
    bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
    chunks
        .iter()
        .flatten()
        .for_each(|v| bytes.extend_from_slice(&v.to_le_bytes()));
    std::fs::write(path, bytes).expect("write chunks");
}

fn encode_decode_all(fast: &FastTokenizer, chunks: &[Vec<f64>]) -> usize {
    let mut tokens = 0;
    for chunk in chunks {
        let ids = fast.encode(chunk, HORIZON, DIM).expect("encode");
        tokens += ids.len();
        black_box(
            fast.decode(&ids, HORIZON, DIM, DecodeMode::Official)
                .expect("decode"),
        );
    }
    tokens
}

/// Best-of-RUST_RUNS seconds per chunk.
fn rust_best(fast: &FastTokenizer, chunks: &[Vec<f64>]) -> f64 {
    encode_decode_all(fast, chunks); // warm the DCT plan and the BPE cache as Python's run warms
    (0..RUST_RUNS)
        .map(|_| {
            let t = Instant::now();
            black_box(encode_decode_all(fast, chunks));
            t.elapsed().as_secs_f64() / chunks.len() as f64
        })
        .fold(f64::INFINITY, f64::min)
}

const PYTHON_BASELINE: &str = r#"
import sys, time
import numpy as np
sys.path.insert(0, sys.argv[1])
from internvla_ref.fast import FastReference
ref = FastReference.from_pretrained(sys.argv[2])
chunks = np.load(sys.argv[3])
runs = int(sys.argv[4])
def once():
    n = 0
    for c in chunks:
        ids = ref.encode(c)
        n += len(ids)
        ref.decode(ids, c.shape[0], c.shape[1])
    return n
tokens = once()
best = min((lambda t: (once(), time.perf_counter() - t)[1])(time.perf_counter()) for _ in range(runs))
print(best / len(chunks), tokens)
"#;

fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("INTERNVLA_PYTHON") {
        return PathBuf::from(p);
    }
    let venv = root().join(".venv/bin/python");
    if venv.exists() {
        venv
    } else {
        PathBuf::from("python3")
    }
}

/// (seconds per chunk, total tokens) of the Python reference, or why it could not run.
fn python_best(npy: &Path) -> Result<(f64, usize), String> {
    let out = Command::new(python())
        .arg("-c")
        .arg(PYTHON_BASELINE)
        .arg(root().join("python/training"))
        .arg(root().join("tests/fixtures/tokenize/fast_tiny"))
        .arg(npy)
        .arg(PYTHON_RUNS.to_string())
        .output()
        .map_err(|e| format!("cannot run {}: {e}", python().display()))?;
    if !out.status.success() {
        return Err(String::from_utf8_lossy(&out.stderr)
            .lines()
            .last()
            .unwrap_or("failed")
            .to_owned());
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let mut parts = text.split_whitespace();
    let secs = parts
        .next()
        .and_then(|s| s.parse().ok())
        .ok_or("no timing printed")?;
    let tokens = parts
        .next()
        .and_then(|s| s.parse().ok())
        .ok_or("no token count printed")?;
    Ok((secs, tokens))
}

fn main() {
    let fast = FastTokenizer::from_dir(root().join("tests/fixtures/tokenize/fast_tiny"))
        .expect("fast_tiny");
    let chunks = chunks();

    let mut criterion = Criterion::default().configure_from_args().sample_size(20);
    criterion.bench_function("fast encode+decode (50,32) chunk", |b| {
        let mut i = 0;
        b.iter(|| {
            let chunk = &chunks[i % chunks.len()];
            i += 1;
            let ids = fast.encode(black_box(chunk), HORIZON, DIM).expect("encode");
            black_box(
                fast.decode(&ids, HORIZON, DIM, DecodeMode::Official)
                    .expect("decode"),
            )
        })
    });
    criterion.final_summary();

    let npy = std::env::temp_dir().join(format!("internvla_fast_bench_{}.npy", std::process::id()));
    write_npy(&npy, &chunks);
    let rust = rust_best(&fast, &chunks);
    let rust_tokens = encode_decode_all(&fast, &chunks);
    println!("\nFAST encode+decode, {CHUNKS} chunks of ({HORIZON}, {DIM}), same run (best of {RUST_RUNS} runs of all chunks for Rust, {PYTHON_RUNS} for Python):");
    println!(
        "  rust   {:9.1} us/chunk  ({:.0} tokens/chunk)",
        rust * 1e6,
        rust_tokens as f64 / CHUNKS as f64
    );
    match python_best(&npy) {
        Ok((py, py_tokens)) => {
            assert_eq!(
                py_tokens, rust_tokens,
                "Python and Rust disagree on the token count"
            );
            println!(
                "  python {:9.1} us/chunk  (internvla_ref.fast: scipy + transformers)",
                py * 1e6
            );
            println!("  ratio  {:9.1}x  (target >= 20x)", py / rust);
        }
        Err(why) => println!("  python baseline skipped: {why}"),
    }
    let _ = std::fs::remove_file(&npy);
}
