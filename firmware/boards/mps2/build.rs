//! Picks the memory map (`memory.x` for cortex-m-rt's `link.x`) and the policy blob linked
//! into flash.
//!
//! - `SUBSUME_BLOB`: path of the blob (default: the demo's deployed int8 blob,
//!   `policy-core/tests/data/deployed-int8.blob`). Relative paths are taken from the
//!   workspace root.
//! - The memory map follows the target: `thumbv6m-*` is the micro:bit (nRF51), everything
//!   else an MPS2 image (AN385 / AN386 / AN500 share one map).

use std::path::{Path, PathBuf};

fn main() {
    let manifest = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").unwrap_or_default());
    let root = manifest.join("../../..");
    let out = PathBuf::from(std::env::var_os("OUT_DIR").unwrap_or_default());
    let target = std::env::var("TARGET").unwrap_or_default();

    let memory = if target.starts_with("thumbv6m") {
        "memory-microbit.x"
    } else {
        "memory-mps2.x"
    };
    copy(&manifest.join(memory), &out.join("memory.x"));
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rerun-if-changed={memory}");

    let blob = std::env::var_os("SUBSUME_BLOB")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("policy-core/tests/data/deployed-int8.blob"));
    let blob = if blob.is_absolute() { blob } else { root.join(blob) };
    if !blob.is_file() {
        panic!("SUBSUME_BLOB: no blob at {}", blob.display());
    }
    // The image embeds the blob with include_bytes!; copying it into OUT_DIR keeps the
    // path free of characters a string literal would need escaped.
    copy(&blob, &out.join("policy.blob"));
    println!("cargo:rerun-if-env-changed=SUBSUME_BLOB");
    println!("cargo:rerun-if-changed={}", blob.display());
}

fn copy(from: &Path, to: &Path) {
    if let Err(e) = std::fs::copy(from, to) {
        panic!("cannot copy {} to {}: {e}", from.display(), to.display());
    }
}
