//! File I/O with paths in every error, and atomic writes.

use std::io::Write;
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

/// Writes `bytes` to `path` through a temporary file in the same directory, flushed to disk,
/// then renamed over `path`: readers see the old file or the whole new one, and a failure
/// leaves no partial or temporary file behind.
///
/// # Errors
/// [`ExportError::Io`] naming `path`.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ExportError> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let mut tmp = tempfile::Builder::new()
        .prefix(".export-")
        .tempfile_in(dir)
        .map_err(io_err(path))?;
    tmp.write_all(bytes).map_err(io_err(path))?;
    #[cfg(unix)]
    {
        // tempfile creates 0600; a blob or checkpoint is an artefact others read.
        use std::os::unix::fs::PermissionsExt;
        let perms = std::fs::Permissions::from_mode(0o644);
        tmp.as_file().set_permissions(perms).map_err(io_err(path))?;
    }
    tmp.as_file().sync_all().map_err(io_err(path))?;
    tmp.persist(path).map_err(|e| ExportError::Io {
        path: path.to_path_buf(),
        source: e.error,
    })?;
    Ok(())
}
