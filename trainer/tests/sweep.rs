//! `trainer sweep` end to end on tiny budgets: the real executable, real runs of the
//! pipeline, one row per seed, a failing seed recorded without stopping the others, and a
//! partial sweep resumed without redoing finished seeds.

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
    "4",
    "--choreographer-budget",
    "8",
    "--eval-every",
    "0",
    "--eval-episodes",
    "10",
    "--periodic-eval-episodes",
    "4",
    "--checkpoint-every",
    "5",
];

/// Runs `trainer sweep --seeds SEEDS` into `out`; true when it exited successfully.
fn sweep(out: &Path, seeds: &str, jobs: &str) -> bool {
    let status = Command::new(env!("CARGO_BIN_EXE_trainer"))
        .args([
            "sweep",
            "--seeds",
            seeds,
            "--jobs",
            jobs,
            "--heads-episodes",
            "12",
        ])
        .arg("--out")
        .arg(out)
        .arg("--")
        .args(TINY)
        .env("RAYON_NUM_THREADS", "1")
        .status()
        .expect("trainer runs");
    status.success()
}

/// sweep.csv as (header → value) maps, one per record.
fn records(out: &Path) -> Vec<std::collections::HashMap<String, String>> {
    let mut reader = csv::Reader::from_path(out.join("sweep.csv")).expect("sweep.csv");
    let header: Vec<String> = reader
        .headers()
        .expect("header")
        .iter()
        .map(str::to_string)
        .collect();
    reader
        .records()
        .map(|r| {
            let r = r.expect("record");
            header
                .iter()
                .cloned()
                .zip(r.iter().map(str::to_string))
                .collect()
        })
        .collect()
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
        assert_eq!(row["status"], "ok", "{row:?}");
        assert_eq!(row["action"], "trained");
        assert_eq!(row["heads_expert_episodes"], "12");
        assert_eq!(row["eval_episodes"], "10");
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
        assert_eq!(row["episodes_pipeline"], "4");
        for key in ["f32_success", "int8_success", "heads_expert_success"] {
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
    assert_eq!(rows[1]["status"], "failed");
    assert!(rows[1]["error"].contains("plots"), "{}", rows[1]["error"]);
    assert!(rows[1]["f32_success"].is_empty());

    let md = String::from_utf8(read(&out.join("sweep.md"))).expect("utf-8");
    for needle in [
        "| 4 |",
        "| 6 |",
        "**min**",
        "**median**",
        "**max**",
        "seed 5 failed",
    ] {
        assert!(md.contains(needle), "sweep.md lacks {needle}:\n{md}");
    }
    assert!(md.contains("2 of 3 seeds complete"), "{md}");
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
    assert!(sweep(out, "1..2", "1"));
    let finished = read(&out.join("seed-1/summary.json"));
    let heads = read(&out.join("seed-1/heads-expert.json"));
    let seed2 = summary_without_times(&out.join("seed-2"));
    let metrics2 = read(&out.join("seed-2/metrics.csv"));
    // As a kill before the run's last write leaves it: checkpoints but no summary.
    std::fs::remove_file(out.join("seed-2/summary.json")).expect("rm");
    std::fs::remove_file(out.join("seed-2/heads-expert.json")).expect("rm");
    assert!(out.join("seed-2/checkpoints/resume.safetensors").exists());

    assert!(sweep(out, "1..2", "1"));
    let rows = records(out);
    assert_eq!(
        (rows[0]["action"].as_str(), rows[0]["status"].as_str()),
        ("skipped", "ok")
    );
    assert_eq!(
        (rows[1]["action"].as_str(), rows[1]["status"].as_str()),
        ("resumed", "ok")
    );
    // Seed 1 was neither retrained nor re-evaluated.
    assert_eq!(read(&out.join("seed-1/summary.json")), finished);
    assert_eq!(read(&out.join("seed-1/heads-expert.json")), heads);
    let log1 = String::from_utf8(read(&out.join("logs/seed-1.log"))).expect("utf-8");
    assert_eq!(log1.matches("$ trainer all").count(), 1, "{log1}");
    assert_eq!(log1.matches("$ trainer eval").count(), 1, "{log1}");
    // Seed 2 continued from its checkpoint to the result of the uninterrupted run.
    let log2 = String::from_utf8(read(&out.join("logs/seed-2.log"))).expect("utf-8");
    assert!(log2.contains("--resume"), "{log2}");
    assert_eq!(summary_without_times(&out.join("seed-2")), seed2);
    assert_eq!(read(&out.join("seed-2/metrics.csv")), metrics2);
    assert_eq!(rows[1]["heads_expert_episodes"], "12");
}
