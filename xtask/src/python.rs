//! The Python package's tests (`python/`): a virtualenv with pinned tools, the Rust
//! reference binary, the extension built and installed with maturin, then pytest.
//!
//! libmujoco is found at run time through the run paths `python/build.rs` gives the
//! extension (the provisioned `.deps/mujoco/lib`, absolute, and `$ORIGIN`); the Fetch
//! model through `SUBSUME_ASSETS_DIR`, which the workspace's cargo config bakes in and
//! which is also exported here.

use std::path::{Path, PathBuf};

/// The tools the tests run with, pinned (installed by name from the package index).
const PINS: [&str; 4] = [
    "maturin==1.16.0",
    "gymnasium==1.4.0",
    "numpy==2.4.6",
    "pytest==9.2.0",
];

/// The interpreter that creates the virtualenv: `SUBSUME_PYTHON`, or `python3`.
fn base_python() -> String {
    std::env::var("SUBSUME_PYTHON").unwrap_or_else(|_| "python3".to_string())
}

fn target_dir(root: &Path) -> PathBuf {
    std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .map(|t| if t.is_absolute() { t } else { root.join(t) })
        .unwrap_or_else(|| root.join("target"))
}

/// Creates `target/python-venv` (once), installs [`PINS`], builds the Rust reference and
/// the extension, and runs `pytest python/tests`.
pub fn test(root: &Path) -> Result<(), String> {
    let target = target_dir(root);
    let venv = target.join("python-venv");
    let bin = venv.join("bin");
    let python = bin.join("python");
    if !python.exists() {
        let base = base_python();
        let venv_arg = venv.to_string_lossy();
        super::run_with_env(Path::new(&base), &["-m", "venv", &venv_arg], &[], root)?;
    }
    let mut pip = vec![
        "-m",
        "pip",
        "install",
        "--quiet",
        "--disable-pip-version-check",
    ];
    pip.extend(PINS);
    super::run_with_env(&python, &pip, &[], root)?;

    // One interpreter for every build of pyo3, so the reference and the extension share
    // their compiled dependencies.
    let pyo3 = [("PYO3_PYTHON", python.as_path())];
    crate::cargo_env(
        root,
        &[
            "build",
            "--quiet",
            "-p",
            "subsume-py",
            "--example",
            "reference",
        ],
        &[("PYO3_PYTHON", &python.to_string_lossy())],
    )?;
    let path = std::env::var_os("PATH").unwrap_or_default();
    let mut paths = vec![bin.clone()];
    paths.extend(std::env::split_paths(&path));
    let path = std::env::join_paths(paths).map_err(|e| format!("PATH: {e}"))?;
    let path = PathBuf::from(path);
    let venv_env = [
        ("VIRTUAL_ENV", venv.as_path()),
        ("PATH", path.as_path()),
        pyo3[0],
    ];
    super::run_with_env(
        &bin.join("maturin"),
        &["develop", "--quiet", "--manifest-path", "python/Cargo.toml"],
        &venv_env,
        root,
    )?;
    let reference = target.join("debug").join("examples").join("reference");
    let assets = root.join(".deps").join("fetch-assets");
    super::run_with_env(
        &python,
        &["-m", "pytest", "-q", "python/tests"],
        &[
            ("SUBSUME_REFERENCE", reference.as_path()),
            ("SUBSUME_ASSETS_DIR", assets.as_path()),
        ],
        root,
    )
}
