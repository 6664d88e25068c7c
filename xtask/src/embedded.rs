//! Cortex-M: the Debian toolchain (system rustc/cargo 1.96, the standard library source
//! for `-Zbuild-std`, lld, QEMU), the board images of `firmware/boards/mps2`, and the
//! figures measured on the target: footprint from the ELF section headers, peak stack and
//! instruction counts from the measurement image under QEMU (`-icount shift=0`, SysTick).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Debian packages that provide the embedded toolchain.
/// (`rustc-web` does not include `/usr/bin/cargo`; `cargo-web` does.)
pub const PACKAGES: [&str; 5] = [
    "rustc-web",
    "cargo-web",
    "rust-web-src",
    "lld",
    "qemu-system-arm",
];
const SYSTEM_RUSTC: &str = "/usr/bin/rustc";
const SYSTEM_CARGO: &str = "/usr/bin/cargo";
const RUST_SRC: &str = "/usr/lib/rustlib/src/rust/library/core/Cargo.toml";
const BOARD_CRATE: &str = "firmware/boards/mps2";
/// Profile override of the f32 images (see [`build`]).
pub const F32_OPT_LEVEL: &str = "profile.release.package.policy-core.opt-level=3";

mod boards {
    include!("../../firmware/boards/mps2/boards.rs");
}
pub use boards::{BOARDS, Board};

/// The board called `name`.
fn board(name: &str) -> Result<&'static Board, String> {
    BOARDS
        .iter()
        .find(|b| b.name == name)
        .ok_or_else(|| format!("unknown board `{name}`"))
}

/// `cargo xtask test`'s part: builds the M4 and M7 link images (panic-never; on the M4
/// also the images behind the state estimator, so that its panic-freedom in the whole
/// firmware is checked at link time too), checks their int8 kernel against the portable
/// one on the target, and runs the QEMU tests (handshake on both, closed-loop parity and
/// bit-exactness on the M4). Skipped
/// with a warning where the toolchain is missing and cannot be installed (not root).
///
/// # Errors
/// Setup, a build or a test failed.
pub fn test(root: &Path) -> Result<(), String> {
    if !available(root) {
        eprintln!(
            "xtask: warning: skipping the Cortex-M checks: run as root: {}",
            install_line()
        );
        return Ok(());
    }
    setup(root)?;
    let blob = Path::new("policy-core/tests/data/deployed-int8.blob");
    for name in ["mps2-an386", "mps2-an500"] {
        let board = board(name)?;
        build(root, board, blob, "", Image::Int8)?;
        check_kernel(board, &image(root, name, "", true))?;
    }
    build(
        root,
        board("mps2-an386")?,
        blob,
        "-estimator",
        Image::Estimator,
    )?;
    crate::cargo(
        root,
        &[
            "test",
            "-p",
            "sim-harness",
            "--test",
            "qemu_board",
            "--",
            "--ignored",
        ],
    )
}

/// Runs the measurement image and requires its int8 kernel (the dual-MAC DSP kernel on
/// the M4 and M7) to match the portable kernel bit for bit (`src/kernel.rs` of the board
/// crate).
fn check_kernel(board: &Board, bench: &Path) -> Result<(), String> {
    let m = measure(board, bench)?;
    match m.get("kernel_mismatches") {
        Some(0) => {
            println!(
                "xtask: [{}] int8 kernel bit-identical to the portable kernel",
                board.name
            );
            Ok(())
        }
        Some(n) => Err(format!(
            "{}: {n} int8 kernel outputs differ from the portable kernel",
            board.name
        )),
        None => Err(format!(
            "{}: the measurement image reported no kernel check",
            board.name
        )),
    }
}

/// The M4 link image with the demo's freshly trained `blob` in flash, at
/// `target/embedded/mps2-an386-demo.elf`.
///
/// # Errors
/// Setup or the build failed.
pub fn demo_image(root: &Path, blob: &Path) -> Result<PathBuf, String> {
    setup(root)?;
    let board = board("mps2-an386")?;
    build(root, board, blob, "-demo", Image::Int8)?;
    Ok(image(root, board.name, "-demo", false))
}

fn first_line(program: &str, args: &[&str]) -> Option<String> {
    let out = Command::new(program).args(args).output().ok()?;
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    let line = text.lines().next()?.trim().to_string();
    (out.status.success() && !line.is_empty()).then_some(line)
}

