//! MCAP episode decoding throughput (issue 12 item 6): a 1 GB-class zstd ROS 2 episode (640×480
//! rgb8 `sensor_msgs/msg/Image` at 30 Hz + 7-joint `sensor_msgs/msg/JointState` at 100 Hz), every
//! message decoded, in MB/s of payload, against the Python `mcap` + `mcap-ros2-support` reader
//! measured in the same run (`mcap_decode_baseline.py`, run first: it writes the episode into
//! `target/bench-data/` when it is not cached there and names the file it read).
//!
//! Rust side: the runtime's public reader — `EpisodeFiles::open` (memory map),
//! `mcap::MessageStream` with chunk CRCs checked, one `ChannelDecoder` per channel, images through
//! `ChannelDecoder::image` (CDR → an `RgbImage`), joints through `ChannelDecoder::vector`
//! (CDR → the `position` vector). Bytes are the sum of message payload lengths, as the baseline
//! counts them. Best of N passes after one warm-up; a stream-only pass (decompression, CRC, no
//! payload decoding) is timed too, so the split between the two is visible.
//!
//! `cargo bench -p internvla-runtime --bench mcap_decode [-- --repeats N --size-mb MB --no-baseline]`

use internvla_runtime::episode::decode::ChannelDecoder;
use internvla_runtime::episode::map::VectorSource;
use internvla_runtime::episode::read::EpisodeFiles;
use std::collections::HashMap;
use std::hint::black_box;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::Instant;

/// The allocator the CLI runs with, so the numbers are the CLI's.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// Must match `FORMAT_VERSION` of the baseline script (its cache file name).
const FORMAT_VERSION: u32 = 1;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn arg<'a>(args: &'a [String], name: &str) -> Option<&'a str> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .map(String::as_str)
}

fn python() -> Option<PathBuf> {
    std::env::var_os("INTERNVLA_PYTHON")
        .map(PathBuf::from)
        .or_else(|| {
            let v = root().join(".venv/bin/python");
            v.is_file().then_some(v)
        })
}

/// Runs the Python baseline (its progress, episode writing included, goes to our stderr) and
/// returns its JSON line.
fn baseline(
    repeats: usize,
    size_mb: f64,
    cache_dir: &std::path::Path,
) -> Option<serde_json::Value> {
    let Some(py) = python() else {
        eprintln!("baseline: no Python (set INTERNVLA_PYTHON or run scripts/setup-python.sh)");
        return None;
    };
    let script = root().join("crates/runtime/benches/mcap_decode_baseline.py");
    eprintln!(
        "baseline: {} {} --repeats {repeats} --size-mb {size_mb} --cache-dir {}",
        py.display(),
        script.display(),
        cache_dir.display()
    );
    let out = Command::new(py)
        .arg(script)
        .args([
            "--repeats",
            &repeats.to_string(),
            "--size-mb",
            &size_mb.to_string(),
        ])
        .arg("--cache-dir")
        .arg(cache_dir)
        .current_dir(root())
        .stderr(Stdio::inherit())
        .output()
        .ok()?;
    if !out.status.success() {
        eprintln!("baseline failed ({})", out.status);
        return None;
    }
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .rev()
        .find(|l| l.starts_with('{'))
        .and_then(|l| serde_json::from_str(l).ok())
}

/// What one pass saw.
#[derive(Clone, Copy, Default, PartialEq, Debug)]
struct Pass {
    messages: u64,
    bytes: u64,
    images: u64,
    vectors: u64,
}

/// One pass over every message of the episode; `decode` false stops after the stream
/// (decompression, CRC check, record parsing).
fn pass(files: &EpisodeFiles, decode: bool) -> (f64, Pass) {
    let t0 = Instant::now();
    let mut seen = Pass::default();
    let mut check = 0u64;
    for (file, map) in &files.maps {
        // Built once per channel, inside the timed pass, as the Python side builds its decoders.
        let mut decoders: HashMap<u16, (ChannelDecoder, VectorSource)> = HashMap::new();
        let stream = mcap::MessageStream::new_with_options(
            map,
            mcap::read::Options::ValidateChunkCrcs.into(),
        )
        .unwrap_or_else(|e| panic!("{}: {e}", file.display()));
        for message in stream {
            let message = message.unwrap_or_else(|e| panic!("{}: {e}", file.display()));
            seen.messages += 1;
            seen.bytes += message.data.len() as u64;
            if !decode {
                check = check.wrapping_add(black_box(&message.data).len() as u64);
                continue;
            }
            let channel = &message.channel;
            let (decoder, source) = decoders.entry(channel.id).or_insert_with(|| {
                let schema = channel.schema.as_ref().expect("channel without schema");
                let decoder = ChannelDecoder::new(
                    &schema.name,
                    &schema.encoding,
                    &schema.data,
                    &channel.message_encoding,
                )
                .unwrap_or_else(|e| panic!("{}: {e}", channel.topic));
                let source = VectorSource {
                    topic: channel.topic.clone(),
                    field: "position".into(),
                    names: None,
                };
                (decoder, source)
            });
            if decoder.is_image() {
                let (frame, stamp) = decoder
                    .image(&channel.topic, &message.data)
                    .unwrap_or_else(|e| panic!("{}: {e}", channel.topic));
                let frame = black_box(frame);
                check = check
                    .wrapping_add((frame.width() * frame.height()) as u64)
                    .wrapping_add(frame.data()[frame.data().len() / 2] as u64)
                    .wrapping_add(stamp.unwrap_or(0));
                seen.images += 1;
            } else {
                let (values, stamp) = decoder
                    .vector(source, &message.data)
                    .unwrap_or_else(|e| panic!("{}: {e}", channel.topic));
                let values = black_box(values);
                check = check
                    .wrapping_add(values.len() as u64)
                    .wrapping_add(values.first().map_or(0, |v| v.to_bits()))
                    .wrapping_add(stamp.unwrap_or(0));
                seen.vectors += 1;
            }
        }
    }
    black_box(check);
    (t0.elapsed().as_secs_f64(), seen)
}

