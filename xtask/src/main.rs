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

/// Runs `command` to its end: an error naming `program` when it cannot start, or quoting
/// `shown` (its command line) when it exits non-zero. The one place xtask turns a child's
/// exit status into an error, so every failed command reads the same.
pub fn run_checked(command: &mut Command, program: &str, shown: &str) -> Result<(), String> {
    let status = command
        .status()
        .map_err(|e| format!("cannot run {program}: {e}"))?;
    if status.success() {
        Ok(())
    } else {
        Err(format!("`{shown}` failed with {status}"))
    }
}

/// Runs `cargo` with the given arguments in the workspace root, failing on a non-zero exit.
fn cargo(root: &Path, args: &[&str]) -> Result<(), String> {
    cargo_env(root, args, &[])
}

/// As [`cargo`], with extra environment variables.
fn cargo_env(root: &Path, args: &[&str], envs: &[(&str, &str)]) -> Result<(), String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".to_string());
    let shown = format!("cargo {}", args.join(" "));
    println!("xtask: {shown}");
    run_checked(
        Command::new(&cargo)
            .args(args)
            .envs(envs.iter().copied())
            .current_dir(root),
        &cargo,
        &shown,
    )
}

/// The main job: train with defaults, export both blobs, check parity in-process and over
/// the firmware-host link, sweep faults, and print one summary table.
fn demo(root: &Path) -> Result<(), String> {
    let started = std::time::Instant::now();
    let out = root.join("runs").join("demo");
    std::fs::create_dir_all(&out).map_err(|e| format!("cannot create {}: {e}", out.display()))?;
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
    run(
        &release_bin(root, "trainer"),
        &["all", "--force", "--run-dir", &in_dir(&out, "")],
        root,
    )?;
    let int8 = in_dir(&out, "policy-int8.blob");
    demo_parity(root, &out, &int8, &in_dir(&out, "policy-f32.blob"))?;
    demo_faults(root, &out, &int8)?;
    render::demo_gif(
        &release_bin(root, "sim-harness"),
        &int8,
        &in_dir(&out, "episodes.gif"),
        root,
    );
    footprint(root)?;
    embedded_report::run(root, &["mps2-an386".to_string()])?;
    print_summary(&out, started.elapsed().as_secs_f64())
}

/// A binary of the release build, by name (what each step of the demo runs).
fn release_bin(root: &Path, name: &str) -> PathBuf {
    root.join("target").join("release").join(name)
}

/// The path of `name` in the demo's run directory `out`, as a command-line argument.
fn in_dir(out: &Path, name: &str) -> String {
    out.join(name).to_string_lossy().into_owned()
}

/// The demo's parity checks of the int8 blob against the f32 one on the same episodes
/// (seed 7): in-process, over the firmware-host link, and over the M4 board image under
/// QEMU (built here, with the blob just trained in flash).
fn demo_parity(root: &Path, out: &Path, int8: &str, f32_blob: &str) -> Result<(), String> {
    let parity = |controller: &str, episodes: &str, file: &str| {
        let args = [
            "parity",
            "--blob",
            int8,
            "--reference",
            f32_blob,
            "--episodes",
            episodes,
            "--seed",
            "7",
            "--controller",
            controller,
            "--out",
            &in_dir(out, file),
        ];
        run(&release_bin(root, "sim-harness"), &args, root)
    };
    parity("inproc", "1000", "parity-inproc.json")?;
    let exec = format!(
        "exec:{} {int8}",
        release_bin(root, "firmware-host").display()
    );
    parity(&exec, "200", "parity-link.json")?;
    let board = embedded::demo_image(root, Path::new(int8))?;
    parity(
        &format!("qemu:mps2-an386:{}", board.display()),
        "1000",
        "parity-qemu.json",
    )
}