/// `(major, minor)` of a `rustc 1.96.0 (…)` / `cargo 1.96.0 (…)` version line.
fn version_of(line: &str) -> Option<(u32, u32)> {
    let mut parts = line.split_whitespace().nth(1)?.split('.');
    Some((parts.next()?.parse().ok()?, parts.next()?.parse().ok()?))
}

/// The workspace's `rust-version` (the oldest rustc that builds the board crate).
fn rust_version(root: &Path) -> Result<(u32, u32), String> {
    let path = root.join("Cargo.toml");
    let text = std::fs::read_to_string(&path)
        .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    text.lines()
        .find_map(|l| l.trim().strip_prefix("rust-version = \""))
        .and_then(|v| version_of(&format!("rustc {}", v.trim_end_matches('"'))))
        .ok_or_else(|| format!("{} has no workspace rust-version", path.display()))
}

/// The commands that install the toolchain, for a user who is not root.
fn install_line() -> String {
    format!(
        "apt-get update && apt-get install -y {}",
        PACKAGES.join(" ")
    )
}

/// Whether `program --version` runs and is at least `min`.
fn new_enough(program: &str, min: (u32, u32)) -> bool {
    first_line(program, &["--version"])
        .and_then(|l| version_of(&l))
        .is_some_and(|v| v >= min)
}

/// What is missing of the embedded toolchain; the system rustc and cargo count as missing
/// when older than `min` (an image whose package lists are stale installs an old
/// `rustc-web`, which cannot build the workspace).
fn missing(min: (u32, u32)) -> Vec<&'static str> {
    let mut missing = Vec::new();
    if !new_enough(SYSTEM_RUSTC, min) {
        missing.push("rustc-web");
    }
    if !new_enough(SYSTEM_CARGO, min) {
        missing.push("cargo-web");
    }
    if !Path::new(RUST_SRC).is_file() {
        missing.push("rust-web-src");
    }
    if first_line("ld.lld", &["--version"]).is_none() {
        missing.push("lld");
    }
    if first_line("qemu-system-arm", &["--version"]).is_none() {
        missing.push("qemu-system-arm");
    }
    missing
}

fn apt(args: &[&str]) -> Result<(), String> {
    let shown = format!("apt-get {}", args.join(" "));
    println!("xtask: {shown}");
    crate::run_checked(
        Command::new("apt-get")
            .args(args)
            .env("DEBIAN_FRONTEND", "noninteractive"),
        "apt-get",
        &shown,
    )
}

/// Makes sure the embedded toolchain is installed (as root: with apt-get; otherwise the
/// error names the exact command) and records the versions found in
/// `.deps/embedded.json`.
///
/// # Errors
/// Packages missing and not installable, or the record cannot be written.
pub fn setup(root: &Path) -> Result<(), String> {
    let min = rust_version(root)?;
    let need = missing(min);
    if !need.is_empty() {
        let line = install_line();
        if !crate::is_root() {
            return Err(format!(
                "the Cortex-M toolchain (rustc {}.{} or newer) is missing or too old ({}); \
                 run as root: {line}",
                min.0,
                min.1,
                need.join(", ")
            ));
        }
        println!(
            "xtask: setup: installing {} (Debian packages: the system rustc that builds \
             `core` for Cortex-M, the linker and QEMU's boards) for the board images",
            PACKAGES.join(" ")
        );
        // Update first: with stale package lists apt installs an old rustc-web.
        apt(&["update", "-q"])?;
        let mut install = vec!["install", "-y", "--no-install-recommends"];
        install.extend(PACKAGES);
        apt(&install)?;
        let still = missing(min);
        if !still.is_empty() {
            return Err(format!(
                "still missing or older than rustc {}.{} after {line}: {} (found: {})",
                min.0,
                min.1,
                still.join(", "),
                first_line(SYSTEM_RUSTC, &["--version"]).unwrap_or_else(|| "no rustc".into())
            ));
        }
    }
    let version = |p: &str| first_line(p, &["--version"]).unwrap_or_default();
    let record = format!(
        "{{\n  \"rustc\": \"{}\",\n  \"cargo\": \"{}\",\n  \"ld.lld\": \"{}\",\n  \"qemu\": \"{}\"\n}}\n",
        version(SYSTEM_RUSTC),
        version(SYSTEM_CARGO),
        version("ld.lld"),
        version("qemu-system-arm"),
    );
    let path = root.join(".deps").join("embedded.json");
    atomic_file::write(&path, record.as_bytes()).map_err(|e| format!("{e}"))?;
    println!(
        "xtask: setup: Cortex-M toolchain: {}",
        version(SYSTEM_RUSTC)
    );
    Ok(())
}

