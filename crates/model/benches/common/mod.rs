//! Shared benchmark plumbing: criterion measures the Rust side (best sample kept per case), a
//! Python script measures the baseline in the same run, and a closing table prints both with
//! the ratio.
#![allow(dead_code)]

use criterion::{Criterion, Throughput};

/// The allocator the CLI runs with, so the numbers are the CLI's.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Mutex;
use std::time::{Duration, Instant};

static BEST: Mutex<BTreeMap<String, (f64, f64)>> = Mutex::new(BTreeMap::new());

/// Benchmarks `f` as `group/name`; `flops` per call gives criterion's throughput (elements/s =
/// FLOP/s) and the table's GFLOP/s. Keeps the best per-iteration time of all samples.
pub fn bench(c: &mut Criterion, group: &str, name: &str, flops: f64, mut f: impl FnMut()) {
    let mut g = c.benchmark_group(group);
    g.throughput(Throughput::Elements(flops as u64));
    g.sample_size(10);
    g.warm_up_time(Duration::from_millis(500));
    g.measurement_time(Duration::from_secs(3));
    let key = format!("{group}/{name}");
    g.bench_function(name, |b| {
        b.iter_custom(|iters| {
            let start = Instant::now();
            for _ in 0..iters {
                f();
            }
            let el = start.elapsed();
            let per = el.as_secs_f64() / iters.max(1) as f64;
            let mut best = BEST.lock().unwrap_or_else(|p| p.into_inner());
            let e = best.entry(key.clone()).or_insert((f64::INFINITY, flops));
            e.0 = e.0.min(per);
            el
        })
    });
    g.finish();
}

fn python() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("INTERNVLA_PYTHON") {
        return Some(PathBuf::from(p));
    }
    let venv = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../.venv/bin/python");
    venv.is_file().then_some(venv)
}

/// Runs `python/training/<script>` with these arguments and parses the JSON object on the last
/// `{` line of its output (empty when Python or the script is unavailable, with a note).
pub fn baselines<T: serde::de::DeserializeOwned + Default>(script: &str, args: &[String]) -> T {
    let Some(py) = python() else {
        eprintln!("baseline: no Python (set INTERNVLA_PYTHON or run scripts/setup-python.sh); ratios omitted");
        return T::default();
    };
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../python/training")
        .join(script);
    let out = std::process::Command::new(py)
        .arg(script)
        .args(args)
        .output();
    match out {
        Ok(o) if o.status.success() => {
            let text = String::from_utf8_lossy(&o.stdout);
            let line = text
                .lines()
                .rev()
                .find(|l| l.starts_with('{'))
                .unwrap_or("{}");
            serde_json::from_str(line).unwrap_or_default()
        }
        Ok(o) => {
            eprintln!(
                "baseline script failed: {}",
                String::from_utf8_lossy(&o.stderr)
            );
            T::default()
        }
        Err(e) => {
            eprintln!("baseline script could not start: {e}");
            T::default()
        }
    }
}

/// Prints every Rust case with its GFLOP/s and, where `baseline_of` names a baseline case that
/// was measured, the baseline time and the speed-up.
pub fn report(
    title: &str,
    baseline: &BTreeMap<String, f64>,
    baseline_of: impl Fn(&str) -> Vec<(String, String)>,
) {
    let best = BEST.lock().unwrap_or_else(|p| p.into_inner());
    println!("\n{title} (best of criterion's 10 samples; baselines best of 5 after a warm-up, same run, 2 threads)");
    println!(
        "{:<34} {:>10} {:>9}   {:<26} {:>10} {:>8}",
        "case", "rust ms", "GFLOP/s", "baseline", "ms", "speed-up"
    );
    for (case, (secs, flops)) in best.iter() {
        let gf = flops / secs / 1e9;
        let bl = baseline_of(case);
        if bl.is_empty() {
            println!("{case:<34} {:>10.3} {gf:>9.1}", secs * 1e3);
        }
        for (label, key) in bl {
            match baseline.get(&key) {
                Some(b) => println!(
                    "{case:<34} {:>10.3} {gf:>9.1}   {label:<26} {:>10.3} {:>7.2}x",
                    secs * 1e3,
                    b * 1e3,
                    b / secs
                ),
                None => println!(
                    "{case:<34} {:>10.3} {gf:>9.1}   {label:<26} {:>10}",
                    secs * 1e3,
                    "n/a"
                ),
            }
        }
    }
}
