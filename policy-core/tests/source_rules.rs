//! Rules on the library source that the compiler alone does not enforce.

use std::path::Path;

fn sources() -> Vec<(String, String)> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "rs") {
            out.push((
                p.display().to_string(),
                std::fs::read_to_string(&p).unwrap(),
            ));
        }
    }
    assert!(out.len() >= 5);
    out
}

/// Code lines (comments dropped) before the file's `#[cfg(test)]` module.
fn code(src: &str) -> impl Iterator<Item = (usize, &str)> {
    src.lines()
        .enumerate()
        .take_while(|(_, l)| !l.trim_start().starts_with("#[cfg(test)]"))
        .map(|(i, l)| (i + 1, l.split("//").next().unwrap_or("")))
}

#[test]
fn no_f64_on_the_inference_path() {
    // Single-precision FPUs would emulate doubles in software.
    for (path, src) in sources() {
        for (n, line) in code(&src) {
            assert!(!line.contains("f64"), "{path}:{n}: {line}");
        }
    }
}

#[test]
fn library_code_has_no_panicking_shortcuts_std_or_alloc() {
    let banned = [
        ".unwrap()",
        ".expect(",
        "panic!(",
        "unreachable!(",
        "todo!(",
        "unimplemented!(",
        "std::",
        "alloc::",
        "unsafe {",
        "unsafe fn",
        "unsafe impl",
    ];
    for (path, src) in sources() {
        for (n, line) in code(&src) {
            for b in banned {
                assert!(!line.contains(b), "{path}:{n}: `{b}` in {line}");
            }
        }
    }
}

#[test]
fn crate_root_declares_no_std_and_forbids_unsafe() {
    let lib =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("src/lib.rs")).unwrap();
    assert!(lib.lines().any(|l| l == "#![no_std]"));
    assert!(lib.lines().any(|l| l == "#![forbid(unsafe_code)]"));
    assert!(!lib.contains("extern crate alloc"));
}

#[test]
fn dependencies_are_the_four_allowed() {
    let toml =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("Cargo.toml")).unwrap();
    let deps = toml
        .split("[dependencies]")
        .nth(1)
        .unwrap()
        .split("\n[")
        .next()
        .unwrap();
    let names: Vec<&str> = deps
        .lines()
        .filter_map(|l| l.split([' ', '=', '.']).next())
        .filter(|n| !n.is_empty())
        .collect();
    assert_eq!(names, ["libm", "serde", "postcard", "heapless"]);
}
