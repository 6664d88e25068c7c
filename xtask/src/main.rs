//! Project automation: provisioning of the pinned MuJoCo and Fetch assets, the demo, the
//! test suite and the benchmarks. Uses only std (plus clap) so it builds before anything is
//! provisioned.

mod setup;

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
    Setup,
    /// The main job: set up, build, and run the pipeline end to end.
    Demo,
    /// Set up, then run formatting and lint checks and the whole test suite.
    Test,
    /// Set up, then run the simulator benchmark.
    Bench,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let root = workspace_root();
    let result = match cli.command {
        Task::Setup => setup::run(&root).map(|_| ()),
        Task::Demo => setup::run(&root).and_then(|_| demo(&root)),
        Task::Test => setup::run(&root).and_then(|_| test(&root)),
        Task::Bench => setup::run(&root).and_then(|_| bench(&root)),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("xtask: error: {message}");
            ExitCode::FAILURE
        }
    }
}

/// The workspace root: xtask lives one level below it.
fn workspace_root() -> PathBuf {
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    manifest.parent().unwrap_or(manifest).to_path_buf()
}

/// Runs `cargo` with the given arguments in the workspace root, failing on a non-zero exit.
fn cargo(root: &Path, args: &[&str]) -> Result<(), String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".to_string());
    println!("xtask: cargo {}", args.join(" "));
    let status = Command::new(&cargo)
        .args(args)
        .current_dir(root)
        .status()
        .map_err(|e| format!("cannot run {cargo}: {e}"))?;
    if status.success() {
        Ok(())
    } else {
        Err(format!("`cargo {}` failed with {status}", args.join(" ")))
    }
}

fn demo(root: &Path) -> Result<(), String> {
    let out = root.join("runs").join("demo");
    std::fs::create_dir_all(&out).map_err(|e| format!("cannot create {}: {e}", out.display()))?;
    let summary = out.join("expert.json");
    let summary = summary.to_string_lossy();
    cargo(
        root,
        &[
            "run",
            "--release",
            "--quiet",
            "-p",
            "trainer",
            "--",
            "expert",
            "--task",
            "rotated",
            "--object",
            "cube",
            "--episodes",
            "100",
            "--seed",
            "1",
            "--out",
            &summary,
        ],
    )
}

fn test(root: &Path) -> Result<(), String> {
    cargo(root, &["fmt", "--all", "--", "--check"])?;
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
    )?;
    cargo(root, &["test", "--workspace"])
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
