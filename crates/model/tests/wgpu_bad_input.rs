//! The wgpu backend's bad inputs: no adapter, an adapter number that does not exist, an adapter
//! whose limits are too small for a tensor (simulated by opening lavapipe with lowered limits),
//! each a clear error naming the adapter and the limit, with the `--device cpu` hint; and
//! tensors larger than one binding that the backend splits instead (GEMM weights, embedding
//! tables), which must still give the CPU backend's numbers.
//!
//! One test per process concern: each device slot is opened once, so each case uses its own.
#![cfg(feature = "wgpu")]

mod common;

use common::{assert_close, Rng};
use internvla_model::backend::wgpu::{set_options, WgpuOptions};
use internvla_model::{Device, Tensor};

/// Serialises the tests of this file: one of them changes the environment wgpu reads when a
/// device opens.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// wgpu:0, checked to exist (the CI adapter), backing the slots below; holds the lock.
fn adapter_zero() -> std::sync::MutexGuard<'static, ()> {
    let guard = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    common::wgpu_device();
    guard
}

#[test]
fn an_adapter_number_that_does_not_exist_is_an_error() {
    let _lock = adapter_zero();
    let e = Tensor::zeros([4], &Device::Wgpu(9))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("wgpu:9") && e.contains("no adapter 9") && e.contains("--device cpu"),
        "{e}"
    );
}

#[test]
fn no_adapter_at_all_says_how_to_get_one() {
    let _lock = adapter_zero();
    // A backend this build has no driver for finds no adapter.
    std::env::set_var("WGPU_BACKEND", "metal");
    let e = Tensor::zeros([4], &Device::Wgpu(3))
        .unwrap_err()
        .to_string();
    std::env::remove_var("WGPU_BACKEND");
    assert!(
        e.contains("no GPU adapter found")
            && e.contains("mesa-vulkan-drivers")
            && e.contains("--device cpu"),
        "{e}"
    );
}

/// A small-binding device on adapter 0: 64 KiB per storage binding, 1 MiB per buffer.
const SMALL: Device = Device::Wgpu(5);

fn open_small() -> std::sync::MutexGuard<'static, ()> {
    let guard = adapter_zero();
    // Several tests share the slot; the first to get here configures it.
    let _ = set_options(
        5,
        WgpuOptions {
            adapter: Some(0),
            max_storage_buffer_binding_size: Some(64 << 10),
            max_buffer_size: Some(1 << 20),
        },
    );
    guard
}

#[test]
fn a_weight_larger_than_one_binding_is_split_into_windows() {
    let _lock = open_small();
    let mut rng = Rng::new(31);
    // 300 × 72 f32 = 86 KB > 64 KiB: bound in two windows of whole rows (rows of 288 bytes,
    // so the second starts off the 256-byte binding alignment).
    let (m, k, n) = (5, 72, 300);
    let x = rng.vec(m * k, 1.0);
    let w = rng.vec(n * k, 1.0);
    let b = rng.vec(n, 1.0);
    let on = |d: &Device| {
        Tensor::from_f32(x.clone(), [m, k], d)
            .unwrap()
            .linear(
                &Tensor::from_f32(w.clone(), [n, k], d).unwrap(),
                Some(&Tensor::from_f32(b.clone(), [n], d).unwrap()),
            )
            .unwrap()
            .to_vec_f32()
            .unwrap()
    };
    assert_close("windowed linear", &on(&SMALL), &on(&Device::Cpu), 1e-4);
    // The same weight stored as bf16 (43 KB fits; 600 rows = 86 KB does not).
    let w16: Vec<half::bf16> = rng
        .vec(600 * k, 1.0)
        .into_iter()
        .map(half::bf16::from_f32)
        .collect();
    let on16 = |d: &Device| {
        Tensor::from_f32(x.clone(), [m, k], d)
            .unwrap()
            .linear(
                &Tensor::from_bf16(w16.clone(), vec![600, k], d).unwrap(),
                None,
            )
            .unwrap()
            .to_vec_f32()
            .unwrap()
    };
    assert_close(
        "windowed bf16 linear",
        &on16(&SMALL),
        &on16(&Device::Cpu),
        1e-4,
    );
}

#[test]
fn an_embedding_table_larger_than_one_binding_is_gathered_by_windows() {
    let _lock = open_small();
    let mut rng = Rng::new(32);
    let (rows, width) = (1000, 40); // 160 KB of f32: three windows
    let table = rng.vec(rows * width, 1.0);
    let ids = [0u32, 999, 412, 413, 0, 777];
    let got = Tensor::from_f32(table.clone(), [rows, width], &SMALL)
        .unwrap()
        .embedding(&ids)
        .unwrap()
        .to_vec_f32()
        .unwrap();
    let want: Vec<f32> = ids
        .iter()
        .flat_map(|&i| table[i as usize * width..(i as usize + 1) * width].to_vec())
        .collect();
    assert_eq!(got, want);
}

#[test]
fn a_tensor_over_the_binding_limit_is_an_error_naming_it() {
    let _lock = open_small();
    let big = Tensor::zeros([100, 200], &SMALL).unwrap(); // 80 KB
    let e = big.silu().unwrap_err().to_string();
    assert!(
        e.contains("wgpu:5")
            && e.contains("max_storage_buffer_binding_size of 65536 bytes")
            && e.contains("80000 bytes")
            && e.contains("--device cpu"),
        "{e}"
    );
}

#[test]
fn a_tensor_over_the_buffer_limit_is_an_error_naming_it() {
    let _lock = open_small();
    let e = Tensor::from_f32(vec![0.0; 300_000], [300_000], &SMALL)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("wgpu:5")
            && e.contains("1200000 bytes")
            && e.contains("max_buffer_size of 1048576 bytes")
            && e.contains("--device cpu"),
        "{e}"
    );
}
