//! Reading a run's CSV files: columns by header name, numbers with the line in the error.

use std::path::Path;

use crate::error::{io_err, ExperimentError, Result};

pub(crate) fn csv_err(path: &Path, line: usize, reason: impl Into<String>) -> ExperimentError {
    ExperimentError::Csv {
        path: path.to_path_buf(),
        line,
        reason: reason.into(),
    }
}

/// Columns of a CSV by header name.
pub(crate) fn read_csv(path: &Path, want: &[&str]) -> Result<Vec<Vec<String>>> {
    let text = read_text(path)?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .ok_or_else(|| csv_err(path, 1, "empty file"))?
        .split(',')
        .collect();
    let idx: Vec<usize> = want
        .iter()
        .map(|w| {
            header
                .iter()
                .position(|h| h == w)
                .ok_or_else(|| csv_err(path, 1, format!("no column `{w}`")))
        })
        .collect::<Result<_>>()?;
    let mut rows = Vec::new();
    for (i, l) in lines.enumerate() {
        if l.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = l.split(',').collect();
        if f.len() != header.len() {
            return Err(csv_err(
                path,
                i + 2,
                format!("{} fields, header has {}", f.len(), header.len()),
            ));
        }
        rows.push(idx.iter().map(|&k| f[k].to_string()).collect());
    }
    Ok(rows)
}

pub(crate) fn num<T: std::str::FromStr>(path: &Path, line: usize, s: &str) -> Result<T> {
    s.parse()
        .map_err(|_| csv_err(path, line, format!("`{s}` is not a number")))
}

/// Whether a CSV file's header names `column`.
pub(crate) fn has_column(path: &Path, column: &str) -> Result<bool> {
    Ok(read_text(path)?
        .lines()
        .next()
        .is_some_and(|h| h.split(',').any(|c| c == column)))
}

/// Reads a file as text with the path in the error.
pub(crate) fn read_text(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(io_err(path))
}
