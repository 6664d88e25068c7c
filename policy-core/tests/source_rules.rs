//! Rules on the library source that the compiler alone does not enforce.

use std::path::Path;

/// The one file allowed `unsafe` (register-only `asm!`, see its module doc).
const DSP_KERNEL: &str = "src/kernels/dsp.rs";

/// Every `.rs` file under `src/`, as (path relative to the crate, text).
fn sources() -> Vec<(String, String)> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut out = Vec::new();
    let mut dirs = vec![root.join("src")];
    while let Some(dir) = dirs.pop() {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                dirs.push(p);
            } else if p.extension().is_some_and(|x| x == "rs") {
                let rel = p.strip_prefix(root).unwrap().display().to_string();
                out.push((rel, std::fs::read_to_string(&p).unwrap()));
            }
        }
    }
    assert!(out.len() >= 7);
    assert!(out.iter().any(|(p, _)| p == DSP_KERNEL));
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
                if path == DSP_KERNEL && b == "unsafe {" {
                    continue;
                }
                assert!(!line.contains(b), "{path}:{n}: `{b}` in {line}");
            }
        }
    }
}

#[test]
fn the_dsp_kernel_is_the_only_unsafe_code_and_documents_each_block() {
    for (path, src) in sources() {
        let allows = code(&src).any(|(_, l)| l.contains("allow(unsafe_code)"));
        assert_eq!(allows, path == DSP_KERNEL, "{path}: allow(unsafe_code)");
    }
    let src =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join(DSP_KERNEL)).unwrap();
    let lines: Vec<&str> = src.lines().collect();
    let blocks: Vec<usize> = (0..lines.len())
        .filter(|&i| lines[i].contains("unsafe {"))
        .collect();
    assert!(!blocks.is_empty());
    for i in blocks {
        // The comment block right above each `unsafe` starts with `SAFETY:`.
        let comment = lines[..i]
            .iter()
            .rev()
            .take_while(|l| l.trim_start().starts_with("//"))
            .last();
        assert!(
            comment.is_some_and(|l| l.trim_start().starts_with("// SAFETY:")),
            "{DSP_KERNEL}:{}: unsafe block without a SAFETY comment",
            i + 1
        );
        // Register-only: the block declares no memory or stack access and names no load,
        // store or branch.
        let block: String = lines[i..]
            .iter()
            .take_while(|l| l.trim() != "}")
            .map(|l| l.to_lowercase())
            .collect();
        assert!(
            block.contains("nomem") && block.contains("nostack"),
            "{DSP_KERNEL}:{}",
            i + 1
        );
        for op in ["\"ld", "\"st", "\"push", "\"pop", "\"b ", "\"bl", "["] {
            assert!(!block.contains(op), "{DSP_KERNEL}:{}: `{op}` in asm", i + 1);
        }
    }
}

#[test]
fn crate_root_declares_no_std_and_denies_unsafe() {
    let lib =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("src/lib.rs")).unwrap();
    assert!(lib.lines().any(|l| l == "#![no_std]"));
    assert!(lib.lines().any(|l| l == "#![deny(unsafe_code)]"));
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
