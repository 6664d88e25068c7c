//! The static library for Cortex-M, as C firmware links it: built for
//! `thumbv7em-none-eabihf` (M4F/M7) and `thumbv6m-none-eabi` (M0/M0+) with the Debian
//! toolchain the board images use (`xtask/src/embedded.rs`: `/usr/bin/cargo` and
//! `/usr/bin/rustc` from `rustc-web`/`cargo-web`, `-Zbuild-std` from `rust-web-src`,
//! `RUSTC_BOOTSTRAP=1`), then linked whole by `ld.lld --gc-sections` from its six entry
//! points, with nothing else: the link must resolve every symbol (the library needs no C
//! library, not even `memcpy`), and the image must hold no panic machinery at all, so no
//! call from C can reach a panic, `subsume_policy_init` (the blob parser) included.
//!
//! Variants: the workspace release profile, int8 only, and int8 only in the size-first
//! profile the README recommends (`SIZE_FIRST`).
//!
//! Ignored by default (each target is a `-Zbuild-std` build of a minute or two);
//! `cargo xtask test` runs it where the toolchain is installed:
//! `cargo test -p policy-core-ffi --test thumb -- --ignored`

use std::path::{Path, PathBuf};
use std::process::Command;

const SYSTEM_RUSTC: &str = "/usr/bin/rustc";
const SYSTEM_CARGO: &str = "/usr/bin/cargo";
const EXPORTS: [&str; 6] = [
    "subsume_policy_size",
    "subsume_policy_align",
    "subsume_policy_init",
    "subsume_policy_reset",
    "subsume_policy_step",
    "subsume_status_name",
];

fn target_dir() -> PathBuf {
    Path::new(env!("CARGO_TARGET_TMPDIR"))
        .parent()
        .expect("CARGO_TARGET_TMPDIR is <target>/tmp")
        .join("embedded")
        .join("policy-core-ffi")
}

/// The size-first profile the README recommends: `opt-level = "s"`, LTO, one codegen
/// unit, but policy-core at 2 (at "s" the postcard f32 read that policy-core's header
/// decoding instantiates keeps a slice-length check, a panic path; the board crate meets
/// the same in `firmware`, `firmware/boards/mps2/Cargo.toml`).
const SIZE_FIRST: [&str; 8] = [
    "--config",
    "profile.release.opt-level=\"s\"",
    "--config",
    "profile.release.lto=true",
    "--config",
    "profile.release.codegen-units=1",
    "--config",
    "profile.release.package.policy-core.opt-level=2",
];

/// What to build: the workspace release profile with every feature, or int8 only
/// (`--no-default-features`), or int8 only in the size-first profile.
#[derive(Clone, Copy, PartialEq)]
enum Variant {
    Default,
    Int8,
    Int8SizeFirst,
}

impl Variant {
    fn tag(self) -> &'static str {
        match self {
            Variant::Default => "",
            Variant::Int8 => "-int8",
            Variant::Int8SizeFirst => "-int8-size-first",
        }
    }
}

/// `libsubsume_policy.a` for `triple`, release, with the panic handler, as `variant`
/// says. Copied beside the target directory under its own name.
fn build(triple: &str, variant: Variant) -> PathBuf {
    assert!(
        Path::new(SYSTEM_RUSTC).is_file() && Path::new(SYSTEM_CARGO).is_file(),
        "the Cortex-M toolchain is missing: cargo xtask setup --embedded (as root)"
    );
    let dir = target_dir();
    let mut cmd = Command::new(SYSTEM_CARGO);
    cmd.args([
        "build",
        "--quiet",
        "--offline",
        "--release",
        "-p",
        "policy-core-ffi",
    ])
    .args(["--lib", "--target", triple, "-Zbuild-std=core"]);
    if variant != Variant::Default {
        cmd.args(["--no-default-features"]);
    }
    if variant == Variant::Int8SizeFirst {
        cmd.args(SIZE_FIRST);
    }
    let status = cmd
        .args(["--features", "panic-handler"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .env("RUSTC", SYSTEM_RUSTC)
        .env("RUSTC_BOOTSTRAP", "1")
        .env("CARGO_TARGET_DIR", &dir)
        .env_remove("RUSTUP_TOOLCHAIN")
        .env_remove("CARGO")
        .env_remove("RUSTFLAGS")
        .env_remove("CARGO_ENCODED_RUSTFLAGS")
        .status()
        .unwrap_or_else(|e| panic!("cannot run {SYSTEM_CARGO}: {e}"));
    assert!(status.success(), "{triple} build failed: {status}");
    let lib = dir.join(triple).join("release").join("libsubsume_policy.a");
    // Keep each variant's archive: the next build overwrites the uplifted one.
    let kept = dir.join(format!("libsubsume_policy-{triple}{}.a", variant.tag()));
    std::fs::copy(&lib, &kept).unwrap();
    kept
}

/// Links `lib` alone from its entry points; returns the image's symbol table.
fn link_whole(lib: &Path) -> String {
    let elf = lib.with_extension("elf");
    let mut cmd = Command::new("ld.lld");
    cmd.args(["-m", "armelf", "--gc-sections", "--no-undefined"])
        .args(["-e", EXPORTS[4]]);
    for e in EXPORTS {
        cmd.args(["-u", e]);
    }
    let out = cmd
        .arg(lib)
        .arg("-o")
        .arg(&elf)
        .output()
        .expect("cannot run ld.lld");
    assert!(
        out.status.success(),
        "ld.lld {}:\n{}",
        lib.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    let nm = Command::new("nm")
        .args(["-C", "--print-size"])
        .arg(&elf)
        .output()
        .expect("cannot run nm");
    assert!(nm.status.success());
    String::from_utf8(nm.stdout).unwrap()
}

fn check(triple: &str, variant: Variant) {
    let lib = build(triple, variant);
    let symbols = link_whole(&lib);
    for e in EXPORTS {
        assert!(
            symbols.lines().any(|l| l.ends_with(&format!(" T {e}"))),
            "{triple}: {e} is not exported:\n{symbols}"
        );
    }
    let panicky: Vec<&str> = symbols
        .lines()
        .filter(|l| {
            let l = l.to_ascii_lowercase();
            l.contains("panic") || l.contains("rust_begin_unwind")
        })
        .collect();
    assert!(
        panicky.is_empty(),
        "{triple}: a panic path is reachable from the C interface:\n{}",
        panicky.join("\n")
    );
    if variant != Variant::Default {
        assert!(
            !symbols.contains("F32K"),
            "{triple}: the int8-only library links the f32 engine"
        );
    } else {
        assert!(symbols.contains("F32K"), "{triple}: no f32 engine");
    }
    println!("{triple}{}: linked, no panic path", variant.tag());
}

#[test]
#[ignore = "needs the Debian Cortex-M toolchain; run by cargo xtask test"]
fn staticlib_links_for_cortex_m_without_a_panic_path() {
    check("thumbv7em-none-eabihf", Variant::Default);
    check("thumbv7em-none-eabihf", Variant::Int8);
    check("thumbv7em-none-eabihf", Variant::Int8SizeFirst);
    check("thumbv6m-none-eabi", Variant::Default);
}
