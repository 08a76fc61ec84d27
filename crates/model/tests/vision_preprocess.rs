//! Image preprocessing against transformers 5.23.0 / torch 2.15.0 / Pillow 13.0.0
//! (tests/fixtures/vision/preprocess.*, made by python/training/make_vision_fixtures.py).

mod golden;

use golden::{golden_f32, golden_u8, max_abs, Golden};
use internvla_model::vision::preprocess::{bicubic_antialias, pil_bicubic_u8};
use internvla_model::vision::{
    resize_with_pad, FloatImage, Preprocessor, PreprocessorConfig, RgbImage,
};

fn fixture() -> (Golden, serde_json::Value) {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/fixtures/vision");
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(format!("{dir}/preprocess.json")).unwrap())
            .unwrap();
    (Golden::open(&format!("{dir}/preprocess.safetensors")), meta)
}

fn case_processor(case: &serde_json::Value) -> Preprocessor {
    Preprocessor::new(PreprocessorConfig::from_json(&case["processor"].to_string()).unwrap())
        .unwrap()
}

fn hw(v: &serde_json::Value) -> (usize, usize) {
    (
        v[0].as_u64().unwrap() as usize,
        v[1].as_u64().unwrap() as usize,
    )
}

#[test]
fn float_input_matches_the_torchvision_processor() {
    let (g, meta) = fixture();
    let mut seen = 0;
    for (name, case) in meta["cases"].as_object().unwrap() {
        if case["kind"] != "float/torchvision" {
            continue;
        }
        seen += 1;
        let proc = case_processor(case);
        let (h, w) = hw(&case["input_hw"]);
        let (th, tw) = hw(&case["resized_hw"]);
        let input = golden_f32(&g, &format!("{name}.input"));
        assert_eq!(
            proc.target_size(name, h, w).unwrap(),
            (th, tw),
            "{name}: smart_resize"
        );
        let resized = bicubic_antialias(&input, 3, h, w, th, tw);
        let d_resize = max_abs(&resized, &golden_f32(&g, &format!("{name}.resized")));
        let patches = proc
            .preprocess_float(&FloatImage::new(name.clone(), h, w, input).unwrap())
            .unwrap();
        let d_pixels = max_abs(
            &patches.pixel_values,
            &golden_f32(&g, &format!("{name}.pixel_values")),
        );
        let grid: Vec<i64> = g.i64(&format!("{name}.grid_thw"));
        assert_eq!(
            patches
                .grid_thw
                .iter()
                .map(|&v| v as i64)
                .collect::<Vec<_>>(),
            grid,
            "{name}: grid"
        );
        println!("{name}: {h}x{w} -> {th}x{tw}: resize max |d| = {d_resize:.2e}, pixel_values max |d| = {d_pixels:.2e}");
        assert!(
            d_resize <= 1e-5 && d_pixels <= 1e-5,
            "{name}: resize {d_resize:e}, pixels {d_pixels:e}"
        );
    }
    assert!(seen >= 5);
}

#[test]
fn uint8_input_matches_the_pil_processor_exactly() {
    let (g, meta) = fixture();
    let mut seen = 0;
    for (name, case) in meta["cases"].as_object().unwrap() {
        if case["kind"] != "uint8/pil" {
            continue;
        }
        seen += 1;
        let proc = case_processor(case);
        let (h, w) = hw(&case["input_hw"]);
        let (th, tw) = hw(&case["resized_hw"]);
        let input = golden_u8(&g, &format!("{name}.input"));
        let resized = pil_bicubic_u8(&input, 3, h, w, th, tw);
        let want = golden_u8(&g, &format!("{name}.pil_resized"));
        let off = resized.iter().zip(&want).filter(|(a, b)| a != b).count();
        assert_eq!(
            off,
            0,
            "{name}: {off} of {} resized bytes differ from Pillow",
            want.len()
        );
        let img = RgbImage::new(name.clone(), h, w, input).unwrap();
        let pil = proc.preprocess_pil(&img).unwrap();
        if case["pixel_values_stored"].as_bool().unwrap() {
            let d = max_abs(
                &pil.pixel_values,
                &golden_f32(&g, &format!("{name}.pixel_values")),
            );
            assert_eq!(d, 0.0, "{name}: PIL pixel_values");
        }
        // The deviation of the PIL path from the float path on the same uint8 frame.
        let float = proc.preprocess_float(&img.to_float()).unwrap();
        let dev = max_abs(&pil.pixel_values, &float.pixel_values);
        let mean = pil
            .pixel_values
            .iter()
            .zip(&float.pixel_values)
            .map(|(a, b)| (a - b).abs() as f64)
            .sum::<f64>()
            / pil.pixel_values.len() as f64;
        let py = case["max_abs_pil_vs_float_path"].as_f64().unwrap();
        println!("{name}: PIL uint8 path vs float path: max |d| = {dev:.4} (python {py:.4}), mean {mean:.2e}");
        assert!(
            (dev as f64 - py).abs() < 1e-5,
            "{name}: deviation {dev} vs python {py}"
        );
    }
    assert!(seen >= 5);
}