/// Whether the embedded toolchain is there or can be installed here.
fn available(root: &Path) -> bool {
    crate::is_root() || rust_version(root).is_ok_and(|min| missing(min).is_empty())
}

/// Where the images of `board` go: `target/embedded/<board><tag>.elf` (link image) and
/// `…-bench.elf` (measurement image).
pub fn image(root: &Path, board: &str, tag: &str, bench: bool) -> PathBuf {
    let suffix = if bench { "-bench" } else { "" };
    root.join("target")
        .join("embedded")
        .join(format!("{board}{tag}{suffix}.elf"))
}

/// Which images [`build`] makes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Image {
    /// The deployed int8 link image and the int8 measurement image.
    Int8,
    /// policy-core's f32 engine linked in (needed for an f32 blob; the int8 images leave
    /// it out): the f32 link and measurement images.
    F32,
    /// The int8 link and measurement images behind policy-core's state estimator (board
    /// feature `estimator`: `Firmware::with_estimator(policy, REALISTIC_CUBE)`).
    Estimator,
}

/// Builds the board crate for `board` with `blob` in flash and `panic-never` (the link
/// fails if any panic path survives), and copies the images to [`image`]`(…, tag, …)`.
///
/// # Errors
/// The build failed or its output is missing.
pub fn build(
    root: &Path,
    board: &Board,
    blob: &Path,
    tag: &str,
    kind: Image,
) -> Result<(), String> {
    let f32 = kind == Image::F32;
    let target_dir = root.join("target").join("embedded").join(board.name);
    let flags = format!(
        "-C linker=ld.lld -C linker-flavor=ld.lld -C link-arg=-Tlink.x -C target-cpu={}",
        board.cpu
    );
    let mut args = vec![
        "build",
        "--release",
        "--quiet",
        "-Zbuild-std=core,compiler_builtins",
        "-Zbuild-std-features=compiler-builtins-mem",
        "--target",
        board.triple,
        "--features",
        match kind {
            Image::Int8 => "panic-never",
            Image::F32 => "panic-never,f32",
            Image::Estimator => "panic-never,estimator",
        },
        "--bin",
        "bench",
    ];
    if board.link {
        args.extend(["--bin", "subsume-board"]);
    }
    if f32 {
        // The deployed (int8) images build policy-core at opt-level "s" (the board crate's
        // profile); the f32 engine's kernels need loop unrolling to be comparable, so its
        // measurement image is built at 3.
        args.extend(["--config", F32_OPT_LEVEL]);
    }
    println!(
        "xtask: [{}] {SYSTEM_CARGO} {} (blob {})",
        board.name,
        args.join(" "),
        blob.display()
    );
    let status = Command::new(SYSTEM_CARGO)
        .args(&args)
        .current_dir(root.join(BOARD_CRATE))
        .env("RUSTC", SYSTEM_RUSTC)
        .env("RUSTC_BOOTSTRAP", "1")
        .env("RUSTFLAGS", flags)
        .env("CARGO_TARGET_DIR", &target_dir)
        .env("SUBSUME_BLOB", root.join(blob))
        .env_remove("RUSTUP_TOOLCHAIN")
        .env_remove("CARGO")
        .status()
        .map_err(|e| format!("cannot run {SYSTEM_CARGO}: {e}"))?;
    if !status.success() {
        return Err(format!(
            "board build for {} failed with {status}",
            board.name
        ));
    }
    let out = target_dir.join(board.triple).join("release");
    let mut copies = vec![("bench", true)];
    if board.link {
        copies.push(("subsume-board", false));
    }
    for (bin, bench) in copies {
        let to = image(root, board.name, tag, bench);
        std::fs::copy(out.join(bin), &to).map_err(|e| {
            format!(
                "cannot copy {} to {}: {e}",
                out.join(bin).display(),
                to.display()
            )
        })?;
    }
    Ok(())
}

