//! Where the extension module finds libmujoco at run time.
//!
//! The workspace's `.cargo/config.toml` gives binaries `$ORIGIN`-relative rpaths into
//! `.deps/mujoco/lib`, which do not fit a Python extension (it lives in a site-packages
//! directory). The module therefore gets two run paths of its own, on its link line only
//! (no `RUSTFLAGS`, so the workspace's dependencies are not rebuilt for it):
//! - the absolute `MUJOCO_DYNAMIC_LINK_DIR` the build linked against (set by the workspace's
//!   cargo config to the provisioned `.deps/mujoco/lib`): an editable or local install
//!   finds the same libmujoco it was built with;
//! - `$ORIGIN`: a wheel that carries libmujoco beside `_native` (as `maturin build
//!   --auditwheel repair` bundles it) finds its own copy.
fn main() {
    println!("cargo:rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if let Some(dir) = std::env::var_os("MUJOCO_DYNAMIC_LINK_DIR") {
        let dir = std::path::Path::new(&dir);
        let dir = dir.canonicalize().unwrap_or_else(|_| dir.to_path_buf());
        println!("cargo:rustc-link-arg-cdylib=-Wl,-rpath,{}", dir.display());
    }
    println!("cargo:rustc-link-arg-cdylib=-Wl,-rpath,$ORIGIN");
}
