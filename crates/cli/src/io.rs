//! Array files in and out: `.npy` (via npyz) and `.safetensors`. Outputs are written to a
//! temporary file beside the target and renamed, so a failed run never leaves half a file.

use anyhow::{bail, Context, Result};
use npyz::WriterBuilder;
use std::io::Write;
use std::path::Path;

/// Parses a comma-separated list ("1, 2,3"; empty items skipped); `bad(item)` is the error for an
/// item that does not parse.
pub fn parse_comma_list<T>(s: &str, bad: impl Fn(&str) -> String) -> Result<Vec<T>>
where
    T: std::str::FromStr,
    T::Err: std::error::Error + Send + Sync + 'static,
{
    s.split(',')
        .map(str::trim)
        .filter(|t| !t.is_empty())
        .map(|t| t.parse::<T>().with_context(|| bad(t)))
        .collect()
}

/// One named array to write.
pub enum Array<'a> {
    /// f32 data with its shape.
    F32(&'a [f32], Vec<usize>),
    /// i64 data with its shape.
    I64(&'a [i64], Vec<usize>),
}

/// Writes `bytes` to `path` atomically (temp file in the same directory, then rename).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .with_context(|| format!("output path {} has no file name", path.display()))?;
    let tmp = dir.join(format!(
        ".{}.tmp-{}",
        name.to_string_lossy(),
        std::process::id()
    ));
    let result = (|| -> Result<()> {
        let mut f = std::fs::File::create(&tmp)
            .with_context(|| format!("cannot create {}", tmp.display()))?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
            .with_context(|| format!("cannot move the output into {}", path.display()))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// `.npy` bytes of one f32 array (C order).
pub fn npy_f32_bytes(data: &[f32], shape: &[usize]) -> Result<Vec<u8>> {
    let mut buf = Vec::new();
    {
        let shape_u64: Vec<u64> = shape.iter().map(|&d| d as u64).collect();
        let mut w = npyz::WriteOptions::<f32>::new()
            .default_dtype()
            .shape(&shape_u64)
            .writer(&mut buf)
            .begin_nd()?;
        w.extend(data.iter().copied())?;
        w.finish()?;
    }
    Ok(buf)
}

/// `.npy` bytes of one f64 array (C order).
pub fn npy_f64_bytes(data: &[f64], shape: &[usize]) -> Result<Vec<u8>> {
    let mut buf = Vec::new();
    {
        let shape_u64: Vec<u64> = shape.iter().map(|&d| d as u64).collect();
        let mut w = npyz::WriteOptions::<f64>::new()
            .default_dtype()
            .shape(&shape_u64)
            .writer(&mut buf)
            .begin_nd()?;
        w.extend(data.iter().copied())?;
        w.finish()?;
    }
    Ok(buf)
}

/// Text to `out` (atomically) or to stdout.
pub fn write_output(out: Option<&Path>, text: &str) -> Result<()> {
    match out {
        Some(path) => write_atomic(path, text.as_bytes()),
        None => std::io::stdout()
            .write_all(text.as_bytes())
            .context("writing stdout"),
    }
}

/// `.safetensors` bytes of named arrays.
pub fn safetensors_bytes(arrays: &[(&str, Array<'_>)]) -> Result<Vec<u8>> {
    use safetensors::tensor::TensorView;
    let raw: Vec<(String, safetensors::Dtype, Vec<usize>, Vec<u8>)> = arrays
        .iter()
        .map(|(name, a)| match a {
            Array::F32(d, s) => (
                name.to_string(),
                safetensors::Dtype::F32,
                s.clone(),
                d.iter().flat_map(|v| v.to_le_bytes()).collect(),
            ),
            Array::I64(d, s) => (
                name.to_string(),
                safetensors::Dtype::I64,
                s.clone(),
                d.iter().flat_map(|v| v.to_le_bytes()).collect(),
            ),
        })
        .collect();
    let views = raw
        .iter()
        .map(|(n, dt, s, b)| Ok((n.clone(), TensorView::new(*dt, s.clone(), b)?)))
        .collect::<Result<Vec<_>>>()?;
    Ok(safetensors::serialize(views, None)?)
}

/// Writes the arrays to `path`: `.safetensors` keeps all of them; `.npy` takes exactly the f32
/// array named `primary`.
pub fn write_arrays(path: &Path, primary: &str, arrays: &[(&str, Array<'_>)]) -> Result<()> {
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
    let bytes = match ext {
        "safetensors" => safetensors_bytes(arrays)?,
        "npy" => match arrays.iter().find(|(n, _)| *n == primary) {
            Some((_, Array::F32(d, s))) => npy_f32_bytes(d, s)?,
            _ => bail!("no f32 array named {primary} to write as .npy"),
        },
        _ => bail!("output {} must end in .npy or .safetensors", path.display()),
    };
    write_atomic(path, &bytes)
}

/// Reads a float `.npy` (float32 or float64, either byte order, C order) as f64 with its shape.
pub fn read_npy_f64(path: &Path) -> Result<(Vec<usize>, Vec<f64>)> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let npy = npyz::NpyFile::new(&bytes[..])
        .with_context(|| format!("{} is not a .npy file", path.display()))?;
    if npy.order() != npyz::Order::C {
        bail!(
            "{}: Fortran-ordered arrays are not supported; save with np.ascontiguousarray",
            path.display()
        );
    }
    let shape: Vec<usize> = npy.shape().iter().map(|&d| d as usize).collect();
    let descr = npy.dtype().descr();
    let values: Vec<f64> = match descr
        .trim_matches('\'')
        .trim_start_matches(['<', '>', '|', '='])
    {
        "f4" => npy.into_vec::<f32>()?.into_iter().map(f64::from).collect(),
        "f8" => npy.into_vec::<f64>()?,
        _ => bail!("{}: dtype {descr} is not float32/float64", path.display()),
    };
    Ok((shape, values))
}
