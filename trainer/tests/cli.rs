//! The `trainer` command line as a user meets it: a run from flags and the same run from
//! its own config.toml give the same bytes; bad input is one readable line and a non-zero
//! exit that leaves nothing written; an occupied run directory is not overwritten.

use std::path::Path;
use std::process::{Command, Output};

/// A tiny run: no pipeline stage (so the heads are not held to their target), a short
/// choreographer, small evaluations. It cannot meet its targets, so it fails at the
/// choreographer, after writing its blobs.
const TINY: [&str; 16] = [
    "--seed",
    "3",
    "--stage-budget",
    "8",
    "--pipeline-budget",
    "0",
    "--choreographer-budget",
    "10",
    "--eval-episodes",
    "20",
    "--set",
    "eval_every=0",
    "--set",
    "periodic_eval_episodes=4",
    "--set",
    "checkpoint_every=5",
];

fn trainer(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_trainer"))
        .args(args)
        .env("RAYON_NUM_THREADS", "1")
        .output()
        .expect("trainer runs")
}

fn stderr(output: &Output) -> String {
    String::from_utf8_lossy(&output.stderr).into_owned()
}

fn read(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn path(p: &Path) -> &str {
    p.to_str().expect("a UTF-8 path")
}

#[test]
fn a_run_trained_again_from_its_config_toml_writes_the_same_blobs() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (first, again) = (dir.path().join("first"), dir.path().join("again"));
    let mut args = vec!["all", "--threads", "2", "--run-dir", path(&first)];
    args.extend(TINY);
    let out = trainer(&args);
    assert!(
        stderr(&out).contains("failed at stage choreographer"),
        "{}",
        stderr(&out)
    );
    let config = first.join("config.toml");
    let out = trainer(&[
        "all",
        "--config",
        path(&config),
        "--threads",
        "1",
        "--run-dir",
        path(&again),
    ]);
    assert!(!out.status.success());
    for file in [
        "policy-f32.blob",
        "policy-int8.blob",
        "metrics.csv",
        "config.toml",
    ] {
        assert_eq!(read(&first.join(file)), read(&again.join(file)), "{file}");
    }
}

#[test]
fn an_occupied_run_directory_is_refused_unless_resumed_or_forced() {
    let dir = tempfile::tempdir().expect("tempdir");
    let run = dir.path().join("run");
    std::fs::create_dir_all(&run).expect("dir");
    std::fs::write(run.join("summary.json"), "{}").expect("write");
    let out = trainer(&["all", "--run-dir", path(&run)]);
    assert!(!out.status.success());
    let message = stderr(&out);
    assert!(
        message.contains("already holds a run") && message.contains("--force"),
        "{message}"
    );
    assert_eq!(read(&run.join("summary.json")), b"{}", "left as it was");
    assert_eq!(std::fs::read_dir(&run).expect("dir").count(), 1);
}

#[test]
fn configuration_mistakes_are_one_line_naming_the_key_and_nothing_is_written() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("typo.toml");
    std::fs::write(&file, "[a3c]\ngama = 0.9\n").expect("write");
    let run = dir.path().join("run");
    let cases: [(Vec<&str>, &str); 5] = [
        (
            vec!["--config", path(&file)],
            "unknown config key `a3c.gama`",
        ),
        (
            vec!["--set", "a3c.gamma=2"],
            "`a3c.gamma` = 2 is out of range",
        ),
        (vec!["--set", "bc.stage_budget=lots"], "`bc.stage_budget`"),
        (vec!["--set", "threads=3"], "is set by the command"),
        (vec!["--train-profile", "foggy"], "unknown profile `foggy`"),
    ];
    for (options, expected) in cases {
        let mut args = vec!["all", "--run-dir", path(&run)];
        args.extend(options.iter());
        let out = trainer(&args);
        assert!(!out.status.success(), "{options:?} accepted");
        let message = stderr(&out);
        assert!(message.contains(expected), "{options:?}: {message}");
        assert_eq!(message.trim_end().lines().count(), 1, "{message}");
        assert!(message.starts_with("trainer: error: "), "{message}");
        assert!(!run.exists(), "{options:?} wrote {}", run.display());
    }
    // Options a command does not use are refused by the parser.
    for (command, option) in [
        ("all", "--out"),
        ("compare", "--seed"),
        ("behaviours", "--out"),
    ] {
        let out = trainer(&[command, option, "x"]);
        assert!(!out.status.success(), "{command} {option} accepted");
        assert!(stderr(&out).contains(option), "{}", stderr(&out));
    }
}

