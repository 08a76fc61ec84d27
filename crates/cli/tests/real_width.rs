//! f32 accuracy at the real 2B widths (issue 15, item 4): the tiny fixtures hide how long dot
//! products accumulate (K = 6144 in the MLP down projection). The pinned transformers builds a
//! Qwen3.5 VLM with the real text and vision widths but 4 text / 2 vision layers, seeded, in a
//! temporary directory (`python -m internvla_training.fixtures.real_width`, ~1 GB, too big to
//! commit), with its float32 and float64 logits for one 224² image; `internvla logits` in f32
//! must be at least as close to float64 as transformers-f32 is.

use safetensors::SafeTensors;
use std::path::PathBuf;
use std::process::Command;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The reference Python: INTERNVLA_PYTHON (CI sets it), else the repository's .venv.
fn python() -> PathBuf {
    std::env::var_os("INTERNVLA_PYTHON")
        .map(PathBuf::from)
        .or_else(|| Some(root().join(".venv/bin/python")).filter(|p| p.is_file()))
        .expect("no reference Python: set INTERNVLA_PYTHON (scripts/setup-python.sh makes one)")
}

fn f64s(st: &SafeTensors<'_>, name: &str) -> Vec<f64> {
    let t = st.tensor(name).unwrap_or_else(|e| panic!("{name}: {e}"));
    match t.dtype() {
        safetensors::Dtype::F64 => t
            .data()
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
            .collect(),
        safetensors::Dtype::F32 => t
            .data()
            .chunks_exact(4)
            .map(|c| f64::from(f32::from_le_bytes(c.try_into().expect("4 bytes"))))
            .collect(),
        other => panic!("{name}: unexpected dtype {other:?}"),
    }
}

fn max_abs(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len(), "lengths differ");
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

#[test]
fn f32_logits_at_real_widths_are_as_close_to_float64_as_transformers() {
    let dir = tempfile::tempdir().expect("tmp");
    let made = Command::new(python())
        .args(["-m", "internvla_training.fixtures.real_width", "--out"])
        .arg(dir.path())
        .current_dir(root().join("python/training"))
        .output()
        .expect("run the reference script");
    assert!(
        made.status.success(),
        "real_width.py failed:\n{}",
        String::from_utf8_lossy(&made.stderr)
    );
    let bytes = std::fs::read(dir.path().join("reference.safetensors")).expect("reference");
    let st = SafeTensors::deserialize(&bytes).expect("safetensors");
    let ids: Vec<String> = st
        .tensor("input_ids")
        .expect("ids")
        .data()
        .chunks_exact(8)
        .map(|c| i64::from_le_bytes(c.try_into().expect("8 bytes")).to_string())
        .collect();
    let ours_path = dir.path().join("ours.safetensors");
    let out = Command::new(env!("CARGO_BIN_EXE_internvla"))
        .args(["logits", "--model"])
        .arg(dir.path())
        .args(["--ids", &ids.join(","), "--image"])
        .arg(dir.path().join("image.png"))
        .arg("--out")
        .arg(&ours_path)
        .output()
        .expect("run internvla logits");
    assert!(
        out.status.success(),
        "internvla logits failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let ours_bytes = std::fs::read(&ours_path).expect("our logits");
    let ours = SafeTensors::deserialize(&ours_bytes).expect("safetensors");
    let exact = f64s(&st, "logits_f64");
    let d_ours = max_abs(&f64s(&ours, "logits"), &exact);
    let d_torch = max_abs(&f64s(&st, "logits_f32"), &exact);
    let mean = exact.iter().sum::<f64>() / exact.len() as f64;
    let std = (exact.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / exact.len() as f64).sqrt();
    eprintln!(
        "real widths, {} tokens, logit std {std:.2}: max |logits - float64| internvla f32 {d_ours:.3e}, transformers f32 {d_torch:.3e}",
        ids.len()
    );
    assert!(
        d_ours <= d_torch,
        "internvla f32 is {d_ours:.3e} from float64, transformers f32 {d_torch:.3e}"
    );
}
