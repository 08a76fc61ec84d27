//! `internvla inspect` on A1.5 policy bundles (issue 9, item 7c): the weight groups, widths,
//! stats, VLM assets and the strict load report of both fixture bundles; a bundle with a tensor
//! removed or mis-shaped fails naming it.

use safetensors::tensor::TensorView;
use std::path::{Path, PathBuf};
use std::process::Command;

fn bundle(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures/policy")
        .join(name)
}

fn run(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_internvla"))
        .args(args)
        .output()
        .expect("run internvla");
    let text =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    assert!(!text.contains("panicked"), "internvla panicked:\n{text}");
    (out.status.success(), text)
}

#[track_caller]
fn assert_contains(text: &str, needles: &[&str]) {
    for n in needles {
        assert!(text.contains(n), "output lacks {n:?}:\n{text}");
    }
}

/// A writable copy of a fixture bundle (`with_vlm`: its vlm/ directory too).
fn copy_bundle(name: &str, dst: &Path, with_vlm: bool) {
    let src = bundle(name);
    for f in [
        "config.json",
        "model.safetensors",
        "stats.json",
        "embodiment.toml",
    ] {
        std::fs::copy(src.join(f), dst.join(f)).expect("copy bundle file");
    }
    if with_vlm {
        std::fs::create_dir(dst.join("vlm")).unwrap();
        for e in std::fs::read_dir(src.join("vlm")).unwrap() {
            let e = e.unwrap();
            std::fs::copy(e.path(), dst.join("vlm").join(e.file_name())).unwrap();
        }
    }
}

