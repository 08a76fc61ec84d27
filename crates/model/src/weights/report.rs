//! The strict load report: everything that does not match between a checkpoint and the model
//! that reads it, listed at once so one run shows every problem.

/// Differences between a checkpoint and the tensors a model asked for.
#[derive(Clone, Debug, Default)]
pub struct LoadReport {
    /// Tensors the model needs that the checkpoint lacks, with the expected shape.
    pub missing: Vec<(String, Vec<usize>)>,
    /// Checkpoint tensors nothing asked for (and not allow-listed).
    pub unexpected: Vec<String>,
    /// Checkpoint tensors that were ignored because an allow-list pattern matched.
    pub ignored: Vec<String>,
    /// (name, expected shape, found shape).
    pub mis_shaped: Vec<(String, Vec<usize>, Vec<usize>)>,
    /// (name, expected dtype family, found dtype).
    pub wrong_dtype: Vec<(String, String, String)>,
    /// Names the model read (including aliases resolved), for `inspect`.
    pub loaded: usize,
}

impl LoadReport {
    /// True when nothing is missing, unexpected, mis-shaped or wrongly typed.
    pub fn is_clean(&self) -> bool {
        self.missing.is_empty()
            && self.unexpected.is_empty()
            && self.mis_shaped.is_empty()
            && self.wrong_dtype.is_empty()
    }
}

impl std::fmt::Display for LoadReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        const SHOW: usize = 20;
        let list = |f: &mut std::fmt::Formatter<'_>,
                    title: &str,
                    items: Vec<String>|
         -> std::fmt::Result {
            if items.is_empty() {
                return Ok(());
            }
            writeln!(f, "  {title} ({}):", items.len())?;
            for it in items.iter().take(SHOW) {
                writeln!(f, "    {it}")?;
            }
            if items.len() > SHOW {
                writeln!(f, "    … and {} more", items.len() - SHOW)?;
            }
            Ok(())
        };
        writeln!(f, "  loaded: {} tensors", self.loaded)?;
        list(
            f,
            "missing",
            self.missing
                .iter()
                .map(|(n, s)| format!("{n} (expected shape {s:?})"))
                .collect(),
        )?;
        list(
            f,
            "mis-shaped",
            self.mis_shaped
                .iter()
                .map(|(n, e, g)| format!("{n}: expected {e:?}, found {g:?}"))
                .collect(),
        )?;
        list(
            f,
            "wrong dtype",
            self.wrong_dtype
                .iter()
                .map(|(n, e, g)| format!("{n}: expected {e}, found {g}"))
                .collect(),
        )?;
        list(f, "unexpected", self.unexpected.clone())?;
        list(f, "ignored (allow-listed)", self.ignored.clone())?;
        Ok(())
    }
}
