//! The workspace's one atomic file write. Every artefact subsume writes (checkpoints, blobs,
//! run records, reports, plots) goes through [`write()`], so a reader sees the old file or
//! the whole new one, and a failed or killed write leaves nothing half-written behind.

use std::io::Write as _;
use std::path::{Path, PathBuf};

/// A write that did not happen; `path` is the file that was to be written.
#[derive(Debug, thiserror::Error)]
#[error("{}: {source}", path.display())]
pub struct Error {
    pub path: PathBuf,
    #[source]
    pub source: std::io::Error,
}

/// Writes `bytes` to `path` through a temporary file in the same directory, synced to disk,
/// then renamed over `path`. The file is readable by others (0644 on Unix), as artefacts
/// are meant to be.
///
/// # Errors
/// [`Error`] naming `path` when the directory is missing or unwritable, or the disk fails;
/// the temporary file is removed in every such case.
pub fn write(path: &Path, bytes: &[u8]) -> Result<(), Error> {
    let fail = |source| Error {
        path: path.to_path_buf(),
        source,
    };
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let mut tmp = tempfile::Builder::new()
        .prefix(".subsume-")
        .tempfile_in(dir)
        .map_err(fail)?;
    tmp.write_all(bytes).map_err(fail)?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt as _;
        let perms = std::fs::Permissions::from_mode(0o644);
        tmp.as_file().set_permissions(perms).map_err(fail)?;
    }
    tmp.as_file().sync_all().map_err(fail)?;
    tmp.persist(path).map_err(|e| fail(e.error))?;
    Ok(())
}

/// The names of the entries of `dir`, sorted: what a writer left there. Tests of every
/// crate that writes through [`write()`] compare it with the files they expect, to show that
/// no temporary file (`.subsume-*`) was left behind.
///
/// # Errors
/// [`Error`] naming `dir` when it cannot be read.
pub fn listing(dir: &Path) -> Result<Vec<String>, Error> {
    let fail = |source| Error {
        path: dir.to_path_buf(),
        source,
    };
    let mut names = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(fail)? {
        names.push(
            entry
                .map_err(fail)?
                .file_name()
                .to_string_lossy()
                .into_owned(),
        );
    }
    names.sort();
    Ok(names)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replaces_the_whole_file_and_leaves_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.json");
        write(&path, b"first, longer content").unwrap();
        write(&path, b"second").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"second");
        assert_eq!(listing(dir.path()).unwrap(), ["a.json"]);
    }

    #[test]
    fn a_missing_directory_is_an_error_naming_the_path_and_writes_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("missing").join("a.json");
        let err = write(&path, b"x").unwrap_err();
        assert_eq!(err.path, path);
        assert!(err.to_string().contains("missing/a.json"), "{err}");
        assert!(listing(dir.path()).unwrap().is_empty());
    }

    #[test]
    fn writing_over_a_directory_fails_and_keeps_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d");
        std::fs::create_dir(&path).unwrap();
        std::fs::write(path.join("inside"), b"kept").unwrap();
        assert!(write(&path, b"x").is_err());
        assert_eq!(std::fs::read(path.join("inside")).unwrap(), b"kept");
        assert_eq!(listing(dir.path()).unwrap(), ["d"]);
    }
}