/// Rewrites model.safetensors through `edit(name, shape)` → None drops the tensor, Some(shape)
/// keeps its bytes under that shape.
fn rewrite_weights(dir: &Path, edit: impl Fn(&str, Vec<usize>) -> Option<Vec<usize>>) {
    let path = dir.join("model.safetensors");
    let bytes = std::fs::read(&path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut kept = Vec::new();
    for (name, view) in st.tensors() {
        if let Some(shape) = edit(&name, view.shape().to_vec()) {
            kept.push((name, view.dtype(), shape, view.data().to_vec()));
        }
    }
    let views: Vec<(String, TensorView<'_>)> = kept
        .iter()
        .map(|(n, d, s, b)| (n.clone(), TensorView::new(*d, s.clone(), b).unwrap()))
        .collect();
    std::fs::write(&path, safetensors::serialize(views, None).unwrap()).unwrap();
}

#[test]
fn inspect_bf16_bundle() {
    let (ok, out) = run(&["inspect", bundle("tiny_a15_bf16").to_str().unwrap()]);
    assert!(ok, "{out}");
    assert_contains(
        &out,
        &[
            "policy bundle:",
            "config: type internvla_a1_5, dtype bfloat16, chunk 50 × 32 actions",
            "weights: model.safetensors, 262 tensors",
            "VLM text:                 108 tensors",
            "vision tower:              33 tensors",
            "(BF16 33)",
            "expert:                   107 tensors",
            "heads:                     11 tensors",
            "video branch / ignored:     3 tensors",
            "stats.json: 2 robot(s)",
            "  aloha: action (14), observation.state (14)",
            "  agilex: action (14), observation.state (14)",
            "embodiment.toml: yes (name aloha_tiny, robot aloha",
            "(from the bundle's vlm/)",
            "config.json: found, tokenizer.json: found, chat template: chat_template.jinja, preprocessor_config.json: found",
            "vlm text: 8 layers [LLLFLLLF]",
            "hidden 64, mlp 128",
            "expert: 8 layers [LLLFLLLF] (L = Gated DeltaNet, F = full attention), hidden 48, mlp 96",
            "vision: depth 2, hidden 32",
            "load report (policy):",
            "model.learnable_to_wan_proj.weight",
            "status: clean",
        ],
    );
    assert!(!out.contains("others:"), "no unclassified tensors:\n{out}");
}

#[test]
fn inspect_f32_bundle() {
    let (ok, out) = run(&["inspect", bundle("tiny_a15_f32").to_str().unwrap()]);
    assert!(ok, "{out}");
    assert_contains(
        &out,
        &[
            "dtype float32",
            "weights: model.safetensors, 250 tensors",
            "(F32 249, I64 1)",
            "vision tower:              21 tensors",
            "stats.json: 1 robot(s)",
            "  panda: action.ee_pose (6), action.gripper (1), state.ee_pose (6), state.gripper (1)",
            "embodiment.toml: yes (name panda_tiny, robot panda, control mode end_effector, cameras image)",
            "expert: 8 layers [LLLFLLLF] (L = Gated DeltaNet, F = full attention), hidden 32, mlp 64",
            "attention: 2 q heads / 1 kv heads × 24",
            "status: clean",
        ],
    );
}

#[test]
fn missing_tensor_is_named() {
    let d = tempfile::tempdir().unwrap();
    copy_bundle("tiny_a15_bf16", d.path(), true);
    let name = "model.qwen3_5_with_expert.action_expert.layers.0.mlp.down_proj.weight";
    rewrite_weights(d.path(), |n, s| (n != name).then_some(s));
    let (ok, out) = run(&["inspect", d.path().to_str().unwrap()]);
    assert!(!ok, "expected failure:\n{out}");
    assert_contains(
        &out,
        &[
            "expert:                   106 tensors",
            "missing (1)",
            &format!("{name} (expected shape [48, 96])"),
            "do not match the policy",
        ],
    );
    assert!(!out.contains("status: clean"), "{out}");
}

#[test]
fn mis_shaped_tensor_is_named_with_both_shapes() {
    let d = tempfile::tempdir().unwrap();
    copy_bundle("tiny_a15_f32", d.path(), true);
    let name = "model.action_out_proj.bias";
    rewrite_weights(d.path(), |n, s| {
        Some(if n == name { vec![2, 16] } else { s })
    });
    let (ok, out) = run(&["inspect", d.path().to_str().unwrap()]);
    assert!(!ok, "expected failure:\n{out}");
    assert_contains(
        &out,
        &[
            "mis-shaped (1)",
            &format!("{name}: expected [32], found [2, 16]"),
        ],
    );
}

#[test]
fn vlm_assets_from_elsewhere_and_no_embodiment() {
    let d = tempfile::tempdir().unwrap();
    copy_bundle("tiny_a15_f32", d.path(), false);
    std::fs::remove_file(d.path().join("embodiment.toml")).unwrap();
    let dir = d.path().to_str().unwrap();
    // Without --vlm the assets are not found; what could be read is still shown.
    let (ok, out) = run(&["inspect", dir]);
    assert!(!ok, "expected failure:\n{out}");
    assert_contains(
        &out,
        &[
            "weights: model.safetensors, 250 tensors",
            "stats.json: 1 robot(s)",
            "embodiment.toml: none (`internvla embodiment init --bundle",
            "pass the directory with --vlm",
        ],
    );
    let vlm = bundle("tiny_a15_f32").join("vlm");
    let (ok, out) = run(&["inspect", dir, "--vlm", vlm.to_str().unwrap()]);
    assert!(ok, "{out}");
    assert_contains(&out, &["(from --vlm)", "status: clean"]);
}

#[test]
fn vlm_flag_is_refused_for_a_qwen_checkpoint() {
    let qwen = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures/qwen35/tiny_causal_tied_sharded");
    let vlm = bundle("tiny_a15_f32").join("vlm");
    let (ok, out) = run(&[
        "inspect",
        qwen.to_str().unwrap(),
        "--vlm",
        vlm.to_str().unwrap(),
    ]);
    assert!(!ok, "expected failure:\n{out}");
    assert_contains(&out, &["--vlm is for A1.5 policy bundles"]);
}