fn best_of(files: &EpisodeFiles, decode: bool, repeats: usize, what: &str) -> (f64, Pass) {
    let mut best = f64::INFINITY;
    let mut seen = Pass::default();
    for run in 0..=repeats {
        let (s, p) = pass(files, decode);
        let label = if run == 0 {
            "warm-up".to_string()
        } else {
            format!("pass {run}/{repeats}")
        };
        eprintln!(
            "  rust {what} {label}: {s:.3} s, {:.0} MB/s",
            p.bytes as f64 / 1e6 / s
        );
        if run > 0 {
            assert!(run == 1 || p == seen, "passes disagree: {p:?} vs {seen:?}");
            best = best.min(s);
        }
        seen = p;
    }
    (best, seen)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let repeats: usize = arg(&args, "--repeats").map_or(3, |v| v.parse().expect("--repeats N"));
    assert!(repeats >= 1, "--repeats must be at least 1");
    let size_mb: f64 = arg(&args, "--size-mb").map_or(1024.0, |v| v.parse().expect("--size-mb MB"));
    let cache_dir =
        arg(&args, "--cache-dir").map_or_else(|| root().join("target/bench-data"), PathBuf::from);
    let base = if args.iter().any(|a| a == "--no-baseline") {
        None
    } else {
        baseline(repeats, size_mb, &cache_dir)
    };
    // The baseline names the file it read; without it, its cache name for this size.
    let path = match base.as_ref().and_then(|b| b["path"].as_str()) {
        Some(p) => PathBuf::from(p),
        None => cache_dir.join(format!("mcap_decode_{size_mb}mb_v{FORMAT_VERSION}.mcap")),
    };
    if !path.is_file() {
        eprintln!(
            "{} is not there: run once without --no-baseline, which writes it",
            path.display()
        );
        std::process::exit(2);
    }
    let files = EpisodeFiles::open(&path).expect("episode");
    let file_bytes: u64 = files.maps.iter().map(|(_, m)| m.len() as u64).sum();

    let (full_s, seen) = best_of(&files, true, repeats, "decode");
    let (stream_s, stream_seen) = best_of(&files, false, repeats, "stream only");
    assert_eq!(
        (seen.messages, seen.bytes),
        (stream_seen.messages, stream_seen.bytes)
    );
    if let Some(b) = &base {
        assert_eq!(
            (Some(seen.messages), Some(seen.bytes)),
            (b["messages"].as_u64(), b["bytes"].as_u64()),
            "Rust and Python saw different messages / payload bytes"
        );
    }
    let mbs = |s: f64| seen.bytes as f64 / 1e6 / s;

    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!(
        "\nMCAP episode decoding, one thread on both sides ({cpus} CPUs here), file order, page cache warm"
    );
    println!(
        "episode: {} ({:.1} MB on disk, zstd), {} messages ({} Image 640×480 rgb8, {} JointState), {:.1} MB payload",
        path.display(),
        file_bytes as f64 / 1e6,
        seen.messages,
        seen.images,
        seen.vectors,
        seen.bytes as f64 / 1e6
    );
    println!("MB/s = payload bytes (sum of message data lengths, both sides) / 1e6 / best pass");
    println!(
        "Rust: best of {repeats} after 1 warm-up; mcap crate MessageStream over the mmap, chunk CRCs checked; \
         every payload decoded: Image CDR → RgbImage (RGB pixels copied out), JointState CDR → position Vec<f64>"
    );
    if let Some(b) = &base {
        println!(
            "Python: best of {} (first pass warms the page cache); make_reader + mcap_ros2 DecoderFactory, \
             iter_decoded_messages(log_time_order=False), CRCs not checked; message objects built, \
             image data left as bytes (no RGB image), versions {}",
            b["repeats"], b["versions"]
        );
    }
    println!("{:<38} {:>9} {:>9}", "case", "seconds", "MB/s");
    println!(
        "{:<38} {:>9.3} {:>9.0}",
        "rust: stream only (zstd + CRC + parse)",
        stream_s,
        mbs(stream_s)
    );
    println!(
        "{:<38} {:>9.3} {:>9.0}",
        "rust: full decode",
        full_s,
        mbs(full_s)
    );
    println!(
        "{:<38} {:>9.3} {:>9}",
        "rust: payload decoding share (est.)",
        full_s - stream_s,
        format!("{:.0}%", 100.0 * (full_s - stream_s) / full_s)
    );
    match &base {
        Some(b) => {
            let py_s = b["seconds"].as_f64().expect("baseline seconds");
            println!(
                "{:<38} {:>9.3} {:>9.0}",
                "python: mcap + mcap_ros2",
                py_s,
                mbs(py_s)
            );
            println!(
                "ratio (rust full decode / python): {:.2}x  (target >= 10x; best of {repeats} on both sides)",
                py_s / full_s
            );
        }
        None => println!("python: not measured (--no-baseline or no Python)"),
    }
}
