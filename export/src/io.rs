//! File I/O with paths in every error, and atomic writes.

use std::path::Path;

use crate::ExportError;

pub(crate) fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> ExportError + '_ {
    move |source| ExportError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Reads a whole file.
///
/// # Errors
/// [`ExportError::Io`] naming `path`.
pub fn read(path: &Path) -> Result<Vec<u8>, ExportError> {
    std::fs::read(path).map_err(io_err(path))
}

/// Writes `bytes` to `path` atomically ([`atomic_file::write`], the workspace's one
/// atomic write).
///
/// # Errors
/// [`ExportError::Io`] naming `path`.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ExportError> {
    atomic_file::write(path, bytes).map_err(|e| ExportError::Io {
        path: e.path,
        source: e.source,
    })
}