#[test]
fn pil_bicubic_is_bit_exact_in_both_pass_orders() {
    let (g, meta) = fixture();
    let mut orders = [0, 0];
    for (name, case) in meta["cases"].as_object().unwrap() {
        if case["kind"] != "pil_resize" {
            continue;
        }
        let (h, w) = hw(&case["input_hw"]);
        let (th, tw) = hw(&case["target_hw"]);
        let out = pil_bicubic_u8(&golden_u8(&g, &format!("{name}.input")), 3, h, w, th, tw);
        let want = golden_u8(&g, &format!("{name}.output"));
        let off = out.iter().zip(&want).filter(|(a, b)| a != b).count();
        assert_eq!(
            off,
            0,
            "{name}: {off} of {} bytes differ from Pillow",
            want.len()
        );
        orders[case["vertical_first"].as_bool().unwrap() as usize] += 1;
    }
    assert!(orders[0] >= 3 && orders[1] >= 3, "{orders:?}");
}

#[test]
fn resize_with_pad_matches_torch() {
    let (g, meta) = fixture();
    for (name, case) in meta["cases"].as_object().unwrap() {
        if case["kind"] != "resize_with_pad" {
            continue;
        }
        let (h, w) = hw(&case["input_hw"]);
        let (th, tw) = hw(&case["target_hw"]);
        let img =
            FloatImage::new(name.clone(), h, w, golden_f32(&g, &format!("{name}.input"))).unwrap();
        let out = resize_with_pad(&img, th, tw).unwrap();
        let d = max_abs(out.data(), &golden_f32(&g, &format!("{name}.output")));
        println!("{name}: max |d| = {d:.2e}");
        assert!(d <= 1e-6, "{name}: {d:e}");
    }
}

#[test]
fn official_chain_matches_on_a_camera_frame() {
    let (g, meta) = fixture();
    let case = &meta["cases"]["official_96x128"];
    let proc = case_processor(case);
    assert_eq!(proc.config(), &PreprocessorConfig::qwen35());
    let frame = RgbImage::new(
        "official_96x128",
        96,
        128,
        golden_u8(&g, "official_96x128.input"),
    )
    .unwrap();
    let padded = resize_with_pad(&frame.to_float(), 224, 224).unwrap();
    let d_pad = max_abs(padded.data(), &golden_f32(&g, "official_96x128.padded"));
    let patches = proc.preprocess_official(&frame, 224, 224).unwrap();
    assert_eq!(patches.grid_thw, [1, 16, 16]);
    assert_eq!(patches.tokens(2), 64);
    let want = golden_f32(&g, "official_96x128.pixel_values_t0");
    // Rows are (c, t, 16, 16); the fixture keeps the t = 0 half, and t = 1 must equal it.
    let plane = 16 * 16;
    let mut t0 = Vec::with_capacity(want.len());
    for row in patches.pixel_values.chunks_exact(3 * 2 * plane) {
        for c in 0..3 {
            let (a, b) = (
                &row[(2 * c) * plane..(2 * c + 1) * plane],
                &row[(2 * c + 1) * plane..(2 * c + 2) * plane],
            );
            assert_eq!(a, b);
            t0.extend_from_slice(a);
        }
    }
    let d = max_abs(&t0, &want);
    println!("official chain 96x128 -> 224 pad -> 256: padded max |d| = {d_pad:.2e}, pixel_values max |d| = {d:.2e}");
    assert!(d_pad <= 1e-6 && d <= 1e-5, "pad {d_pad:e}, pixels {d:e}");
}
