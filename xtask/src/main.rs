//! Project automation: provisioning of the pinned MuJoCo and Fetch assets, the demo, the
//! test suite and the benchmarks. Uses only std (plus clap) so it builds before anything is
//! provisioned.

mod embedded;
mod embedded_report;
mod python;
mod render;
mod setup;
mod slurm;

use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "xtask", about = "subsume project automation")]
struct Cli {
    #[command(subcommand)]
    command: Task,
}

#[derive(Subcommand)]
enum Task {
    /// Fetch MuJoCo 3.17.0 and the Fetch model into .deps/ (idempotent).
    Setup {
        /// Also install the Cortex-M toolchain (Debian packages; as root) and record it.
        #[arg(long)]
        embedded: bool,
        /// Also install Slurm and munge (Debian packages; as root), write a one-node
        /// configuration and start the daemons (`cargo xtask test` stops them).
        #[arg(long)]
        slurm: bool,
    },
    /// Build the Cortex-M board images and print the footprint and instruction counts
    /// measured on the emulated targets.
    Embedded {
        /// Boards to build (default: all): mps2-an386, mps2-an500, mps2-an385, microbit.
        boards: Vec<String>,
        /// Instead: `cargo xtask test`'s Cortex-M part (M4 and M7 images, QEMU tests).
        #[arg(long)]
        check: bool,
    },
    /// The main job: set up, build, and run the pipeline end to end.
    Demo,
    /// Set up, then run formatting and lint checks and the whole test suite.
    Test,
    /// Set up, then run the simulator benchmark.
    Bench,
    /// Set up, then `cargo xtask test`'s Python part alone: a virtualenv in
    /// target/python-venv, the package built with maturin, pytest on python/tests.
    Python,
    /// Regenerate docs/results.md from the committed sweep records in docs/records/.
    Results,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let root = workspace_root();
    let result = match cli.command {
        Task::Setup { embedded, slurm } => setup::run(&root).and_then(|_| {
            if embedded {
                optional_setup("the Cortex-M toolchain", || embedded::setup(&root))?;
            }
            if slurm {
                optional_setup("the one-node Slurm", slurm::setup)?;
            }
            Ok(())
        }),
        Task::Embedded { check: true, .. } => embedded::test(&root),
        Task::Embedded { boards, .. } => embedded_report::run(&root, &boards),
        Task::Demo => setup::run(&root).and_then(|_| demo(&root)),
        Task::Test => setup::run(&root).and_then(|_| test(&root)),
        Task::Bench => setup::run(&root).and_then(|_| bench(&root)),
        Task::Python => setup::run(&root).and_then(|_| python::test(&root)),
        Task::Results => setup::run(&root).and_then(|_| {
            cargo(
                &root,
                &[
                    "run",
                    "--release",
                    "--quiet",
                    "-p",
                    "trainer",
                    "--",
                    "results",
                ],
            )
        }),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("xtask: error: {message}");
            ExitCode::FAILURE
        }
    }
}

/// Whether this process runs as root (installing Debian packages needs it).
pub fn is_root() -> bool {
    Command::new("id")
        .arg("-u")
        .output()
        .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).trim() == "0")
}

/// `setup --embedded` or `--slurm`: as root a failure is an error; without root the part
/// is skipped with the reason and the command that installs it, and the rest goes on.
fn optional_setup(what: &str, setup: impl FnOnce() -> Result<(), String>) -> Result<(), String> {
    match setup() {
        Err(e) if !is_root() => {
            eprintln!("xtask: setup: skipped {what} (needs root): {e}");
            Ok(())
        }
        other => other,
    }
}

/// The workspace root: xtask lives one level below it.
fn workspace_root() -> PathBuf {
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    manifest.parent().unwrap_or(manifest).to_path_buf()
}

/// Runs `cargo` with the given arguments in the workspace root, failing on a non-zero exit.
fn cargo(root: &Path, args: &[&str]) -> Result<(), String> {
    cargo_env(root, args, &[])
}

/// As [`cargo`], with extra environment variables.
fn cargo_env(root: &Path, args: &[&str], envs: &[(&str, &str)]) -> Result<(), String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".to_string());
    println!("xtask: cargo {}", args.join(" "));
    let status = Command::new(&cargo)
        .args(args)
        .envs(envs.iter().copied())
        .current_dir(root)
        .status()
        .map_err(|e| format!("cannot run {cargo}: {e}"))?;
    if status.success() {
        Ok(())
    } else {
        Err(format!("`cargo {}` failed with {status}", args.join(" ")))
    }
}

