//! Bad image input to `internvla logits --image` (issue 3): each case exits non-zero with a message
//! naming the image and what was expected, never panics, and writes no output.

use std::path::{Path, PathBuf};
use std::process::Command;

fn vlm() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/vision/tiny_vlm")
}

fn png(dir: &Path, name: &str, h: u32, w: u32) -> PathBuf {
    let path = dir.join(name);
    let data: Vec<u8> = (0..h * w * 3).map(|v| (v * 37 % 251) as u8).collect();
    image::save_buffer(&path, &data, w, h, image::ExtendedColorType::Rgb8).expect("write png");
    path
}

/// A prompt with `n` image placeholders (the tiny VLM's ids: start 248, pad 250, end 249).
fn ids(n: usize) -> String {
    let mut v = vec!["1".to_string(), "2".into()];
    for _ in 0..n {
        v.extend(["248".into(), "250".into(), "249".into(), "7".into()]);
    }
    v.join(",")
}

#[track_caller]
fn fails(model: &Path, ids: &str, images: &[&Path], extra: &[&str], needles: &[&str]) {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.safetensors");
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_internvla"));
    cmd.args([
        "logits",
        "--model",
        model.to_str().unwrap(),
        "--ids",
        ids,
        "--out",
        out.to_str().unwrap(),
    ]);
    for i in images {
        cmd.args(["--image", i.to_str().unwrap()]);
    }
    let o = cmd.args(extra).output().unwrap();
    let msg = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(!o.status.success(), "expected failure:\n{msg}");
    assert!(!msg.contains("panicked"), "panicked:\n{msg}");
    for n in needles {
        assert!(msg.contains(n), "message lacks {n:?}:\n{msg}");
    }
    assert!(!out.exists(), "output written despite the error");
}

#[test]
fn each_bad_image_input_is_a_clear_error() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let (a, b) = (png(d, "a.png", 21, 15), png(d, "b.png", 13, 35));
    let m = vlm();
    // Corrupt and missing files.
    let junk = d.join("junk.png");
    std::fs::write(&junk, b"\x89PNG\r\n\x1a\nnot a png").unwrap();
    fails(
        &m,
        &ids(2),
        &[&junk, &b],
        &[],
        &["junk.png", "cannot decode"],
    );
    let empty = d.join("empty.jpg");
    std::fs::write(&empty, b"").unwrap();
    fails(&m, &ids(1), &[&empty], &[], &["empty.jpg", "cannot decode"]);
    fails(
        &m,
        &ids(1),
        &[&d.join("missing.png")],
        &[],
        &["missing.png"],
    );
    // More images than placeholder blocks, and the reverse.
    fails(
        &m,
        &ids(1),
        &[&a, &b],
        &[],
        &["1 image block", "2 image(s)"],
    );
    fails(&m, &ids(2), &[&a], &[], &["2 image block", "1 image(s)"]);
    // Aspect ratio above 200.
    let wide = png(d, "wide.png", 1, 250);
    fails(
        &m,
        &ids(1),
        &[&wide],
        &[],
        &["wide.png", "aspect ratio", "200"],
    );
    // Smaller than one merge block (a processor with no pixel floor keeps 3x3 → 0x0).
    let cfg = d.join("preprocessor_config.json");
    std::fs::write(
        &cfg,
        r#"{"patch_size": 4, "temporal_patch_size": 2, "merge_size": 2, "image_mean": [0.5,0.5,0.5],
        "image_std": [0.5,0.5,0.5], "size": {"shortest_edge": 0, "longest_edge": 100000}}"#,
    )
    .unwrap();
    let tiny = png(d, "tiny.png", 3, 3);
    fails(
        &m,
        &ids(1),
        &[&tiny],
        &["--preprocessor", cfg.to_str().unwrap()],
        &["tiny.png", "smaller than one merge block", "8"],
    );
    // A processor whose patches do not fit the tower.
    let cfg16 = d.join("p16.json");
    std::fs::write(&cfg16, r#"{"patch_size": 16, "merge_size": 2, "image_mean": [0.5,0.5,0.5], "image_std": [0.5,0.5,0.5]}"#).unwrap();
    fails(
        &m,
        &ids(1),
        &[&a],
        &["--preprocessor", cfg16.to_str().unwrap()],
        &["patch 16", "4"],
    );
    // --pad-to is a float-path step.
    fails(
        &m,
        &ids(1),
        &[&a],
        &["--image-resize", "pil", "--pad-to", "32"],
        &["--pad-to"],
    );
    // Images for a text-only checkpoint.
    let text_only = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures/qwen35/tiny_causal_bf16");
    fails(&text_only, &ids(1), &[&a], &[], &["vision_config"]);
}

#[test]
fn two_images_run_and_write_positions() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let (a, b) = (png(d, "a.png", 21, 15), png(d, "b.png", 13, 35));
    let out = d.join("out.safetensors");
    let o = Command::new(env!("CARGO_BIN_EXE_internvla"))
        .args([
            "logits",
            "--model",
            vlm().to_str().unwrap(),
            "--ids",
            &ids(2),
            "--decode",
            "2",
            "--out",
            out.to_str().unwrap(),
        ])
        .args([
            "--image",
            a.to_str().unwrap(),
            "--image",
            b.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let bytes = std::fs::read(&out).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    // 2 + (3 + 6 pads + ... ) : grids [1,6,4] → 6 tokens and [1,4,8] → 8 tokens.
    let len = 2 + (2 + 6 + 1) + (2 + 8 + 1);
    assert_eq!(st.tensor("rope_positions").unwrap().shape(), &[3, len]);
    assert_eq!(st.tensor("image_grid_thw").unwrap().shape(), &[2, 3]);
    assert_eq!(st.tensor("logits").unwrap().shape()[0], len + 2);
}
