//! Reads golden safetensors files of any dtype (the fixtures hold f32, i64 and u8 tensors).
#![allow(dead_code)]

use safetensors::{Dtype, SafeTensors};

/// A golden file held in memory.
pub struct Golden {
    bytes: Vec<u8>,
}

impl Golden {
    pub fn open(path: &str) -> Self {
        let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{path}: {e}"));
        Golden { bytes }
    }

    fn view(&self, name: &str) -> (Dtype, Vec<usize>, Vec<u8>) {
        let st = SafeTensors::deserialize(&self.bytes).expect("golden file");
        let t = st
            .tensor(name)
            .unwrap_or_else(|_| panic!("golden tensor {name} missing"));
        (t.dtype(), t.shape().to_vec(), t.data().to_vec())
    }

    pub fn shape(&self, name: &str) -> Vec<usize> {
        self.view(name).1
    }

    pub fn has(&self, name: &str) -> bool {
        SafeTensors::deserialize(&self.bytes)
            .map(|st| st.tensor(name).is_ok())
            .unwrap_or(false)
    }

    pub fn f32(&self, name: &str) -> Vec<f32> {
        let (d, _, b) = self.view(name);
        assert_eq!(d, Dtype::F32, "{name}");
        b.chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect()
    }

    pub fn i64(&self, name: &str) -> Vec<i64> {
        let (d, _, b) = self.view(name);
        assert_eq!(d, Dtype::I64, "{name}");
        b.chunks_exact(8)
            .map(|c| i64::from_le_bytes(c.try_into().unwrap()))
            .collect()
    }

    pub fn u8(&self, name: &str) -> Vec<u8> {
        let (d, _, b) = self.view(name);
        assert_eq!(d, Dtype::U8, "{name}");
        b
    }
}

pub fn golden_f32(g: &Golden, name: &str) -> Vec<f32> {
    g.f32(name)
}

pub fn golden_u8(g: &Golden, name: &str) -> Vec<u8> {
    g.u8(name)
}

/// Max |a − b|, lengths must match.
pub fn max_abs(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "length mismatch");
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}