/// The demo's fault sweep of the int8 blob: sensor noise, dropped and corrupted frames and
/// latency, three levels each, into `faults/` of the run directory.
fn demo_faults(root: &Path, out: &Path, int8: &str) -> Result<(), String> {
    run(
        &release_bin(root, "sim-harness"),
        &[
            "faults",
            "--blob",
            int8,
            "--episodes",
            "40",
            "--seed",
            "7",
            "--out",
            &in_dir(out, "faults"),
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
    )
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
    let shown = format!("{} {}", program.display(), args.join(" "));
    println!("xtask: {shown}");
    run_checked(
        Command::new(program)
            .args(args)
            .envs(envs.iter().map(|(k, v)| (*k, v.as_os_str())))
            .current_dir(root),
        &program.display().to_string(),
        &shown,
    )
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

/// The demo's summary table, from the run's summary.json and the parity reports; every
/// report but the QEMU one must be there (read before anything is printed).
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
    println!();
    println!("| subsume demo ({seconds:.0} s) | |");
    println!("|---|---|");
    print_training_rows(&summary);
    print_link_rows(&inproc, &link);
    if let Ok(qemu) = read("parity-qemu.json") {
        print_qemu_rows(&qemu);
    }
    println!();
    println!("Run directory, plots and parity reports: {}", out.display());
    Ok(())
}

/// `key` of the JSON document `text` as written (`?` when it is missing). This and the
/// next two are how the summary prints a figure, one definition for every row.
fn number(text: &str, key: &str) -> String {
    json_number(text, key).map_or("?".to_string(), |v| format!("{v}"))
}

/// `key` of `text`, a fraction, as a percentage to a tenth (`?` when it is missing).
fn percent(text: &str, key: &str) -> String {
    json_number(text, key).map_or("?".to_string(), |v| format!("{:.1} %", 100.0 * v))
}

/// `key` of `text` to a tenth (`?` when it is missing).
fn tenths(text: &str, key: &str) -> String {
    json_number(text, key).map_or("?".to_string(), |v| format!("{v:.1}"))
}

/// Whether a parity report passed its thresholds.
fn passed(report: &str) -> bool {
    report.contains("\"passed\": true")
}

/// The rows of the trainer run, from its summary.json: episodes, success, clocks, blobs.
/// (The summary table is printed in one function per report it reads.)
fn print_training_rows(summary: &str) {
    println!(
        "| training episodes (all stages) | {} |",
        number(summary, "train_episodes_total")
    );
    println!(
        "| success, f32, {} eval episodes | {} |",
        number(summary, "eval_episodes"),
        percent(summary, "eval_success_rate")
    );
    println!(
        "| success, int8 | {} |",
        percent(summary, "eval_success_rate_int8")
    );
    println!(
        "| trainer wall clock / simulator thread-seconds (training part) | {} s / {} s ({} s) |",
        tenths(summary, "wall_clock_s"),
        tenths(summary, "env_time_s"),
        tenths(summary, "train_env_time_s")
    );
    println!(
        "| int8 blob / f32 blob | {} B / {} B |",
        number(summary, "blob_bytes_int8"),
        number(summary, "blob_bytes_f32")
    );
}

/// The success row every parity report gives (in-process, firmware-host, QEMU): the f32
/// reference's and the int8 candidate's success rates.
fn print_success_row(label: &str, report: &str) {
    println!(
        "| {label}: success f32 / int8 | {} / {} |",
        percent(report, "reference_success"),
        percent(report, "candidate_success")
    );
}

/// The latency row of both linked parity reports (firmware-host, QEMU): median and 99th
/// percentile.
fn print_latency_row(label: &str, report: &str) {
    println!(
        "| {label} p50 / p99 | {} / {} µs |",
        number(report, "p50_us"),
        number(report, "p99_us")
    );
}

/// The rows of the in-process parity report and of the one over the firmware-host link.
fn print_link_rows(inproc: &str, link: &str) {
    print_success_row("parity in-process", inproc);
    println!(
        "| parity in-process: behaviour agreement | {} |",
        percent(inproc, "behaviour_agreement")
    );
    println!(
        "| parity in-process: success delta (passed) | {} pp ({}) |",
        tenths(inproc, "success_delta_pp"),
        passed(inproc)
    );
    print_success_row("parity over firmware-host", link);
    print_latency_row("parity over firmware-host: latency", link);
}

/// The rows of the parity report over the M4 board image under QEMU.
fn print_qemu_rows(qemu: &str) {
    print_success_row(
        &format!(
            "parity over qemu:mps2-an386 (Cortex-M4 UART), {} episodes",
            number(qemu, "episodes")
        ),
        qemu,
    );
    println!(
        "| parity over qemu:mps2-an386: behaviour agreement, success delta (passed) | {}, {} pp ({}) |",
        percent(qemu, "behaviour_agreement"),
        tenths(qemu, "success_delta_pp"),
        passed(qemu)
    );
    print_latency_row("parity over qemu:mps2-an386: round trip", qemu);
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

/// The phases of `cargo xtask test`, in order; the first that fails ends the run.
fn test_phases(root: &Path, phases: &mut Phases) -> Result<(), String> {
    phases.run("cargo fmt --check", || {
        cargo(root, &["fmt", "--all", "--", "--check"])
    })?;
    phases.run("cargo clippy (workspace, all targets)", || clippy(root))?;
    phases.run("cargo doc --no-deps (warnings denied)", || {
        cargo_env(
            root,
            &["doc", "--no-deps", "--workspace", "--quiet"],
            &[("RUSTDOCFLAGS", "-D warnings")],
        )
    })?;
    phases.run("cargo test --workspace (with doc tests)", || {
        let library_path = doc_test_library_path(root);
        cargo_env(
            root,
            &["test", "--workspace"],
            &[("LD_LIBRARY_PATH", &library_path)],
        )
    })?;
    phases.run("int8-only builds (policy-core, policy-core-ffi)", || {
        int8_only_builds(root)
    })?;
    phases.run("no-panic proofs (fat LTO, firmware image)", || {
        no_panic_proofs(root)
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

/// `LD_LIBRARY_PATH` for `cargo test` with the provisioned MuJoCo first: doc tests run
/// from a temporary directory, where the `$ORIGIN`-relative rpaths of `.cargo/config.toml`
/// reach nothing, so the sim-harness examples find libmujoco only through this.
fn doc_test_library_path(root: &Path) -> String {
    let mujoco = std::env::var("MUJOCO_DYNAMIC_LINK_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|_| root.join(".deps/mujoco/lib"));
    match std::env::var("LD_LIBRARY_PATH") {
        Ok(rest) if !rest.is_empty() => format!("{}:{rest}", mujoco.display()),
        _ => mujoco.display().to_string(),
    }
}

/// Clippy on the whole workspace, every target, warnings denied.
fn clippy(root: &Path) -> Result<(), String> {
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
}

/// The tests of the precisions without policy-core's f32 engine, as the int8 board image
/// and an int8-only C library build it (`cargo test --workspace` has the engine on).
fn int8_only_builds(root: &Path) -> Result<(), String> {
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
}

/// Builds that fail if policy-core's guarantees break: no reachable panic on the step
/// path (no-panic, needs fat LTO) and none in a whole no_std firmware image. (The
/// footprint budgets, the third such check, are [`footprint`].)
fn no_panic_proofs(root: &Path) -> Result<(), String> {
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