#[test]
fn a_corrupted_or_missing_blob_is_named_in_one_line() {
    let dir = tempfile::tempdir().expect("tempdir");
    let blob = dir.path().join("bad.blob");
    std::fs::write(&blob, b"not a policy blob at all").expect("write");
    let out = trainer(&["eval", "--blob", path(&blob), "--episodes", "1"]);
    assert!(!out.status.success());
    let message = stderr(&out);
    assert!(
        message.contains("bad.blob is not a valid policy blob"),
        "{message}"
    );
    assert!(
        !message.contains("{ ") && !message.contains("Err("),
        "a debug form: {message}"
    );
    assert_eq!(message.trim_end().lines().count(), 1, "{message}");
    let out = trainer(&["eval", "--blob", path(&dir.path().join("missing.blob"))]);
    assert!(stderr(&out).contains("missing.blob"), "{}", stderr(&out));
}

#[test]
fn the_expert_command_reports_its_success() {
    let out = trainer(&["expert", "--episodes", "2", "--threads", "2"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("expert on rotated/cube") && text.contains("over 2 episodes"),
        "{text}"
    );
}

#[test]
fn all_help_lists_at_most_25_options() {
    let out = trainer(&["all", "--help"]);
    assert!(out.status.success());
    let help = String::from_utf8_lossy(&out.stdout);
    let options = help
        .lines()
        .filter(|l| l.trim_start().starts_with("--"))
        .count();
    assert!((10..=25).contains(&options), "{options} options:\n{help}");
}

#[test]
fn behaviours_then_the_choreographer_from_them_and_a_comparison_run_from_the_command_line() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (behaviours, choreo) = (dir.path().join("beh"), dir.path().join("choreo"));
    let mut args = vec![
        "behaviours",
        "--threads",
        "2",
        "--run-dir",
        path(&behaviours),
    ];
    args.extend(TINY);
    let out = trainer(&args);
    // Heads this small miss their target: the run says so and still exports them.
    assert!(stderr(&out).contains("failed at stage"), "{}", stderr(&out));
    assert!(
        behaviours
            .join("checkpoints/behaviours.safetensors")
            .exists()
    );

    let mut args = vec![
        "choreographer",
        "--from",
        path(&behaviours),
        "--run-dir",
        path(&choreo),
    ];
    args.extend(TINY);
    let out = trainer(&args);
    assert!(
        stderr(&out).contains("failed at stage choreographer"),
        "{}",
        stderr(&out)
    );
    let config: serde_json::Value =
        serde_json::from_slice(&read(&choreo.join("config.json"))).expect("config.json");
    assert_eq!(config["behaviours_from"], path(&behaviours));
    let summary: serde_json::Value =
        serde_json::from_slice(&read(&choreo.join("summary.json"))).expect("summary.json");
    assert_eq!(summary["train_episodes_by_stage"]["choreographer"], 10);
    assert!(choreo.join("policy-int8.blob").exists());

    let compare = dir.path().join("compare");
    let out = trainer(&[
        "compare",
        "--seeds",
        "1..1",
        "--stage-budget",
        "3",
        "--eval-every",
        "0",
        "--eval-episodes",
        "2",
        "--threads",
        "2",
        "--run-dir",
        path(&compare),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let table = String::from_utf8_lossy(&read(&compare.join("compare.md"))).into_owned();
    for strategy in ["sequential", "separate-freeze", "end-to-end"] {
        assert!(table.contains(strategy), "{strategy} missing:\n{table}");
    }
}
