//! Offscreen rendering support: the Debian packages MuJoCo's EGL renderer needs at run time
//! (checked, and installed when running as root), and the demo's GIF. Rendering is optional:
//! everything else works without it, so a failure here is a warning, never an error.

use std::path::Path;
use std::process::Command;

/// The run-time libraries of offscreen rendering: EGL (glvnd), Mesa's EGL vendor library,
/// its DRI/llvmpipe software driver, and GBM.
pub const PACKAGES: [&str; 4] = ["libegl1", "libegl-mesa0", "libgl1-mesa-dri", "libgbm1"];

/// Checks the packages and installs the missing ones when running as root on Debian;
/// otherwise prints the exact command. Never fails: rendering is optional.
pub fn ensure_offscreen() {
    let Some(missing) = missing_packages() else {
        println!(
            "xtask: setup: not a dpkg system; offscreen rendering needs EGL and Mesa \
             (Debian: {})",
            PACKAGES.join(" ")
        );
        return;
    };
    if missing.is_empty() {
        println!(
            "xtask: setup: offscreen rendering packages present ({})",
            PACKAGES.join(" ")
        );
        return;
    }
    let install = format!(
        "apt-get update && apt-get install -y --no-install-recommends {}",
        missing.join(" ")
    );
    if is_root() {
        println!(
            "xtask: setup: installing {} for offscreen rendering",
            missing.join(" ")
        );
        let ok = Command::new("sh")
            .args(["-c", &install])
            .env("DEBIAN_FRONTEND", "noninteractive")
            .status()
            .is_ok_and(|s| s.success());
        if ok && missing_packages().is_some_and(|m| m.is_empty()) {
            return;
        }
        println!("xtask: setup: warning: `{install}` failed; rendering stays unavailable");
    } else {
        println!(
            "xtask: setup: warning: offscreen rendering needs {}; install them with\n  sudo sh -c '{install}'\n\
             (everything but `sim-harness render` and `trainer eval --render` works without them)",
            missing.join(" ")
        );
    }
}

/// The packages of [`PACKAGES`] that dpkg does not report installed, or `None` without dpkg.
fn missing_packages() -> Option<Vec<&'static str>> {
    let output = Command::new("dpkg-query")
        .args(["-W", "-f=${Package} ${db:Status-Status}\\n"])
        .args(PACKAGES)
        .output()
        .ok()?;
    let text = String::from_utf8_lossy(&output.stdout);
    let installed = |p: &str| {
        text.lines().any(|l| {
            let mut parts = l.split_whitespace();
            let name = parts.next().unwrap_or("");
            (name == p || name.starts_with(&format!("{p}:"))) && parts.next() == Some("installed")
        })
    };
    Some(PACKAGES.into_iter().filter(|p| !installed(p)).collect())
}

fn is_root() -> bool {
    Command::new("id")
        .arg("-u")
        .output()
        .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).trim() == "0")
}

/// The demo's GIF: three episodes of the demo's int8 blob at 480 × 360. A failure (no EGL
/// here) is reported and the demo goes on.
pub fn demo_gif(harness: &Path, blob: &str, out: &str, root: &Path) {
    let args = [
        "render",
        "--blob",
        blob,
        "--episodes",
        "3",
        "--seed",
        "7",
        "--width",
        "480",
        "--height",
        "360",
        "--out",
        out,
    ];
    println!("xtask: {} {}", harness.display(), args.join(" "));
    let ok = Command::new(harness)
        .args(args)
        .current_dir(root)
        .status()
        .is_ok_and(|s| s.success());
    if !ok {
        println!(
            "xtask: demo: warning: rendering failed (see above); the demo goes on without {out}"
        );
    }
}
