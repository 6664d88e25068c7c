//! `cargo xtask setup`: provision MuJoCo 3.17.0 and the Fetch model from pinned wheels.
//!
//! Both come from the Python package registry through pip, with the platform and Python
//! version pinned so the local interpreter's version does not matter. Each wheel is checked
//! against a pinned sha256 before anything is extracted. Extraction goes to a temporary
//! directory that is renamed into place, and a stamp file is written last, so an interrupted
//! run never leaves a half-provisioned `.deps/` that looks complete.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

/// One pinned wheel.
struct Wheel {
    requirement: &'static str,
    file_name: &'static str,
    sha256: &'static str,
}

const MUJOCO_WHEEL: Wheel = Wheel {
    requirement: "mujoco==3.17.0",
    file_name: "mujoco-3.17.0-cp311-cp311-manylinux_2_27_x86_64.manylinux_2_28_x86_64.whl",
    sha256: "d66928d86a2d1b601bbaa4dc11db50214d17d5301bb8afd84721313b67ff0874",
};

const FETCH_WHEEL: Wheel = Wheel {
    requirement: "gymnasium-robotics==1.4.2",
    file_name: "gymnasium_robotics-1.4.2-py3-none-any.whl",
    sha256: "a1743530431cb377e6b3b956d284bc96436fc68bac1648ef205054c178e7dc4b",
};

/// Written last; its content names what was provisioned, so a change of pins re-provisions.
const STAMP: &str = "provisioned";

const OVERRIDE_HINT: &str = "To use an existing MuJoCo 3.17.0 instead, export \
MUJOCO_DYNAMIC_LINK_DIR=/abs/path/to/mujoco-3.17.0/lib (the directory holding libmujoco.so) \
and add it to LD_LIBRARY_PATH; the Fetch model is still taken from the gymnasium-robotics wheel.";

/// Provisions `.deps/` under `root` and returns its path. A second run does no network work.
pub fn run(root: &Path) -> Result<PathBuf, String> {
    println!(
        "xtask: setup: MuJoCo 3.17.0 and the Fetch model into .deps/ (from their pinned \
         wheels, sha256-checked; every crate that simulates needs them), and the Debian EGL \
         packages offscreen rendering needs (installed only as root; rendering alone needs \
         them)"
    );
    crate::render::ensure_offscreen();
    let deps = root.join(".deps");
    let stamp_text = format!("{}\n{}\n", MUJOCO_WHEEL.sha256, FETCH_WHEEL.sha256);
    let stamp = deps.join(STAMP);
    let provisioned_dirs_exist =
        deps.join("mujoco/lib/libmujoco.so").exists() && deps.join("fetch-assets/fetch").is_dir();
    if provisioned_dirs_exist && fs::read_to_string(&stamp).ok().as_deref() == Some(&stamp_text) {
        println!("xtask: setup: .deps/ is up to date");
        return Ok(deps);
    }
    fs::create_dir_all(&deps).map_err(|e| format!("cannot create {}: {e}", deps.display()))?;
    let _ = fs::remove_file(&stamp);

    let wheels = deps.join("wheels");
    let mujoco = fetch_wheel(&wheels, &MUJOCO_WHEEL)?;
    let fetch = fetch_wheel(&wheels, &FETCH_WHEEL)?;

    install_dir(&deps, "mujoco", |tmp| {
        unzip(
            &mujoco,
            tmp,
            &["mujoco/libmujoco.so.3.17.0", "mujoco/include/*"],
        )?;
        let lib = tmp.join("lib");
        fs::create_dir_all(&lib).map_err(io_err(&lib))?;
        let so = lib.join("libmujoco.so.3.17.0");
        fs::rename(tmp.join("mujoco/libmujoco.so.3.17.0"), &so).map_err(io_err(&so))?;
        std::os::unix::fs::symlink("libmujoco.so.3.17.0", lib.join("libmujoco.so"))
            .map_err(io_err(&lib))?;
        let include = tmp.join("include");
        fs::rename(tmp.join("mujoco/include"), &include).map_err(io_err(&include))?;
        fs::remove_dir_all(tmp.join("mujoco")).map_err(io_err(tmp))
    })?;

    install_dir(&deps, "fetch-assets", |tmp| {
        let assets = "gymnasium_robotics/envs/assets";
        unzip(
            &fetch,
            tmp,
            &[
                &format!("{assets}/fetch/*"),
                &format!("{assets}/stls/fetch/*"),
                &format!("{assets}/textures/block.png"),
                &format!("{assets}/LICENSE.md"),
                "gymnasium_robotics-1.4.2.dist-info/licenses/LICENSE",
            ],
        )?;
        for part in ["fetch", "stls", "textures", "LICENSE.md"] {
            let to = tmp.join(part);
            fs::rename(tmp.join(assets).join(part), &to).map_err(io_err(&to))?;
        }
        let licence = tmp.join("LICENSE-gymnasium-robotics");
        fs::rename(
            tmp.join("gymnasium_robotics-1.4.2.dist-info/licenses/LICENSE"),
            &licence,
        )
        .map_err(io_err(&licence))?;
        fs::remove_dir_all(tmp.join("gymnasium_robotics")).map_err(io_err(tmp))?;
        fs::remove_dir_all(tmp.join("gymnasium_robotics-1.4.2.dist-info")).map_err(io_err(tmp))
    })?;

    fs::write(&stamp, stamp_text).map_err(io_err(&stamp))?;
    println!(
        "xtask: setup: MuJoCo 3.17.0 and the Fetch model are in {}",
        deps.display()
    );
    Ok(deps)
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> String + '_ {
    move |e| format!("{}: {e}", path.display())
}

