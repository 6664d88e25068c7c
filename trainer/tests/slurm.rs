//! `trainer sweep --backend slurm` against a real Slurm (`cargo xtask setup --slurm`
//! starts one on this machine; `cargo xtask test` runs this with `--ignored`): a sweep
//! submitted with `sbatch`, one task cancelled with `scancel` mid-run, the same command
//! run again to collect and resubmit, and the records equal to a local sweep's.

mod common;

use std::path::Path;
use std::process::{Command, Output};
use std::time::{Duration, Instant};

/// Tiny runs with a checkpoint every few episodes, so a cancelled task leaves one.
const TINY: [&str; 14] = [
    "--stage-budget",
    "6",
    "--pipeline-budget",
    "0",
    "--choreographer-budget",
    "40",
    "--set",
    "eval_every=0",
    "--eval-episodes",
    "10",
    "--set",
    "periodic_eval_episodes=4",
    "--set",
    "checkpoint_every=5",
];

fn trainer(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_trainer"))
        .args(args)
        .output()
        .expect("trainer runs")
}

fn text(out: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

fn slurm_sweep(dir: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "sweep",
        "--backend",
        "slurm",
        "--seeds",
        "1..2",
        "--cpus-per-task",
        "1",
        "--heads-episodes",
        "10",
        "--thread-check",
        "0",
        "--run-dir",
        dir.to_str().expect("UTF-8"),
    ];
    args.extend(extra);
    args.push("--");
    args.extend(TINY);
    trainer(&args)
}

/// Waits until `done` holds, for at most `limit`.
fn wait_for(limit: Duration, what: &str, mut done: impl FnMut() -> bool) {
    let start = Instant::now();
    while !done() {
        assert!(start.elapsed() < limit, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(500));
    }
}

fn squeue_is_empty() -> bool {
    Command::new("squeue")
        .args(["-h", "-u", "root"])
        .output()
        .map(|o| o.stdout.iter().all(u8::is_ascii_whitespace))
        .unwrap_or(false)
}

#[test]
#[ignore = "needs a running Slurm: cargo xtask setup --slurm"]
fn a_slurm_sweep_survives_a_cancelled_task_and_matches_a_local_sweep() {
    let root = tempfile::tempdir().expect("tempdir");
    let dir = root.path().join("slurm-sweep");
    // A dry run prints the batch script and submits nothing.
    let dry = slurm_sweep(&dir, &["--dry-run"]);
    assert!(dry.status.success(), "{}", text(&dry));
    let script = String::from_utf8_lossy(&dry.stdout);
    assert!(script.contains("#SBATCH --array=0,1"), "{script}");
    assert!(!dir.join("slurm/jobs.json").exists());

    let first = slurm_sweep(&dir, &[]);
    assert!(first.status.success(), "{}", text(&first));
    assert!(text(&first).contains("submitted job"), "{}", text(&first));
    let jobs = std::fs::read_to_string(dir.join("slurm/jobs.json")).expect("jobs.json");
    let job: serde_json::Value = serde_json::from_str(&jobs).expect("json");
    let job_id = job["jobs"][0]["job_id"]
        .as_str()
        .expect("a job id")
        .to_owned();

    // Cancel seed 2's task once it has written a checkpoint, before it finishes.
    let checkpoint = dir.join("seed-2/checkpoints/resume.safetensors");
    wait_for(
        Duration::from_secs(300),
        "seed 2's first checkpoint",
        || checkpoint.exists() || dir.join("seed-2/summary.json").exists(),
    );
    let cancelled = !dir.join("seed-2/summary.json").exists();
    let status = Command::new("scancel")
        .arg(format!("{job_id}_1"))
        .status()
        .expect("scancel runs");
    assert!(status.success());
    wait_for(
        Duration::from_secs(300),
        "the queue to drain",
        squeue_is_empty,
    );
    assert!(
        cancelled && !dir.join("seed-2/summary.json").exists(),
        "seed 2 finished before it could be cancelled"
    );

    // Run again: seed 1 is collected, seed 2 resubmitted and resumed from its checkpoint.
    let again = slurm_sweep(&dir, &[]);
    assert!(again.status.success(), "{}", text(&again));
    assert!(text(&again).contains("submitted job"), "{}", text(&again));
    wait_for(
        Duration::from_secs(300),
        "the resubmitted seed",
        squeue_is_empty,
    );
    let logs: String = std::fs::read_dir(dir.join("logs"))
        .expect("logs")
        .filter_map(|e| std::fs::read_to_string(e.ok()?.path()).ok())
        .collect();
    assert!(
        logs.contains("--resume: continuing from"),
        "the resubmitted task resumed:\n{logs}"
    );
    let script = std::fs::read_to_string(dir.join("slurm/sweep.sbatch")).expect("script");
    assert!(
        script.contains("#SBATCH --array=1\n"),
        "only seed 2 again:\n{script}"
    );

    // Collect: every seed finished; nothing more is submitted.
    let collected = slurm_sweep(&dir, &["--collect"]);
    let report = text(&collected);
    assert!(report.contains("2 finished"), "{report}");
    assert!(!report.contains("submitted job"), "{report}");

    // The same seeds swept locally give the same blobs and the same figures.
    let local = root.path().join("local-sweep");
    let mut args = vec![
        "sweep",
        "--seeds",
        "1..2",
        "--heads-episodes",
        "10",
        "--thread-check",
        "0",
        "--run-dir",
        local.to_str().expect("UTF-8"),
        "--",
    ];
    args.extend(TINY);
    let out = trainer(&args);
    assert!(
        text(&out).contains("sweep.csv"),
        "the local sweep wrote its reports: {}",
        text(&out)
    );
    for seed in ["seed-1", "seed-2"] {
        for blob in ["policy-f32.blob", "policy-int8.blob", "metrics.csv"] {
            let read = |d: &Path| std::fs::read(d.join(seed).join(blob)).expect(blob);
            assert_eq!(read(&dir), read(&local), "{seed}/{blob}");
        }
    }
    let records = |d: &Path| common::sweep_records_without_times(&d.join("sweep.csv"));
    assert_eq!(records(&dir), records(&local));
}
