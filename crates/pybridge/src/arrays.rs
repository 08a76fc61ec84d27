//! numpy arguments: each is checked once (type, dtype, rank, shape), named in the error, and
//! copied once into Rust memory (C-contiguous arrays straight from their buffer, others through
//! numpy's strided copy first); results go back as arrays that own their Rust buffer (no copy).

use crate::errors::{raise, Kind};
use numpy::{
    Element, IntoPyArray, PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyString};

/// `obj` as a numpy array (lists and tuples converted by `numpy.asarray`); a `str` or `bytes`
/// where an array belongs is a type error naming `what`.
fn as_ndarray<'py>(obj: &Bound<'py, PyAny>, what: &str) -> PyResult<Bound<'py, PyUntypedArray>> {
    if obj.is_instance_of::<PyString>() || obj.is_instance_of::<PyBytes>() {
        return Err(raise(
            Kind::InputType,
            format!("{what} must be a numpy array, got {}", type_name(obj)),
        ));
    }
    if let Ok(arr) = obj.cast::<PyUntypedArray>() {
        return Ok(arr.clone());
    }
    let np = obj.py().import("numpy")?;
    let converted = np.call_method1("asarray", (obj,)).map_err(|_| {
        raise(
            Kind::InputType,
            format!("{what} must be a numpy array, got {}", type_name(obj)),
        )
    })?;
    converted
        .cast_into::<PyUntypedArray>()
        .map_err(|_| raise(Kind::InputType, format!("{what} must be a numpy array")))
}

fn type_name(obj: &Bound<'_, PyAny>) -> String {
    obj.get_type()
        .name()
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "an unknown type".into())
}

fn dtype_str(arr: &Bound<'_, PyUntypedArray>) -> String {
    arr.dtype()
        .str()
        .map(|s| s.to_string())
        .unwrap_or_else(|_| "?".into())
}

/// The array's values in C order, copied once into a Rust vector: straight from the buffer when
/// it is C-contiguous, else through `numpy.ascontiguousarray` (numpy's own strided copy; a
/// Fortran-ordered or sliced array is never read in memory order).
fn values<T: Element + Copy>(arr: &Bound<'_, PyArrayDyn<T>>) -> PyResult<Vec<T>> {
    if arr.is_c_contiguous() {
        return Ok(arr.readonly().as_slice()?.to_vec());
    }
    let np = arr.py().import("numpy")?;
    let contiguous = np.call_method1("ascontiguousarray", (arr,))?;
    let contiguous = contiguous.cast::<PyArrayDyn<T>>()?;
    Ok(contiguous.readonly().as_slice()?.to_vec())
}

/// A float array (float32, or float64/float16 cast to float32) of rank `rank`: (shape, values).
pub fn float_array(
    obj: &Bound<'_, PyAny>,
    what: &str,
    rank: usize,
) -> PyResult<(Vec<usize>, Vec<f32>)> {
    let arr = as_ndarray(obj, what)?;
    let kind = arr.dtype().kind();
    if kind != b'f' {
        return Err(raise(
            Kind::InputType,
            format!(
                "{what} must be a float array (float32 or float64), got dtype {}",
                dtype_str(&arr)
            ),
        ));
    }
    if arr.ndim() != rank {
        return Err(raise(
            Kind::Input,
            format!(
                "{what} must have {rank} dimension(s), got shape {:?}",
                arr.shape()
            ),
        ));
    }
    let shape = arr.shape().to_vec();
    let values = match arr.cast::<PyArrayDyn<f32>>() {
        Ok(a) => values(a)?,
        Err(_) => {
            let cast = arr.call_method1("astype", ("float32",))?;
            values(cast.cast::<PyArrayDyn<f32>>()?)?
        }
    };
    Ok((shape, values))
}