/// The main job: train with defaults, export both blobs, check parity in-process and over
/// the firmware-host link, sweep faults, and print one summary table.
fn demo(root: &Path) -> Result<(), String> {
    let started = std::time::Instant::now();
    let out = root.join("runs").join("demo");
    std::fs::create_dir_all(&out).map_err(|e| format!("cannot create {}: {e}", out.display()))?;
    let path = |name: &str| out.join(name).to_string_lossy().into_owned();
    cargo(
        root,
        &[
            "build",
            "--release",
            "--quiet",
            "-p",
            "trainer",
            "-p",
            "sim-harness",
            "-p",
            "firmware",
        ],
    )?;
    let bin = |name: &str| root.join("target").join("release").join(name);
    run(
        &bin("trainer"),
        &["all", "--force", "--run-dir", &path("")],
        root,
    )?;
    let (int8, f32_blob) = (path("policy-int8.blob"), path("policy-f32.blob"));
    let parity = |controller: &str, episodes: &str, file: &str| {
        let args = [
            "parity",
            "--blob",
            &int8,
            "--reference",
            &f32_blob,
            "--episodes",
            episodes,
            "--seed",
            "7",
            "--controller",
            controller,
            "--out",
            &path(file),
        ];
        run(&bin("sim-harness"), &args, root)
    };
    parity("inproc", "1000", "parity-inproc.json")?;
    let exec = format!("exec:{} {int8}", bin("firmware-host").display());
    parity(&exec, "200", "parity-link.json")?;
    let board = embedded::demo_image(root, Path::new(&int8))?;
    parity(
        &format!("qemu:mps2-an386:{}", board.display()),
        "1000",
        "parity-qemu.json",
    )?;
    run(
        &bin("sim-harness"),
        &[
            "faults",
            "--blob",
            &int8,
            "--episodes",
            "40",
            "--seed",
            "7",
            "--out",
            &path("faults"),
            "--noise",
            "0,1,2",
            "--drop",
            "0,0.05,0.2",
            "--corrupt",
            "0,0.05,0.2",
            "--latency",
            "0,1,3",
        ],
        root,
    )?;
    render::demo_gif(&bin("sim-harness"), &int8, &path("episodes.gif"), root);
    footprint(root)?;
    embedded_report::run(root, &["mps2-an386".to_string()])?;
    print_summary(&out, started.elapsed().as_secs_f64())
}

/// Runs a built binary in the workspace root, failing on a non-zero exit.
fn run(program: &Path, args: &[&str], root: &Path) -> Result<(), String> {
    run_with_env(program, args, &[], root)
}

/// As [`run`], with extra environment variables.
fn run_with_env(
    program: &Path,
    args: &[&str],
    envs: &[(&str, &Path)],
    root: &Path,
) -> Result<(), String> {
    println!("xtask: {} {}", program.display(), args.join(" "));
    let status = Command::new(program)
        .args(args)
        .envs(envs.iter().map(|(k, v)| (*k, v.as_os_str())))
        .current_dir(root)
        .status()
        .map_err(|e| format!("cannot run {}: {e}", program.display()))?;
    if status.success() {
        Ok(())
    } else {
        Err(format!(
            "`{} {}` failed with {status}",
            program.display(),
            args.join(" ")
        ))
    }
}

/// Reads one number out of a JSON document by a path of keys (no JSON library needed: the
/// files are ours and flat enough).
fn json_number(text: &str, key: &str) -> Option<f64> {
    let at = text.find(&format!("\"{key}\""))?;
    let rest = &text[at + key.len() + 2..];
    let rest = rest.trim_start().strip_prefix(':')?.trim_start();
    let end = rest
        .find(|c: char| !(c.is_ascii_digit() || "+-.eE".contains(c)))
        .unwrap_or(rest.len());
    rest[..end].parse().ok()
}

