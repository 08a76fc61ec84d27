//! Bad input to `internvla inspect` / `internvla logits` (issue 2): each case must exit non-zero
//! with a message naming the item and what was expected, never panic, and write no output.

use safetensors::tensor::TensorView;
use std::path::{Path, PathBuf};
use std::process::Command;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures/qwen35")
        .join(name)
}

/// A writable copy of the single-file VLM fixture.
fn copy_fixture(dir: &Path) {
    for f in ["config.json", "model.safetensors"] {
        std::fs::copy(fixture("tiny_vlm_untied").join(f), dir.join(f)).expect("copy fixture");
    }
}

fn run(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_internvla"))
        .args(args)
        .output()
        .expect("run internvla");
    let stderr =
        String::from_utf8_lossy(&out.stderr).into_owned() + &String::from_utf8_lossy(&out.stdout);
    assert!(
        !stderr.contains("panicked"),
        "internvla panicked:\n{stderr}"
    );
    (out.status.success(), stderr)
}

/// `logits` on `dir` must fail with all of `needles` in the message and leave no output.
#[track_caller]
fn assert_logits_fails(dir: &Path, ids: &str, needles: &[&str]) {
    let out = dir.join("out.npy");
    let (ok, msg) = run(&[
        "logits",
        "--model",
        dir.to_str().unwrap(),
        "--ids",
        ids,
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!ok, "expected failure, got success:\n{msg}");
    for n in needles {
        assert!(msg.contains(n), "message lacks {n:?}:\n{msg}");
    }
    assert!(
        !out.exists(),
        "an output file was written despite the error"
    );
    let leftovers: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains(".tmp-"))
        .collect();
    assert!(leftovers.is_empty(), "temporary files left behind");
}

