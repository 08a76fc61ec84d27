//! The tiny Qwen3.5 VLM of tests/fixtures/vision/tiny_vlm against transformers 5.23.0, layer by
//! layer: preprocessing of two odd-sized images, the vision tower's taps, the rope index, the
//! scatter, every text layer, the logits, and a cached greedy decode that uses the rope delta.

mod golden;

use golden::{max_abs, Golden};
use internvla_model::qwen35::LoadOptions;
use internvla_model::vision::tower::axial_rotary;
use internvla_model::vision::{
    FloatImage, ImagePatches, Preprocessor, PreprocessorConfig, Qwen35Vlm,
};
use internvla_model::Device;
use internvla_model::Taps;

const DIR: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../tests/fixtures/vision/tiny_vlm"
);

fn load() -> (Qwen35Vlm, Golden) {
    let (vlm, report) =
        Qwen35Vlm::from_dir(DIR, &Device::Cpu, LoadOptions::default()).expect("load tiny VLM");
    assert!(report.is_clean());
    (vlm, Golden::open(&format!("{DIR}/golden.safetensors")))
}

fn ids(g: &Golden) -> Vec<u32> {
    g.i64("input_ids").into_iter().map(|v| v as u32).collect()
}

/// The fixture's pixel rows split per image.
fn golden_patches(g: &Golden) -> Vec<ImagePatches> {
    let pv = g.f32("pixel_values");
    let dim = g.shape("pixel_values")[1];
    let grids = g.i64("image_grid_thw");
    let mut start = 0;
    grids
        .chunks(3)
        .enumerate()
        .map(|(k, c)| {
            let grid = [c[0] as usize, c[1] as usize, c[2] as usize];
            let rows: usize = grid.iter().product();
            let p = ImagePatches {
                label: format!("image.{k}"),
                pixel_values: pv[start * dim..(start + rows) * dim].to_vec(),
                patch_dim: dim,
                grid_thw: grid,
            };
            start += rows;
            p
        })
        .collect()
}

#[track_caller]
fn check(taps: &Taps, g: &Golden, ours: &str, theirs: &str, tol: f32) -> f32 {
    let got = taps
        .get(ours)
        .unwrap_or_else(|| panic!("tap {ours} not recorded"))
        .to_vec_f32()
        .unwrap();
    let want = g.f32(theirs);
    let d = max_abs(&got, &want);
    println!("{theirs:>22}: max |Δ| = {d:.2e}");
    assert!(
        d <= tol,
        "{theirs}: max |Δ| = {d:e} > {tol:e} (first diverging tap)"
    );
    d
}

#[test]
fn preprocessing_of_the_two_images_matches() {
    let (_, g) = load();
    let proc = Preprocessor::new(
        PreprocessorConfig::from_file(format!("{DIR}/preprocessor_config.json")).unwrap(),
    )
    .unwrap();
    let want = golden_patches(&g);
    for (k, w) in want.iter().enumerate() {
        let shape = g.shape(&format!("image.{k}"));
        let img = FloatImage::new(
            format!("image.{k}"),
            shape[1],
            shape[2],
            g.f32(&format!("image.{k}")),
        )
        .unwrap();
        let got = proc.preprocess_float(&img).unwrap();
        assert_eq!(got.grid_thw, w.grid_thw, "image {k} grid");
        let d = max_abs(&got.pixel_values, &w.pixel_values);
        println!(
            "image {k} {}x{} -> grid {:?}: pixel_values max |Δ| = {d:.2e}",
            shape[1], shape[2], got.grid_thw
        );
        assert!(d <= 1e-5, "image {k}: {d:e}");
    }
}

#[test]
fn layer_by_layer_against_transformers() {
    let (vlm, g) = load();
    let ids = ids(&g);
    let images = golden_patches(&g);
    let mut taps = Taps::default();
    let out = vlm.prefill(&ids, &images, None, Some(&mut taps)).unwrap();

    // Vision rotary tables (host-side, no tap needed).
    let grids: Vec<[usize; 3]> = images.iter().map(|i| i.grid_thw).collect();
    let cfg = vlm.visual.config();
    let (cos, sin) = axial_rotary(
        &grids,
        cfg.spatial_merge_size,
        cfg.hidden_size / cfg.num_heads,
        cfg.rope_theta(),
        internvla_model::RopeFrequencies::Exact,
    );
    assert!(
        max_abs(&cos, &g.f32("vision.rope.cos")) <= 1e-6
            && max_abs(&sin, &g.f32("vision.rope.sin")) <= 1e-6
    );

    for name in ["vision.patch_embed", "vision.pos_embed", "vision.embed"] {
        check(&taps, &g, name, name, 1e-5);
    }
    for i in 0..cfg.depth {
        let n = format!("vision.block.{i}");
        check(&taps, &g, &n, &n, 1e-5);
    }
    for name in ["vision.merger.norm", "vision.merger.fc1", "vision.merger"] {
        check(&taps, &g, name, name, 1e-5);
    }

    // Positions are integers: exact.
    let want_pos = g.i64("rope.positions");
    let got_pos: Vec<i64> = out.rope.positions.concat();
    assert_eq!(got_pos, want_pos, "rope positions");
    assert_eq!(out.rope.rope_delta, g.i64("rope.delta")[0], "rope delta");

    check(&taps, &g, "embed", "text.embed", 1e-5);
    let layers = vlm.lm.model.config().layer_types.len();
    for i in 0..layers {
        check(
            &taps,
            &g,
            &format!("layer.{i}"),
            &format!("text.layer.{i}"),
            1e-4,
        );
    }
    check(&taps, &g, "norm", "text.norm", 1e-4);
    let d = max_abs(&out.logits.to_vec_f32().unwrap(), &g.f32("logits"));
    println!("{:>22}: max |Δ| = {d:.2e}", "logits");
    assert!(d <= 1e-4, "logits: {d:e}");
}