fn print_summary(out: &Path, seconds: f64) -> Result<(), String> {
    let read = |name: &str| {
        std::fs::read_to_string(out.join(name))
            .map_err(|e| format!("{}: {e}", out.join(name).display()))
    };
    let (summary, inproc, link) = (
        read("summary.json")?,
        read("parity-inproc.json")?,
        read("parity-link.json")?,
    );
    let n =
        |text: &str, key: &str| json_number(text, key).map_or("?".to_string(), |v| format!("{v}"));
    let pct = |text: &str, key: &str| {
        json_number(text, key).map_or("?".to_string(), |v| format!("{:.1} %", 100.0 * v))
    };
    println!();
    println!("| subsume demo ({seconds:.0} s) | |");
    println!("|---|---|");
    println!(
        "| training episodes (all stages) | {} |",
        n(&summary, "train_episodes_total")
    );
    println!(
        "| success, f32, {} eval episodes | {} |",
        n(&summary, "eval_episodes"),
        pct(&summary, "eval_success_rate")
    );
    println!(
        "| success, int8 | {} |",
        pct(&summary, "eval_success_rate_int8")
    );
    let secs = |text: &str, key: &str| {
        json_number(text, key).map_or("?".to_string(), |v| format!("{v:.1}"))
    };
    println!(
        "| trainer wall clock / simulator thread-seconds (training part) | {} s / {} s ({} s) |",
        secs(&summary, "wall_clock_s"),
        secs(&summary, "env_time_s"),
        secs(&summary, "train_env_time_s")
    );
    println!(
        "| int8 blob / f32 blob | {} B / {} B |",
        n(&summary, "blob_bytes_int8"),
        n(&summary, "blob_bytes_f32")
    );
    println!(
        "| parity in-process: success f32 / int8 | {} / {} |",
        pct(&inproc, "reference_success"),
        pct(&inproc, "candidate_success")
    );
    println!(
        "| parity in-process: behaviour agreement | {} |",
        pct(&inproc, "behaviour_agreement")
    );
    println!(
        "| parity in-process: success delta (passed) | {} pp ({}) |",
        secs(&inproc, "success_delta_pp"),
        inproc.contains("\"passed\": true")
    );
    println!(
        "| parity over firmware-host: success f32 / int8 | {} / {} |",
        pct(&link, "reference_success"),
        pct(&link, "candidate_success")
    );
    println!(
        "| parity over firmware-host: latency p50 / p99 | {} / {} µs |",
        n(&link, "p50_us"),
        n(&link, "p99_us")
    );
    if let Ok(qemu) = read("parity-qemu.json") {
        println!(
            "| parity over qemu:mps2-an386 (Cortex-M4 UART), {} episodes: success f32 / int8 | {} / {} |",
            n(&qemu, "episodes"),
            pct(&qemu, "reference_success"),
            pct(&qemu, "candidate_success")
        );
        println!(
            "| parity over qemu:mps2-an386: behaviour agreement, success delta (passed) | {}, {} pp ({}) |",
            pct(&qemu, "behaviour_agreement"),
            secs(&qemu, "success_delta_pp"),
            qemu.contains("\"passed\": true")
        );
        println!(
            "| parity over qemu:mps2-an386: round trip p50 / p99 | {} / {} µs |",
            n(&qemu, "p50_us"),
            n(&qemu, "p99_us")
        );
    }
    println!();
    println!("Run directory, plots and parity reports: {}", out.display());
    Ok(())
}