/// Rewrites model.safetensors through `edit(name, dtype, shape, bytes)` → None drops the tensor.
fn rewrite_weights(
    dir: &Path,
    edit: impl Fn(
        &str,
        safetensors::Dtype,
        Vec<usize>,
        Vec<u8>,
    ) -> Option<(safetensors::Dtype, Vec<usize>, Vec<u8>)>,
) {
    let path = dir.join("model.safetensors");
    let bytes = std::fs::read(&path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut kept = Vec::new();
    for (name, view) in st.tensors() {
        if let Some(t) = edit(
            &name,
            view.dtype(),
            view.shape().to_vec(),
            view.data().to_vec(),
        ) {
            kept.push((name, t));
        }
    }
    let views: Vec<(String, TensorView<'_>)> = kept
        .iter()
        .map(|(n, (d, s, b))| (n.clone(), TensorView::new(*d, s.clone(), b).unwrap()))
        .collect();
    std::fs::write(&path, safetensors::serialize(views, None).unwrap()).unwrap();
}

fn edit_config(dir: &Path, edit: impl FnOnce(&mut serde_json::Value)) {
    let path = dir.join("config.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    edit(&mut v);
    std::fs::write(&path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
}

const LAYER0: &str = "model.language_model.layers.0.linear_attn";

#[test]
fn missing_tensor_is_named() {
    let d = tempfile::tempdir().unwrap();
    copy_fixture(d.path());
    let name = format!("{LAYER0}.in_proj_z.weight");
    rewrite_weights(d.path(), |n, dt, s, b| (n != name).then_some((dt, s, b)));
    assert_logits_fails(d.path(), "1,2,3", &["missing", &name, "[96, 64]"]);
    let (ok, msg) = run(&["inspect", d.path().to_str().unwrap()]);
    assert!(!ok && msg.contains(&name), "inspect must report it:\n{msg}");
}

#[test]
fn wrong_shape_is_named_with_both_shapes() {
    let d = tempfile::tempdir().unwrap();
    copy_fixture(d.path());
    let name = format!("{LAYER0}.dt_bias");
    rewrite_weights(d.path(), |n, dt, s, b| {
        if n == name {
            Some((dt, vec![2, 2], b))
        } else {
            Some((dt, s, b))
        }
    });
    assert_logits_fails(
        d.path(),
        "1,2,3",
        &["mis-shaped", &name, "expected [4], found [2, 2]"],
    );
}

#[test]
fn wrong_dtype_is_named() {
    let d = tempfile::tempdir().unwrap();
    copy_fixture(d.path());
    let name = format!("{LAYER0}.A_log");
    // 4 f32 values re-declared as 2 int64 values cannot be a float weight.
    rewrite_weights(d.path(), |n, dt, s, b| {
        if n == name {
            Some((safetensors::Dtype::I64, vec![2], b))
        } else {
            Some((dt, s, b))
        }
    });
    assert_logits_fails(d.path(), "1,2,3", &["wrong dtype", &name, "I64"]);
}

#[test]
fn truncated_file_is_reported() {
    let d = tempfile::tempdir().unwrap();
    copy_fixture(d.path());
    let path = d.path().join("model.safetensors");
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() - 1000]).unwrap();
    assert_logits_fails(d.path(), "1,2,3", &["model.safetensors", "truncated"]);
}

#[test]
fn header_longer_than_file_is_reported() {
    let d = tempfile::tempdir().unwrap();
    copy_fixture(d.path());
    let path = d.path().join("model.safetensors");
    let mut bytes = std::fs::read(&path).unwrap();
    bytes[..8].copy_from_slice(&(10u64 << 30).to_le_bytes());
    std::fs::write(&path, &bytes).unwrap();
    assert_logits_fails(d.path(), "1,2,3", &["header claims 10737418240 bytes"]);
}

#[test]
fn config_missing_required_field_is_named() {
    let d = tempfile::tempdir().unwrap();
    copy_fixture(d.path());
    edit_config(d.path(), |v| {
        v["text_config"]
            .as_object_mut()
            .unwrap()
            .remove("hidden_size");
    });
    assert_logits_fails(d.path(), "1,2,3", &["config.json", "hidden_size"]);
}

#[test]
fn value_heads_not_multiple_of_key_heads() {
    let d = tempfile::tempdir().unwrap();
    copy_fixture(d.path());
    edit_config(d.path(), |v| {
        v["text_config"]["linear_num_value_heads"] = 5.into()
    });
    assert_logits_fails(
        d.path(),
        "1,2,3",
        &["linear_num_value_heads (5) must be a multiple of linear_num_key_heads (2)"],
    );
}

#[test]
fn mrope_sections_must_sum_to_half_rotary_dim() {
    let d = tempfile::tempdir().unwrap();
    copy_fixture(d.path());
    edit_config(d.path(), |v| {
        v["text_config"]["rope_parameters"]["mrope_section"] = serde_json::json!([3, 3, 3])
    });
    assert_logits_fails(
        d.path(),
        "1,2,3",
        &["mrope_section", "sums to 9", "rotary_dim/2 = 8"],
    );
}

#[test]
fn token_id_beyond_vocab() {
    assert_logits_fails(
        &fixture("tiny_vlm_untied"),
        "1,256",
        &["token id 256", "vocab size is 256"],
    );
}

#[test]
fn empty_and_malformed_id_lists() {
    assert_logits_fails(&fixture("tiny_vlm_untied"), "", &["--ids is empty"]);
    assert_logits_fails(
        &fixture("tiny_vlm_untied"),
        "1,x",
        &["'x' is not a non-negative integer"],
    );
    assert_logits_fails(&fixture("tiny_vlm_untied"), "-3", &["'-3'"]);
}

#[test]
fn inspect_summarises_a_clean_checkpoint() {
    let (ok, msg) = run(&[
        "inspect",
        fixture("tiny_causal_tied_sharded").to_str().unwrap(),
    ]);
    assert!(ok, "{msg}");
    for n in [
        "6 layers [LFLLLF]",
        "files: 9",
        "status: clean",
        "tied head: yes",
        "conv kernel 3",
    ] {
        assert!(msg.contains(n), "inspect output lacks {n:?}:\n{msg}");
    }
}

#[test]
fn logits_writes_both_formats() {
    let d = tempfile::tempdir().unwrap();
    let model = fixture("tiny_causal_bf16");
    for name in ["out.npy", "out.safetensors"] {
        let out = d.path().join(name);
        let (ok, msg) = run(&[
            "logits",
            "--model",
            model.to_str().unwrap(),
            "--ids",
            "5,6,7",
            "--decode",
            "2",
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(ok, "{msg}");
        assert!(out.is_file());
    }
    let bytes = std::fs::read(d.path().join("out.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    assert_eq!(st.tensor("logits").unwrap().shape(), [5, 300]);
    assert_eq!(st.tensor("ids").unwrap().shape(), [5]);
}