/// An 8-bit RGB image [H, W, 3]: (height, width, interleaved bytes).
pub fn rgb_image(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<(usize, usize, Vec<u8>)> {
    let arr = as_ndarray(obj, what)?;
    if !arr.dtype().is_equiv_to(&numpy::dtype::<u8>(obj.py())) {
        return Err(raise(
            Kind::InputType,
            format!(
                "{what} must be a uint8 RGB array [H, W, 3], got dtype {} (convert with \
                 (x * 255).clip(0, 255).astype(np.uint8) if it holds floats in [0, 1])",
                dtype_str(&arr)
            ),
        ));
    }
    let shape = arr.shape().to_vec();
    match shape[..] {
        [h, w, 3] if h > 0 && w > 0 => {
            let data = values(arr.cast::<PyArrayDyn<u8>>()?)?;
            Ok((h, w, data))
        }
        [_, _, c] => Err(raise(
            Kind::Input,
            format!("{what} must be RGB [H, W, 3], got {c} channels (shape {shape:?}); drop alpha with x[..., :3]"),
        )),
        _ => Err(raise(
            Kind::Input,
            format!("{what} must be an image [H, W, 3], got shape {shape:?}"),
        )),
    }
}

/// Integer token ids (any integer dtype, or a list of ints), each ≥ 0.
pub fn token_ids(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<Vec<u32>> {
    let arr = as_ndarray(obj, what)?;
    let kind = arr.dtype().kind();
    if arr.len() == 0 && arr.ndim() == 1 {
        // `numpy.asarray([])` is float64: an empty list is an empty id list, refused downstream
        // with its own message.
        return Ok(Vec::new());
    }
    if kind != b'i' && kind != b'u' {
        return Err(raise(
            Kind::InputType,
            format!(
                "{what} must be integer token ids, got dtype {}",
                dtype_str(&arr)
            ),
        ));
    }
    if arr.ndim() != 1 {
        return Err(raise(
            Kind::Input,
            format!("{what} must be 1-D, got shape {:?}", arr.shape()),
        ));
    }
    let cast = arr.call_method1("astype", ("int64",))?;
    let ids = values(cast.cast::<PyArrayDyn<i64>>()?)?;
    ids.iter()
        .map(|&v| {
            u32::try_from(v).map_err(|_| {
                raise(
                    Kind::Input,
                    format!("{what}: token id {v} is not a valid id (0 ≤ id < 2³²)"),
                )
            })
        })
        .collect()
}

/// A float32 array of `shape` owning `data` (no copy).
pub fn to_numpy_f32<'py>(
    py: Python<'py>,
    data: Vec<f32>,
    shape: &[usize],
) -> PyResult<Bound<'py, PyAny>> {
    Ok(data.into_pyarray(py).reshape(shape.to_vec())?.into_any())
}

/// An int64 array of `shape` owning `data` (no copy).
pub fn to_numpy_i64<'py>(
    py: Python<'py>,
    data: Vec<i64>,
    shape: &[usize],
) -> PyResult<Bound<'py, PyAny>> {
    Ok(data.into_pyarray(py).reshape(shape.to_vec())?.into_any())
}

/// A `dict` argument, or a type error naming `what`.
pub fn dict<'py>(obj: &Bound<'py, PyAny>, what: &str) -> PyResult<Bound<'py, pyo3::types::PyDict>> {
    obj.cast::<pyo3::types::PyDict>().cloned().map_err(|_| {
        raise(
            Kind::InputType,
            format!(
                "{what} must be a dict of camera name → uint8 array [H, W, 3], got {}",
                type_name(obj)
            ),
        )
    })
}

/// A `str` argument, or a type error naming `what`.
pub fn text(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<String> {
    obj.extract::<String>().map_err(|_| {
        raise(
            Kind::InputType,
            format!("{what} must be a str, got {}", type_name(obj)),
        )
    })
}

/// An optional seed: a non-negative integer below 2⁶⁴.
pub fn seed(obj: Option<&Bound<'_, PyAny>>) -> PyResult<Option<u64>> {
    let Some(obj) = obj else { return Ok(None) };
    let value: i128 = obj.extract().map_err(|_| {
        raise(
            Kind::InputType,
            format!("seed must be an int, got {}", type_name(obj)),
        )
    })?;
    u64::try_from(value).map(Some).map_err(|_| {
        raise(
            Kind::Input,
            format!("seed must be a non-negative integer below 2^64, got {value}"),
        )
    })
}