/// Wall clock of each phase of `cargo xtask test`, printed at the end (also when a phase
/// fails), so the slow parts are visible.
struct Phases(Vec<(&'static str, std::time::Duration)>);

impl Phases {
    fn run(
        &mut self,
        name: &'static str,
        phase: impl FnOnce() -> Result<(), String>,
    ) -> Result<(), String> {
        let start = std::time::Instant::now();
        let result = phase();
        self.0.push((name, start.elapsed()));
        result
    }

    fn print(&self) {
        let total: f64 = self.0.iter().map(|(_, d)| d.as_secs_f64()).sum();
        println!("xtask: test phases (wall clock):");
        for (name, d) in &self.0 {
            println!("  {name:<44} {:>6.0} s", d.as_secs_f64());
        }
        println!("  {:<44} {total:>6.0} s", "total");
    }
}

fn test(root: &Path) -> Result<(), String> {
    let mut phases = Phases(Vec::new());
    let result = test_phases(root, &mut phases);
    phases.print();
    result
}

fn test_phases(root: &Path, phases: &mut Phases) -> Result<(), String> {
    phases.run("cargo fmt --check", || {
        cargo(root, &["fmt", "--all", "--", "--check"])
    })?;
    phases.run("cargo clippy (workspace, all targets)", || {
        cargo(
            root,
            &[
                "clippy",
                "--workspace",
                "--all-targets",
                "--",
                "-D",
                "warnings",
            ],
        )
    })?;
    phases.run("cargo test --workspace (with doc tests)", || {
        cargo(root, &["test", "--workspace"])
    })?;
    phases.run("int8-only builds (policy-core, policy-core-ffi)", || {
        // policy-core as the int8 board image builds it: without the f32 engine.
        cargo(
            root,
            &[
                "test",
                "-p",
                "policy-core",
                "--no-default-features",
                "--test",
                "precisions",
            ],
        )?;
        // The C library without the f32 engine: f32 blobs refused by their own status
        // code. (Its host C test, tests/c_host.rs, runs in `cargo test --workspace`: it
        // builds the static library itself.)
        cargo(
            root,
            &[
                "test",
                "-p",
                "policy-core-ffi",
                "--no-default-features",
                "--test",
                "precisions",
            ],
        )
    })?;
    // Builds that fail if policy-core's guarantees break: no reachable panic on the step
    // path (no-panic, needs fat LTO), none in a whole no_std firmware image, and the
    // footprint budgets (the bench exits non-zero when one is exceeded).
    phases.run("no-panic proofs (fat LTO, firmware image)", || {
        cargo_env(
            root,
            &[
                "run",
                "--quiet",
                "-p",
                "policy-core",
                "--release",
                "--features",
                "check-no-panic",
                "--example",
                "no_panic",
            ],
            &[
                ("CARGO_PROFILE_RELEASE_LTO", "fat"),
                ("CARGO_PROFILE_RELEASE_CODEGEN_UNITS", "1"),
            ],
        )?;
        cargo(
            root,
            &[
                "build",
                "--quiet",
                "--release",
                "--features",
                "panic-never",
                "--manifest-path",
                "policy-core/examples/firmware/Cargo.toml",
            ],
        )
    })?;
    phases.run("footprint budgets", || footprint(root))?;
    phases.run("Cortex-M images under QEMU", || embedded::test(root))?;
    phases.run("policy-core-ffi for Cortex-M", || ffi_cortex_m(root))?;
    phases.run("Slurm sweep (one-node Slurm)", || slurm_sweep(root))?;
    // The Python package, after every cargo test.
    phases.run("Python package (venv, maturin, pytest)", || {
        python::test(root)
    })
}

/// The C library for Cortex-M (`thumbv7em-none-eabihf`, int8-only too, and
/// `thumbv6m-none-eabi`), linked whole with no panic path left
/// (`policy-core-ffi/tests/thumb.rs`), with the toolchain of the board images; skipped
/// with a warning where [`embedded::test`] skips it too.
fn ffi_cortex_m(root: &Path) -> Result<(), String> {
    if let Err(e) = embedded::setup(root) {
        eprintln!("xtask: warning: skipping the Cortex-M build of policy-core-ffi: {e}");
        return Ok(());
    }
    cargo(
        root,
        &[
            "test",
            "-p",
            "policy-core-ffi",
            "--test",
            "thumb",
            "--",
            "--ignored",
        ],
    )
}

/// `trainer sweep --backend slurm` against a real Slurm started here (and stopped after,
/// whatever the test's outcome); skipped with a warning where Slurm cannot be set up (not
/// root, no package).
fn slurm_sweep(root: &Path) -> Result<(), String> {
    if let Err(e) = slurm::setup() {
        eprintln!("xtask: warning: skipping the Slurm sweep test: {e}");
        slurm::stop();
        return Ok(());
    }
    let result = cargo(
        root,
        &[
            "test",
            "-p",
            "trainer",
            "--test",
            "slurm",
            "--",
            "--ignored",
        ],
    );
    slurm::stop();
    result
}

/// policy-core's footprint bench: measures state, stack and blob sizes, and exits
/// non-zero when a budget is exceeded.
fn footprint(root: &Path) -> Result<(), String> {
    cargo(
        root,
        &[
            "bench",
            "--quiet",
            "-p",
            "policy-core",
            "--bench",
            "footprint",
        ],
    )
}

fn bench(root: &Path) -> Result<(), String> {
    cargo(
        root,
        &[
            "run",
            "--release",
            "-p",
            "sim-harness",
            "--bin",
            "sim-bench",
        ],
    )
}
