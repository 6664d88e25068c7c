//! The committed header is what cbindgen makes of the sources with the committed
//! `cbindgen.toml`: regenerated in memory, compared byte for byte.
//!
//! After an intended change to the C interface:
//! `SUBSUME_BLESS=1 cargo test -p policy-core-ffi --test header`

use std::path::Path;

fn generate() -> String {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    let config = cbindgen::Config::from_file(dir.join("cbindgen.toml"))
        .unwrap_or_else(|e| panic!("cbindgen.toml: {e}"));
    let bindings = cbindgen::Builder::new()
        .with_config(config)
        .with_src(dir.join("src/lib.rs"))
        .with_src(dir.join("src/status.rs"))
        .generate()
        .unwrap_or_else(|e| panic!("cbindgen: {e}"));
    let mut out = Vec::new();
    bindings.write(&mut out);
    String::from_utf8(out).expect("cbindgen writes UTF-8")
}

#[test]
fn committed_header_is_the_generated_one() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    let committed_path = dir.join("include/subsume_policy.h");
    let generated = generate();
    if std::env::var_os("SUBSUME_BLESS").is_some() {
        std::fs::write(&committed_path, &generated).unwrap();
        return;
    }
    let committed = std::fs::read_to_string(&committed_path).unwrap_or_default();
    if committed != generated {
        let fresh = Path::new(env!("CARGO_TARGET_TMPDIR")).join("subsume_policy.h");
        std::fs::write(&fresh, &generated).unwrap();
        panic!(
            "include/subsume_policy.h is not what cbindgen generates from the sources.\n\
             See the difference:  diff -u {} {}\n\
             If the change is intended:  SUBSUME_BLESS=1 cargo test -p policy-core-ffi --test header",
            committed_path.display(),
            fresh.display()
        );
    }
}
