//! `trainer sweep` end to end on tiny budgets: the real executable, real runs of the
//! pipeline, one row per seed, a failing seed recorded without stopping the others, and a
//! partial sweep resumed without redoing finished seeds. Runs this small cannot meet their
//! targets: each ships, then fails the choreographer's verification, and its row says so
//! with every figure it reached.

mod common;

use common::summary_without_times;
use std::path::Path;
use std::process::Command;

/// Options of every tiny run: a few episodes per stage, a short choreographer, small
/// evaluations, checkpoints inside the choreographer.
const TINY: [&str; 14] = [
    "--stage-budget",
    "6",
    "--pipeline-budget",
    "0",
    "--choreographer-budget",
    "8",
    "--set",
    "eval_every=0",
    "--eval-episodes",
    "10",
    "--set",
    "periodic_eval_episodes=4",
    "--set",
    "checkpoint_every=5",
];

/// Runs `trainer sweep --seeds SEEDS` into `out`; true when it exited successfully.
fn sweep(out: &Path, seeds: &str, jobs: &str) -> bool {
    sweep_with(out, seeds, jobs, &TINY).status.success()
}

/// `trainer sweep` with the options `trainer_args` for every run; its output.
fn sweep_with(out: &Path, seeds: &str, jobs: &str, trainer_args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_trainer"))
        .args([
            "sweep",
            "--seeds",
            seeds,
            "--jobs",
            jobs,
            "--heads-episodes",
            "12",
        ])
        .arg("--run-dir")
        .arg(out)
        .arg("--")
        .args(trainer_args)
        .env("RAYON_NUM_THREADS", "1")
        .output()
        .expect("trainer runs")
}

/// sweep.csv as (header → value) maps, one per record.
fn records(out: &Path) -> Vec<std::collections::BTreeMap<String, String>> {
    common::sweep_records(&out.join("sweep.csv"))
}

fn read(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn a_sweep_writes_one_row_per_seed_and_survives_a_failing_seed() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let out = tmp.path();
    // Seed 5's run cannot create its plots/ directory: a real failure inside `trainer all`.
    std::fs::create_dir_all(out.join("seed-5")).expect("mkdir");
    std::fs::write(out.join("seed-5/plots"), b"in the way").expect("blocker");

    assert!(
        !sweep(out, "4..6", "2"),
        "a sweep with a failed seed exits non-zero"
    );
    let rows = records(out);
    let seeds: Vec<&str> = rows.iter().map(|r| r["seed"].as_str()).collect();
    assert_eq!(seeds, ["4", "5", "6"]);
    for row in [&rows[0], &rows[2]] {
        assert_eq!(row["status"], "failed", "{row:?}");
        assert_eq!(row["failed_stage"], "choreographer", "{row:?}");
        assert!(row["error"].contains("arbiter was not shown"), "{row:?}");
        assert_eq!(row["action"], "trained");
        assert_eq!(row["eval_episodes"], "10");
        assert_eq!(row["config_hash"].len(), 16, "{row:?}");
        assert!(!row["commit"].is_empty(), "{row:?}");
        let total: usize = row["episodes_total"].parse().expect("a count");
        let stages: usize = [
            "approach",
            "grasp",
            "retract",
            "pipeline",
            "end_to_end",
            "choreographer",
        ]
        .iter()
        .map(|s| {
            row[&format!("episodes_{s}")]
                .parse::<usize>()
                .expect("a count")
        })
        .sum();
        assert_eq!(total, stages);
        assert_eq!(row["episodes_choreographer"], "8");
        assert_eq!(row["episodes_pipeline"], "0");
        for key in ["f32_success", "int8_success"] {
            let x: f64 = row[key].parse().expect("a rate");
            assert!((0.0..=1.0).contains(&x), "{key} = {x}");
        }
    }
    // The rows are what the run directories say.
    let summary = summary_without_times(&out.join("seed-6"));
    assert_eq!(
        rows[2]["f32_success"],
        summary["eval_success_rate"].to_string()
    );
    // Seeds 4 and 6 ran the same configuration (only the seed differs).
    assert_eq!(rows[0]["config_hash"], rows[2]["config_hash"]);
    assert_eq!(rows[1]["status"], "failed");
    assert!(rows[1]["error"].contains("plots"), "{}", rows[1]["error"]);
    assert!(rows[1]["f32_success"].is_empty());
    assert!(rows[1]["failed_stage"].is_empty());

    let md = String::from_utf8(read(&out.join("sweep.md"))).expect("utf-8");
    for needle in [
        "| 4 |",
        "| 6 |",
        "**min**",
        "**5th percentile**",
        "**median**",
        "**max**",
        "seed 5 failed",
        "seed 4 failed: the arbiter was not shown to reach 99.0 %",
        // The first seed that shipped was trained again on one thread.
        "thread check: seed 4 trained again with `--threads 1` gave byte-identical blobs",
    ] {
        assert!(md.contains(needle), "sweep.md lacks {needle}:\n{md}");
    }
    assert!(
        md.contains("3 of 3 seeds have run, 3 of them failed"),
        "{md}"
    );
    let svg = String::from_utf8(read(&out.join("sweep.svg"))).expect("utf-8");
    assert!(svg.starts_with("<svg"));
    for seed in ["4", "5", "6"] {
        assert!(
            svg.lines().any(|l| l.trim() == seed),
            "seed {seed} not on the axis"
        );
    }
}

#[test]
fn a_partial_sweep_resumes_without_redoing_finished_seeds() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let out = tmp.path();
    assert!(
        !sweep(out, "1..2", "1"),
        "tiny runs fail their verification"
    );
    let finished = read(&out.join("seed-1/summary.json"));
    let seed2 = summary_without_times(&out.join("seed-2"));
    let metrics2 = read(&out.join("seed-2/metrics.csv"));
    // As a kill before the run's last write leaves it: checkpoints but no summary.
    std::fs::remove_file(out.join("seed-2/summary.json")).expect("rm");
    assert!(out.join("seed-2/checkpoints/resume.safetensors").exists());

    assert!(!sweep(out, "1..2", "1"));
    let rows = records(out);
    assert_eq!(
        (rows[0]["action"].as_str(), rows[0]["status"].as_str()),
        ("skipped", "failed")
    );
    assert_eq!(
        (rows[1]["action"].as_str(), rows[1]["status"].as_str()),
        ("resumed", "failed")
    );
    // Seed 1 (complete, if failed: training it again gives the same) was not retrained.
    assert_eq!(read(&out.join("seed-1/summary.json")), finished);
    let log1 = String::from_utf8(read(&out.join("logs/seed-1.log"))).expect("utf-8");
    assert_eq!(log1.matches("$ trainer all").count(), 1, "{log1}");
    // Seed 2 continued from its checkpoint to the result of the uninterrupted run.
    let log2 = String::from_utf8(read(&out.join("logs/seed-2.log"))).expect("utf-8");
    assert!(log2.contains("--resume"), "{log2}");
    assert_eq!(summary_without_times(&out.join("seed-2")), seed2);
    assert_eq!(read(&out.join("seed-2/metrics.csv")), metrics2);

    // The same directory with other options is refused before anything runs.
    let mut other = TINY.to_vec();
    other.extend(["--reward", "sparse"]);
    let refused = sweep_with(out, "1..3", "1", &other);
    assert!(!refused.status.success());
    let message = String::from_utf8_lossy(&refused.stderr);
    assert!(message.contains("would mix configurations"), "{message}");
    assert!(message.contains("--allow-mixed"), "{message}");
    assert!(
        !out.join("seed-3").exists(),
        "a refused sweep trained a seed"
    );
}
