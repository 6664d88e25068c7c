//! The trainer's one CSV writer (metrics.csv, compare.csv): rows are serde records, the
//! header comes from their field names, and the file is written atomically.

use std::path::Path;

use serde::Serialize;

use crate::error::{Result, TrainError};

/// Writes `rows` (header first) to `path` as CSV, atomically.
///
/// # Errors
/// A serialisation or write error naming `path`.
pub fn write_csv<T: Serialize>(path: &Path, rows: &[T]) -> Result<()> {
    let csv_err = |e: csv::Error| TrainError::file(path, format!("CSV: {e}"));
    let mut writer = csv::Writer::from_writer(Vec::new());
    for row in rows {
        writer.serialize(row).map_err(csv_err)?;
    }
    let bytes = writer
        .into_inner()
        .map_err(|e| TrainError::file(path, format!("CSV: {e}")))?;
    Ok(atomic_file::write(path, &bytes)?)
}