/// Downloads `wheel` into `dir` unless a copy with the pinned hash is already there.
fn fetch_wheel(dir: &Path, wheel: &Wheel) -> Result<PathBuf, String> {
    let path = dir.join(wheel.file_name);
    if path.exists() && sha256(&path)? == wheel.sha256 {
        return Ok(path);
    }
    fs::create_dir_all(dir).map_err(io_err(dir))?;
    let _ = fs::remove_file(&path);
    println!("xtask: setup: downloading {}", wheel.requirement);
    let output = Command::new("python3")
        .args(["-m", "pip", "download", "--no-deps", "--only-binary=:all:"])
        .args([
            "--platform",
            "manylinux_2_28_x86_64",
            "--python-version",
            "3.11",
        ])
        .args(["--implementation", "cp", "--abi", "cp311", "--abi", "none"])
        .args(["--disable-pip-version-check", "--quiet", "--dest"])
        .arg(dir)
        .arg(wheel.requirement)
        .output()
        .map_err(|e| {
            format!("cannot run `python3 -m pip` ({e}); install Python 3 with pip. {OVERRIDE_HINT}")
        })?;
    if !output.status.success() {
        let stderr = String::from_utf8_lossy(&output.stderr);
        let why = if stderr.contains("No module named pip") {
            "pip is not installed for python3".to_string()
        } else {
            format!("the package registry could not be reached or refused the request:\n{stderr}")
        };
        return Err(format!(
            "downloading {} failed: {why}\n{OVERRIDE_HINT}",
            wheel.requirement
        ));
    }
    if !path.exists() {
        return Err(format!(
            "pip did not produce {} (the pinned wheel for {}); {OVERRIDE_HINT}",
            wheel.file_name, wheel.requirement
        ));
    }
    let got = sha256(&path)?;
    if got != wheel.sha256 {
        let _ = fs::remove_file(&path);
        return Err(format!(
            "sha256 mismatch for {}: expected {}, got {got}; the file was removed. {OVERRIDE_HINT}",
            wheel.file_name, wheel.sha256
        ));
    }
    Ok(path)
}

/// sha256 of a file, computed by Python's hashlib (Python is required for pip anyway).
fn sha256(path: &Path) -> Result<String, String> {
    let output = Command::new("python3")
        .args([
            "-c",
            "import hashlib,sys;print(hashlib.sha256(open(sys.argv[1],'rb').read()).hexdigest())",
        ])
        .arg(path)
        .output()
        .map_err(|e| format!("cannot run python3 to hash {}: {e}", path.display()))?;
    if !output.status.success() {
        return Err(format!("hashing {} failed", path.display()));
    }
    Ok(String::from_utf8_lossy(&output.stdout).trim().to_string())
}

/// Extracts the members of `wheel` matching the glob `patterns` (fnmatch) under `to`.
fn unzip(wheel: &Path, to: &Path, patterns: &[&str]) -> Result<(), String> {
    const SCRIPT: &str = "import fnmatch,sys,zipfile\n\
z=zipfile.ZipFile(sys.argv[1]);pats=sys.argv[3:]\n\
names=[n for n in z.namelist() if any(fnmatch.fnmatch(n,p) for p in pats)]\n\
missing=[p for p in pats if not any(fnmatch.fnmatch(n,p) for n in names)]\n\
if missing: sys.exit('missing in wheel: '+', '.join(missing))\n\
z.extractall(sys.argv[2],names)\n";
    let output = Command::new("python3")
        .args(["-c", SCRIPT])
        .arg(wheel)
        .arg(to)
        .args(patterns)
        .output()
        .map_err(|e| format!("cannot run python3 to unpack {}: {e}", wheel.display()))?;
    if output.status.success() {
        Ok(())
    } else {
        Err(format!(
            "unpacking {} failed: {}",
            wheel.display(),
            String::from_utf8_lossy(&output.stderr).trim()
        ))
    }
}

/// Builds `deps/<name>` in a temporary sibling and renames it into place.
fn install_dir(
    deps: &Path,
    name: &str,
    fill: impl FnOnce(&Path) -> Result<(), String>,
) -> Result<(), String> {
    let tmp = deps.join(format!(".{name}.partial"));
    let _ = fs::remove_dir_all(&tmp);
    fs::create_dir_all(&tmp).map_err(io_err(&tmp))?;
    if let Err(e) = fill(&tmp) {
        let _ = fs::remove_dir_all(&tmp);
        return Err(e);
    }
    let dest = deps.join(name);
    let _ = fs::remove_dir_all(&dest);
    fs::rename(&tmp, &dest).map_err(io_err(&dest))
}
