//! The C interface from C: `tests/c/host_test.c`, compiled with the system `cc` against
//! `include/subsume_policy.h` and the static library, checks every refusal from C, then
//! steps policy-core's golden blobs on a command stream; its output must be, line for
//! line and bit for bit, what policy-core's `Policy::step` gives in Rust.
//!
//! Where the static library comes from: `cargo test` builds this crate's `staticlib`
//! too, but only under a hashed name in `deps/`, and which of several hashes belongs to
//! this run is not knowable from here. So the test builds it itself, with the cargo that
//! runs it (`env!("CARGO")`): `cargo build -p policy-core-ffi --lib` into this run's own
//! target directory (the parent of `CARGO_TARGET_TMPDIR`), which leaves it at the one
//! unhashed path `<target>/debug/libsubsume_policy.a`. Cargo has released the target
//! directory by the time tests run, the build is incremental (nothing to do when the
//! sources are unchanged), and `--offline` because the outer build already resolved
//! every crate. No xtask step is needed.

mod common;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use common::read;
use common::rng::obs;
use policy_core::{Policy, PolicyState};
use subsume_policy::{SUBSUME_BEHAVIOUR_NONE, SubsumeStatus};

fn manifest_dir() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// `<target>/debug/libsubsume_policy.a`, freshly built (see the module docs).
fn staticlib() -> PathBuf {
    let target_dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .parent()
        .expect("CARGO_TARGET_TMPDIR is <target>/tmp");
    let status = Command::new(env!("CARGO"))
        .args([
            "build",
            "--quiet",
            "--offline",
            "-p",
            "policy-core-ffi",
            "--lib",
        ])
        .arg("--target-dir")
        .arg(target_dir)
        .current_dir(manifest_dir())
        .status()
        .expect("cannot run cargo");
    assert!(
        status.success(),
        "cargo build -p policy-core-ffi failed: {status}"
    );
    let lib = target_dir.join("debug").join("libsubsume_policy.a");
    assert!(lib.is_file(), "{} is missing", lib.display());
    lib
}

/// Compiles host_test.c into `CARGO_TARGET_TMPDIR` once per test run.
fn host_test() -> &'static Path {
    static EXE: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    EXE.get_or_init(|| {
        let lib = staticlib();
        let exe = Path::new(env!("CARGO_TARGET_TMPDIR")).join("subsume_host_test");
        let cc = std::env::var("CC").unwrap_or_else(|_| "cc".into());
        let out = Command::new(&cc)
            .args([
                "-std=c11",
                "-Wall",
                "-Wextra",
                "-Werror",
                "-pedantic",
                "-O2",
                "-I",
            ])
            .arg(manifest_dir().join("include"))
            .arg(manifest_dir().join("tests/c/host_test.c"))
            .arg(&lib)
            // What a std-linking Rust staticlib needs on Linux (`rustc --print
            // native-static-libs`); the library itself calls none of it.
            .args([
                "-lgcc_s",
                "-lutil",
                "-lrt",
                "-lpthread",
                "-lm",
                "-ldl",
                "-lc",
            ])
            .arg("-o")
            .arg(&exe)
            .output()
            .unwrap_or_else(|e| panic!("cannot run {cc}: {e}"));
        assert!(
            out.status.success(),
            "{cc} failed:\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        exe
    })
}

fn hex(a: &[f32]) -> String {
    a.iter().map(|v| format!(" {:08x}", v.to_bits())).collect()
}

/// Runs host_test on `blob` with `commands`; returns its stdout lines.
fn run(blob: &str, commands: &str) -> Vec<String> {
    let mut child = Command::new(host_test())
        .arg(common::blob_path(blob))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child
        .stdin
        .take()
        .unwrap()
        .write_all(commands.as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "host_test {blob} failed ({}):\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(str::to_owned)
        .collect()
}

/// Three episodes of 40 steps (a reset between them), a NaN input in the middle of the
/// second: the commands for host_test and the lines policy-core's `Policy::step` says it
/// must print.
fn script(blob: &[u8]) -> (String, Vec<String>) {
    let policy = Policy::from_blob(blob).unwrap();
    let mut state = PolicyState::new();
    let (mut commands, mut want) = (String::new(), vec!["checks ok".to_string()]);
    for k in 0..120u64 {
        if k > 0 && k.is_multiple_of(40) {
            commands.push_str("R\n");
            want.push(format!("R {}", SubsumeStatus::OK as i32));
            state.reset();
        }
        let mut o = obs(500 + k);
        if k == 60 {
            o[17] = f32::NAN;
        }
        commands.push('S');
        commands.push_str(&hex(&o));
        commands.push('\n');
        want.push(match policy.step(&mut state, &o) {
            Ok(out) => format!(
                "S {} {}{}",
                SubsumeStatus::OK as i32,
                out.behaviour.map_or(SUBSUME_BEHAVIOUR_NONE, |b| b as u8),
                hex(&out.action)
            ),
            Err(e) => format!(
                "S {} {}{}",
                SubsumeStatus::from(e) as i32,
                0xEE, // not written on a refused step
                hex(&state.safe_action())
            ),
        });
    }
    (commands, want)
}

#[test]
fn c_program_steps_as_policy_core_does_on_every_golden_blob() {
    for name in common::BLOBS {
        let (commands, want) = script(&read(name));
        let got = run(name, &commands);
        assert_eq!(got.len(), want.len(), "{name}: {got:?}");
        for (i, (g, w)) in got.iter().zip(&want).enumerate() {
            assert_eq!(g, w, "{name}: line {i}");
        }
        // The stream did exercise a refusal.
        let refused = format!("S {} ", SubsumeStatus::NON_FINITE_INPUT as i32);
        assert_eq!(got.iter().filter(|l| l.starts_with(&refused)).count(), 1);
    }
}

/// The header also compiles as C++ (its `extern "C"` block and the enum's fixed
/// `int32_t` underlying type, the branch C23 compilers take too).
#[test]
fn header_compiles_as_cxx() {
    let cxx = std::env::var("CXX").unwrap_or_else(|_| "c++".into());
    let out = Command::new(&cxx)
        .args([
            "-std=c++11",
            "-Wall",
            "-Wextra",
            "-Werror",
            "-fsyntax-only",
            "-x",
            "c++",
        ])
        .arg(manifest_dir().join("include/subsume_policy.h"))
        .output()
        .unwrap_or_else(|e| panic!("cannot run {cxx}: {e}"));
    assert!(
        out.status.success(),
        "{cxx} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