/// Runs the measurement image under QEMU with `-icount shift=0`; returns its `key value`
/// lines.
///
/// # Errors
/// QEMU cannot start, runs longer than two minutes, or the image exits non-zero.
pub fn measure(board: &Board, elf: &Path) -> Result<BTreeMap<String, u64>, String> {
    let mut child = Command::new("qemu-system-arm")
        .args(["-machine", board.machine, "-cpu", board.cpu])
        .args(["-nodefaults", "-display", "none", "-monitor", "none"])
        .args(["-serial", "null", "-icount", "shift=0"])
        .args(["-semihosting-config", "enable=on,target=native", "-kernel"])
        .arg(elf)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| format!("cannot start qemu-system-arm: {e}"))?;
    let t0 = Instant::now();
    while matches!(child.try_wait(), Ok(None)) && t0.elapsed() < Duration::from_secs(120) {
        std::thread::sleep(Duration::from_millis(20));
    }
    if matches!(child.try_wait(), Ok(None)) {
        let _ = child.kill();
        let _ = child.wait();
        return Err(format!(
            "{}: measurement image hung (killed after 120 s)",
            board.name
        ));
    }
    let out = child
        .wait_with_output()
        .map_err(|e| format!("qemu-system-arm: {e}"))?;
    let text =
        String::from_utf8_lossy(&out.stderr).into_owned() + &String::from_utf8_lossy(&out.stdout);
    if !out.status.success() {
        return Err(format!(
            "{}: measurement image failed ({}): {text}",
            board.name, out.status
        ));
    }
    Ok(text
        .lines()
        .filter_map(|l| {
            let (k, v) = l.split_once(' ')?;
            Some((k.to_string(), v.trim().parse().ok()?))
        })
        .collect())
}

/// Section sizes of a 32-bit little-endian ELF file, by name.
///
/// # Errors
/// The file cannot be read or is not such an ELF.
pub fn sections(elf: &Path) -> Result<BTreeMap<String, u64>, String> {
    let bytes = std::fs::read(elf).map_err(|e| format!("{}: {e}", elf.display()))?;
    let bad = || format!("{}: not a 32-bit little-endian ELF", elf.display());
    let u16_at = |o: usize| -> Option<u64> {
        Some(u64::from(u16::from_le_bytes(
            bytes.get(o..o + 2)?.try_into().ok()?,
        )))
    };
    let u32_at = |o: usize| -> Option<u64> {
        Some(u64::from(u32::from_le_bytes(
            bytes.get(o..o + 4)?.try_into().ok()?,
        )))
    };
    if bytes.get(..6) != Some(&[0x7f, b'E', b'L', b'F', 1, 1][..]) {
        return Err(bad());
    }
    let shoff = u32_at(0x20).ok_or_else(bad)? as usize;
    let shentsize = u16_at(0x2e).ok_or_else(bad)? as usize;
    let shnum = u16_at(0x30).ok_or_else(bad)? as usize;
    let shstrndx = u16_at(0x32).ok_or_else(bad)? as usize;
    let header = |i: usize| shoff + i * shentsize;
    let strtab = u32_at(header(shstrndx) + 16).ok_or_else(bad)? as usize;
    let mut out = BTreeMap::new();
    for i in 0..shnum {
        let h = header(i);
        let name_at = strtab + u32_at(h).ok_or_else(bad)? as usize;
        let name = bytes.get(name_at..).ok_or_else(bad)?;
        let end = name.iter().position(|&b| b == 0).ok_or_else(bad)?;
        let name = String::from_utf8_lossy(&name[..end]).into_owned();
        let size = u32_at(h + 20).ok_or_else(bad)?;
        if !name.is_empty() {
            out.insert(name, size);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_old_system_rustc_is_told_apart_from_a_new_one() {
        let old = "rustc 1.85.0 (4d91de4e4 2025-02-17) (built from a source tarball)";
        assert_eq!(version_of(old), Some((1, 85)));
        assert!(version_of(old) < Some((1, 95)));
        assert_eq!(version_of("cargo 1.96.0"), Some((1, 96)));
        assert_eq!(version_of("rustc"), None);
        assert_eq!(version_of("rustc one.two"), None);
    }

    #[test]
    fn the_minimum_is_the_workspace_rust_version() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let text = std::fs::read_to_string(root.join("Cargo.toml")).unwrap();
        let (major, minor) = rust_version(&root).unwrap();
        assert!(text.contains(&format!("rust-version = \"{major}.{minor}\"")));
    }
}