#[test]
fn logits_from_rust_preprocessing_match() {
    let (vlm, g) = load();
    let proc = Preprocessor::new(
        PreprocessorConfig::from_file(format!("{DIR}/preprocessor_config.json")).unwrap(),
    )
    .unwrap();
    let images: Vec<ImagePatches> = (0..2)
        .map(|k| {
            let shape = g.shape(&format!("image.{k}"));
            let img = FloatImage::new(
                format!("image.{k}"),
                shape[1],
                shape[2],
                g.f32(&format!("image.{k}")),
            )
            .unwrap();
            proc.preprocess_float(&img).unwrap()
        })
        .collect();
    let out = vlm.prefill(&ids(&g), &images, None, None).unwrap();
    let d = max_abs(&out.logits.to_vec_f32().unwrap(), &g.f32("logits"));
    println!("logits from Rust-preprocessed images: max |Δ| = {d:.2e}");
    assert!(d <= 1e-4, "{d:e}");
}

#[test]
fn cached_decode_continues_at_the_rope_delta() {
    let (vlm, g) = load();
    let ids = ids(&g);
    let mut cache = vlm.lm.model.new_cache();
    let out = vlm
        .prefill(&ids, &golden_patches(&g), Some(&mut cache), None)
        .unwrap();
    assert_eq!(cache.rope_delta, out.rope.rope_delta);
    assert_eq!(
        cache.next_position(),
        out.rope.positions.iter().flatten().max().unwrap() + 1
    );
    let want_ids = g.i64("decode.ids");
    let want = g.f32("decode.logits");
    let vocab = vlm.lm.model.config().vocab_size;
    let margin = g.f32("decode.min_top2_margin")[0];
    assert!(
        margin > 1e-3,
        "greedy margin {margin} too small to compare argmax"
    );
    let mut last = out.logits.to_vec_f32().unwrap()[(ids.len() - 1) * vocab..].to_vec();
    for (step, &tok) in want_ids.iter().enumerate() {
        let next = last
            .iter()
            .enumerate()
            .fold(0, |b, (i, v)| if *v > last[b] { i } else { b });
        assert_eq!(next as i64, tok, "decode step {step}: argmax");
        let row = vlm
            .lm
            .forward_ids(&[next as u32], Some(&mut cache), None)
            .unwrap()
            .to_vec_f32()
            .unwrap();
        let d = max_abs(&row, &want[step * vocab..(step + 1) * vocab]);
        println!("decode step {step}: max |Δ| = {d:.2e}");
        assert!(d <= 1e-4, "decode step {step}: {d:e}");
        last = row;
    }
}

#[test]
fn bad_prompts_and_images_are_errors() {
    use internvla_model::vision::VisionError;
    use internvla_model::Error;
    let (vlm, g) = load();
    let ids = ids(&g);
    let images = golden_patches(&g);
    // More images than blocks, and the reverse.
    let three = [images.clone(), vec![images[0].clone()]].concat();
    let e = vlm.prefill(&ids, &three, None, None).unwrap_err();
    assert!(
        matches!(
            e,
            Error::Vision(VisionError::ImageCount {
                images: 3,
                blocks: 2
            })
        ),
        "{e}"
    );
    let e = vlm.prefill(&ids, &images[..1], None, None).unwrap_err();
    assert!(
        matches!(
            e,
            Error::Vision(VisionError::ImageCount {
                images: 1,
                blocks: 2
            })
        ),
        "{e}"
    );
    // Images in the wrong order: block 0 has 6 pads, image 1 gives 8.
    let swapped = vec![images[1].clone(), images[0].clone()];
    let e = vlm.prefill(&ids, &swapped, None, None).unwrap_err();
    assert!(
        matches!(
            e,
            Error::Vision(VisionError::PadCount {
                block: 0,
                expected: 8,
                found: 6,
                ..
            })
        ),
        "{e}"
    );
    assert!(e.to_string().contains("image.1"), "{e}");
    // Patch rows of the wrong width (another patch size).
    let mut wrong = images.clone();
    wrong[0].patch_dim = 3 * 2 * 16 * 16;
    let e = vlm.prefill(&ids, &wrong, None, None).unwrap_err();
    assert!(matches!(e, Error::Input(_)), "{e}");
    // A non-empty cache.
    let mut cache = vlm.lm.model.new_cache();
    vlm.prefill(&ids, &images, Some(&mut cache), None).unwrap();
    let e = vlm
        .prefill(&ids, &images, Some(&mut cache), None)
        .unwrap_err();
    assert!(matches!(e, Error::Input(_)), "{e}");
    // The tower on its own refuses rows that do not match the grids.
    let px = internvla_model::Tensor::zeros([10, vlm.visual.patch_dim()], &Device::Cpu).unwrap();
    assert!(vlm.visual.forward(&px, &[[1, 2, 2]], None).is_err());
    assert!(vlm.visual.forward(&px, &[[1, 2, 5]], None).is_err());
    assert!(vlm.visual.forward(&px, &[], None).is_err());
}

#[test]
fn text_only_checkpoint_is_refused_for_images() {
    let dir = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../tests/fixtures/qwen35/tiny_causal_bf16"
    );
    let e = Qwen35Vlm::from_dir(dir, &Device::Cpu, LoadOptions::default()).unwrap_err();
    assert!(e.to_string().contains("vision_config"), "{e}");
}
