//! The small op families on every compiled backend against plain f64 formulas: unary maps,
//! broadcast binaries, LayerNorm / L2 / gated RMS norms, dtype casts, row gathers and scatters,
//! permutes, slices and concatenations (f32, bf16 and i64 data).

mod common;

use common::{assert_close, for_each_backend, Rng};
use internvla_model::{DType, Device, Tensor};

fn t(data: Vec<f32>, shape: &[usize], device: &Device) -> Tensor {
    common::tensor(data, shape, device)
}

fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

for_each_backend! {
    /// Every unary map against its formula in f64.
    fn unary_ops(device, budget) budget { cpu: 2e-6, wgpu: 2e-6 } {
        let mut rng = Rng::new(21);
        let x: Vec<f32> = (0..1000).map(|_| rng.uniform(-12.0, 12.0)).collect();
        let xt = t(x.clone(), &[10, 100], device);
        type Case = (&'static str, fn(&Tensor) -> Tensor, fn(f64) -> f64);
        let cases: [Case; 7] = [
            ("silu", |t| t.silu().unwrap(), |x| x * sigmoid(x)),
            ("sigmoid", |t| t.sigmoid().unwrap(), sigmoid),
            ("neg", |t| t.neg().unwrap(), |x| -x),
            ("gelu_tanh", |t| t.gelu_tanh().unwrap(), |x| {
                0.5 * x * (1.0 + (0.797_884_560_8 * (x + 0.044715 * x * x * x)).tanh())
            }),
            ("gelu_erf", |t| t.gelu_erf().unwrap(), |x| {
                0.5 * x * (1.0 + libm::erf(x / std::f64::consts::SQRT_2))
            }),
            ("softplus", |t| t.softplus().unwrap(), |x| if x > 20.0 { x } else { x.exp().ln_1p() }),
            ("affine", |t| t.affine(0.5, -2.0).unwrap(), |x| x * 0.5 - 2.0),
        ];
        for (name, op, want) in cases {
            let got = op(&xt).to_vec_f32().unwrap();
            let want: Vec<f32> = x.iter().map(|&v| want(v as f64) as f32).collect();
            assert_close(name, &got, &want, budget);
        }
        // exp: relative, its values span e^±12.
        let got = xt.exp().unwrap().to_vec_f32().unwrap();
        for (g, &v) in got.iter().zip(&x) {
            let w = (v as f64).exp();
            assert!(((*g as f64 - w) / w).abs() < 1e-6, "exp({v}) = {g} vs {w}");
        }
    }
}

for_each_backend! {
    /// add and mul, same shape and with the right operand repeating over leading dims.
    fn binary_broadcast(device, budget) budget { cpu: 0.0, wgpu: 0.0 } {
        let mut rng = Rng::new(22);
        let a = rng.vec(4 * 3 * 5, 1.0);
        let b = rng.vec(3 * 5, 1.0);
        let at = t(a.clone(), &[4, 3, 5], device);
        for (shape, bv) in [(vec![4, 3, 5], rng.vec(60, 1.0)), (vec![3, 5], b.clone())] {
            let bt = t(bv.clone(), &shape, device);
            let sum = at.add(&bt).unwrap().to_vec_f32().unwrap();
            let prod = at.mul(&bt).unwrap().to_vec_f32().unwrap();
            let n = bv.len();
            let want_sum: Vec<f32> = (0..60).map(|i| a[i] + bv[i % n]).collect();
            let want_prod: Vec<f32> = (0..60).map(|i| a[i] * bv[i % n]).collect();
            assert_close("add", &sum, &want_sum, budget);
            assert_close("mul", &prod, &want_prod, budget);
        }
    }
}

for_each_backend! {
    /// LayerNorm, L2 norm and the gated RMS norm (rows longer than a workgroup, too).
    fn norms(device, budget) budget { cpu: 1e-5, wgpu: 1e-5 } {
        let mut rng = Rng::new(23);
        for &(rows, n) in &[(3, 24), (2, 700)] {
            let x = rng.vec(rows * n, 2.0);
            let w = rng.vec(n, 1.0);
            let b = rng.vec(n, 1.0);
            let gate = rng.vec(rows * n, 2.0);
            let xt = t(x.clone(), &[rows, n], device);
            let (wt, bt) = (t(w.clone(), &[n], device), t(b.clone(), &[n], device));
            let mut ln = vec![0.0; rows * n];
            let mut l2 = vec![0.0; rows * n];
            let mut gated = vec![0.0; rows * n];
            for r in 0..rows {
                let row: Vec<f64> = x[r * n..(r + 1) * n].iter().map(|&v| v as f64).collect();
                let mean = row.iter().sum::<f64>() / n as f64;
                let var = row.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64;
                let ss: f64 = row.iter().map(|v| v * v).sum();
                for i in 0..n {
                    let o = r * n + i;
                    ln[o] = ((row[i] - mean) / (var + 1e-5).sqrt() * w[i] as f64 + b[i] as f64) as f32;
                    l2[o] = (row[i] / (ss + 1e-6).sqrt()) as f32;
                    let g = gate[o] as f64;
                    gated[o] = (row[i] / (ss / n as f64 + 1e-6).sqrt() * w[i] as f64 * g * sigmoid(g)) as f32;
                }
            }
            let got = xt.layer_norm(&wt, &bt, 1e-5).unwrap().to_vec_f32().unwrap();
            assert_close(&format!("layer_norm {rows}x{n}"), &got, &ln, budget);
            let got = xt.l2_norm(1e-6).unwrap().to_vec_f32().unwrap();
            assert_close(&format!("l2_norm {rows}x{n}"), &got, &l2, budget);
            let got = xt
                .gated_rms_norm(&t(gate.clone(), &[rows, n], device), &wt, 1e-6)
                .unwrap()
                .to_vec_f32()
                .unwrap();
            assert_close(&format!("gated_rms_norm {rows}x{n}"), &got, &gated, budget);
        }
    }
}

for_each_backend! {
    /// f32 → bf16 rounds to nearest even, bf16 → f32 widens exactly, i64 → f32 keeps small ids.
    fn casts(device) {
        let x = vec![1.0f32, -2.5, 3.25, 1e-3, 65504.0, -0.0, 1.5, 7.0];
        let bf = t(x.clone(), &[8], device).to_dtype(DType::BF16).unwrap();
        assert_eq!(bf.dtype(), DType::BF16);
        let want: Vec<f32> = x.iter().map(|&v| half::bf16::from_f32(v).to_f32()).collect();
        assert_eq!(bf.to_vec_f32().unwrap(), want);
        let odd = Tensor::from_bf16(
            x[..5].iter().map(|&v| half::bf16::from_f32(v)).collect(),
            vec![5],
            device,
        )
        .unwrap();
        assert_eq!(odd.to_dtype(DType::F32).unwrap().to_vec_f32().unwrap(), want[..5].to_vec());
        let ids = Tensor::from_i64(vec![0, 5, -3, 1 << 20, -(1 << 23)], vec![5], device).unwrap();
        assert_eq!(ids.to_vec_i64().unwrap(), vec![0, 5, -3, 1 << 20, -(1 << 23)]);
        assert_eq!(
            ids.to_vec_f32().unwrap(),
            vec![0.0, 5.0, -3.0, (1 << 20) as f32, -((1 << 23) as f32)]
        );
        assert_eq!(Tensor::zeros([3, 2], device).unwrap().to_vec_f32().unwrap(), vec![0.0; 6]);
    }
}

for_each_backend! {
    /// Embedding lookups from f32 and bf16 tables, and row scatters.
    fn gathers_and_scatters(device) {
        let mut rng = Rng::new(24);
        let (rows, width) = (11, 6);
        let table = rng.vec(rows * width, 1.0);
        let ids = [3u32, 0, 10, 3];
        let want: Vec<f32> = ids
            .iter()
            .flat_map(|&i| table[i as usize * width..(i as usize + 1) * width].to_vec())
            .collect();
        let got = t(table.clone(), &[rows, width], device).embedding(&ids).unwrap();
        assert_eq!(got.to_vec_f32().unwrap(), want);
        let table16: Vec<half::bf16> = table.iter().map(|&v| half::bf16::from_f32(v)).collect();
        let got = Tensor::from_bf16(table16.clone(), vec![rows, width], device)
            .unwrap()
            .embedding(&ids)
            .unwrap();
        let want16: Vec<f32> = ids
            .iter()
            .flat_map(|&i| {
                table16[i as usize * width..(i as usize + 1) * width]
                    .iter()
                    .map(|v| v.to_f32())
                    .collect::<Vec<_>>()
            })
            .collect();
        assert_eq!(got.to_vec_f32().unwrap(), want16);
        let src = rng.vec(2 * width, 1.0);
        let out = t(table.clone(), &[rows, width], device)
            .scatter_rows(&[7, 2], &t(src.clone(), &[2, width], device))
            .unwrap()
            .to_vec_f32()
            .unwrap();
        let mut want = table.clone();
        want[7 * width..8 * width].copy_from_slice(&src[..width]);
        want[2 * width..3 * width].copy_from_slice(&src[width..]);
        assert_eq!(out, want);
    }
}

for_each_backend! {
    /// permute / transpose, narrow and cat on f32, i64 and bf16 data.
    fn data_movement(device) {
        let (a, b, c) = (2, 3, 4);
        let x: Vec<f32> = (0..a * b * c).map(|i| i as f32).collect();
        let xt = t(x.clone(), &[a, b, c], device);
        let p = xt.permute(&[2, 0, 1]).unwrap();
        assert_eq!(p.dims(), &[c, a, b]);
        let got = p.to_vec_f32().unwrap();
        for k in 0..c {
            for i in 0..a {
                for j in 0..b {
                    assert_eq!(got[(k * a + i) * b + j], x[(i * b + j) * c + k]);
                }
            }
        }
        let ids: Vec<i64> = (0..(a * b * c) as i64).map(|v| v - 7).collect();
        let it = Tensor::from_i64(ids.clone(), vec![a, b, c], device).unwrap();
        let got = it.transpose(0, 2).unwrap().to_vec_i64().unwrap();
        assert_eq!(got[1], ids[b * c], "i64 transpose");
        let narrowed = it.narrow(2, 1, 2).unwrap().to_vec_i64().unwrap();
        assert_eq!(&narrowed[..2], &ids[1..3], "i64 narrow");
        let bf: Vec<half::bf16> = x.iter().map(|&v| half::bf16::from_f32(v)).collect();
        let bt = Tensor::from_bf16(bf, vec![a, b, c], device).unwrap();
        assert_eq!(bt.transpose(1, 2).unwrap().to_vec_f32().unwrap(), xt.transpose(1, 2).unwrap().to_vec_f32().unwrap());
        assert_eq!(bt.narrow(2, 1, 3).unwrap().dtype(), DType::BF16);
        let n = xt.narrow(2, 1, 2).unwrap().to_vec_f32().unwrap();
        assert_eq!(&n[..4], &[1.0, 2.0, 5.0, 6.0]);
        let n = xt.narrow(1, 2, 1).unwrap().to_vec_f32().unwrap();
        assert_eq!(n, [8.0, 9.0, 10.0, 11.0, 20.0, 21.0, 22.0, 23.0]);
        let y: Vec<f32> = (0..a * b * 2).map(|i| -(i as f32)).collect();
        let yt = t(y.clone(), &[a, b, 2], device);
        let cat = Tensor::cat(&[&xt, &yt], 2).unwrap();
        assert_eq!(cat.dims(), &[a, b, c + 2]);
        let got = cat.to_vec_f32().unwrap();
        assert_eq!(&got[..6], &[0.0, 1.0, 2.0, 3.0, 0.0, -1.0]);
        assert_eq!(&got[6..12], &[4.0, 5.0, 6.0, 7.0, -2.0, -3.0]);
        let rows = Tensor::cat(&[&xt, &xt], 0).unwrap().to_vec_f32().unwrap();
        assert_eq!(rows, [x.clone(), x.clone()].concat());
        let ids2 = Tensor::cat(&[&it, &it], 0).unwrap().to_vec_i64().unwrap();
        assert_eq!(ids2, [ids.clone(), ids].concat());
    }
}
