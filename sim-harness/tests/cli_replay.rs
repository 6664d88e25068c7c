//! The `sim-harness replay` command: output equal to the library's replay, bit for bit, and
//! bad input rejected with a named problem, a non-zero exit and no output file.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use atomic_file::listing;
use sim_harness::scenario::{self, ReplayLine, Scenario};
use sim_harness::{FetchEnv, Object, RewardKind, Task};

fn run_replay(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sim-harness"))
        .arg("replay")
        .args(args)
        .output()
        .expect("run sim-harness")
}

/// Every number of a JSON line, in text order, parsed by Rust's correctly rounded `f64`
/// parser (serde_json's default float parsing is not guaranteed to round-trip).
fn numbers(line: &str) -> Vec<f64> {
    let mut out = Vec::new();
    let mut token = String::new();
    let mut in_string = false;
    for c in line.chars().chain([' ']) {
        if c == '"' {
            in_string = !in_string;
        }
        let starts = c.is_ascii_digit() || c == '-';
        let continues = !token.is_empty() && (c.is_ascii_digit() || "+-.eE".contains(c));
        if !in_string && (starts || continues) {
            token.push(c);
        } else if !token.is_empty() {
            out.push(
                token
                    .parse()
                    .unwrap_or_else(|e| panic!("`{token}` in {line}: {e}")),
            );
            token.clear();
        }
    }
    out
}

fn expected_numbers(line: &ReplayLine) -> Vec<f64> {
    let mut v = vec![line.t as f64];
    v.extend(&line.observation);
    v.extend(&line.achieved_goal);
    v.extend(&line.desired_goal);
    v.extend(line.reward);
    v
}

/// Checks the file CLI wrote against the library's replay, bit for bit.
fn assert_same_as_library(out: &Path, library: &[ReplayLine]) {
    let text = std::fs::read_to_string(out).expect("output written");
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(
        lines.len(),
        library.len(),
        "one line for the reset, then one per step"
    );
    assert!(text.ends_with('\n'));
    for (i, (text_line, ours)) in lines.iter().zip(library).enumerate() {
        let parsed: ReplayLine = serde_json::from_str(text_line).expect("line parses");
        assert_eq!(parsed.t, i);
        assert_eq!(parsed.is_success, ours.is_success, "line {i}");
        assert_eq!(parsed.sim_fault, ours.sim_fault, "line {i}");
        assert_eq!(
            parsed.reward.is_some(),
            i > 0,
            "line {i}: only step lines carry a reward"
        );
        let got: Vec<u64> = numbers(text_line).iter().map(|v| v.to_bits()).collect();
        let want: Vec<u64> = expected_numbers(ours).iter().map(|v| v.to_bits()).collect();
        assert_eq!(
            got, want,
            "line {i} does not read back to the library's f64s"
        );
    }
}

#[test]
fn replay_of_a_gym_v4_reference_equals_the_library_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.jsonl");
    let path = common::gym_v4_scenario_path(1);
    let output = run_replay(&[
        "--task",
        "gym-v4",
        "--object",
        "cube",
        "--scenario",
        path.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let mut env = common::env(Task::GymV4, Object::Cube);
    let library = scenario::replay(&mut env, &common::gym_v4_scenario(1)).unwrap();
    assert_eq!(library.len(), 51);
    assert_same_as_library(&out, &library);
    assert_eq!(
        listing(dir.path()).unwrap(),
        ["out.jsonl"],
        "no temporary file left behind"
    );
}

fn rotated_bar_scenario() -> String {
    let actions = common::random_actions(Task::Rotated, 30, 21);
    serde_json::json!({
        "object_xy": [1.28, 0.69],
        "object_yaw": 2.1,
        "goal": [1.35, 0.8, 0.6],
        "actions": actions,
    })
    .to_string()
}

#[test]
fn replay_of_a_rotated_bar_scenario_with_dense_reward_equals_the_library() {
    let dir = tempfile::tempdir().unwrap();
    let scenario_path = dir.path().join("s.json");
    std::fs::write(&scenario_path, rotated_bar_scenario()).unwrap();
    let out = dir.path().join("bar.jsonl");
    let output = run_replay(&[
        "--task",
        "rotated",
        "--object",
        "bar",
        "--scenario",
        scenario_path.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--dense",
    ]);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let scenario = Scenario::load(&scenario_path, Task::Rotated).unwrap();
    let mut env =
        FetchEnv::new(common::scene(Object::Bar), Task::Rotated, RewardKind::Dense).unwrap();
    let library = scenario::replay(&mut env, &scenario).unwrap();
    assert_eq!(library.len(), 31);
    assert_same_as_library(&out, &library);
    for line in &library[1..] {
        let d = line
            .achieved_goal
            .iter()
            .zip(&line.desired_goal)
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(
            (line.reward.unwrap() + d).abs() < 1e-15,
            "dense reward is -distance"
        );
    }
    assert_eq!(library[0].observation[3..5], [1.28, 0.69]);
    // Relative block yaw at reset, reduced by the bar's half-turn symmetry.
    let yaw = library[0].observation[13];
    assert!((yaw - (2.1 - std::f64::consts::PI)).abs() < 1e-4, "{yaw}");
}

struct BadCase {
    name: &'static str,
    task: &'static str,
    object: &'static str,
    scenario: Option<&'static str>,
    needle: &'static str,
}

const XY_GOAL: &str = r#""object_xy": [1.3, 0.7], "goal": [1.3, 0.75, 0.5]"#;

fn bad_cases() -> Vec<(BadCase, String)> {
    let ok_actions = r#""actions": [[0.1, 0.2, 0.3, 0.4]]"#;
    vec![
        (
            BadCase {
                name: "malformed",
                task: "gym-v4",
                object: "cube",
                scenario: None,
                needle: "malformed scenario JSON",
            },
            format!("{{{XY_GOAL}, {ok_actions}"),
        ),
        (
            BadCase {
                name: "unknown-task",
                task: "sideways",
                object: "cube",
                scenario: None,
                needle: "unknown task `sideways`",
            },
            format!("{{{XY_GOAL}, {ok_actions}}}"),
        ),
        (
            BadCase {
                name: "unknown-object",
                task: "gym-v4",
                object: "sphere",
                scenario: None,
                needle: "unknown object `sphere`",
            },
            format!("{{{XY_GOAL}, {ok_actions}}}"),
        ),
        (
            BadCase {
                name: "off-table",
                task: "gym-v4",
                object: "cube",
                scenario: None,
                needle: "off the table",
            },
            format!(r#"{{"object_xy": [2.5, 0.7], "goal": [1.3, 0.75, 0.5], {ok_actions}}}"#),
        ),
        (
            BadCase {
                name: "action-length",
                task: "gym-v4",
                object: "cube",
                scenario: None,
                needle: "action 1 has 5 components",
            },
            format!(r#"{{{XY_GOAL}, "actions": [[0, 0, 0, 0], [0, 0, 0, 0, 0]]}}"#),
        ),
        (
            BadCase {
                name: "yaw-on-v4",
                task: "gym-v4",
                object: "cube",
                scenario: None,
                needle: "object_yaw",
            },
            format!(r#"{{{XY_GOAL}, "object_yaw": 0.4, {ok_actions}}}"#),
        ),
        (
            BadCase {
                name: "huge-number",
                task: "gym-v4",
                object: "cube",
                scenario: None,
                needle: "malformed",
            },
            format!(r#"{{"object_xy": [1.3, 1e999], "goal": [1.3, 0.75, 0.5], {ok_actions}}}"#),
        ),
        (
            BadCase {
                name: "missing-file",
                task: "gym-v4",
                object: "cube",
                scenario: Some("does-not-exist.json"),
                needle: "does-not-exist.json",
            },
            String::new(),
        ),
    ]
}

#[test]
fn bad_input_fails_with_a_named_problem_and_no_output() {
    for (case, json) in bad_cases() {
        let dir = tempfile::tempdir().unwrap();
        let scenario_path: PathBuf = match case.scenario {
            Some(name) => dir.path().join(name),
            None => {
                let p = dir.path().join("s.json");
                std::fs::write(&p, &json).unwrap();
                p
            }
        };
        let out = dir.path().join("out.jsonl");
        let before = listing(dir.path()).unwrap();
        let output = run_replay(&[
            "--task",
            case.task,
            "--object",
            case.object,
            "--scenario",
            scenario_path.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(!output.status.success(), "{}: should fail", case.name);
        assert!(
            stderr.contains(case.needle),
            "{}: stderr `{stderr}` should name `{}`",
            case.name,
            case.needle
        );
        assert!(!out.exists(), "{}: no output file", case.name);
        assert_eq!(
            listing(dir.path()).unwrap(),
            before,
            "{}: nothing else left behind",
            case.name
        );
    }
}

#[test]
fn a_failed_replay_leaves_an_existing_output_untouched() {
    let dir = tempfile::tempdir().unwrap();
    let scenario_path = dir.path().join("s.json");
    std::fs::write(
        &scenario_path,
        r#"{"object_xy": [0.0, 0.0], "goal": [1.3, 0.75, 0.5], "actions": []}"#,
    )
    .unwrap();
    let out = dir.path().join("out.jsonl");
    std::fs::write(&out, "previous run\n").unwrap();
    let output = run_replay(&[
        "--task",
        "gym-v4",
        "--scenario",
        scenario_path.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!output.status.success());
    assert!(String::from_utf8_lossy(&output.stderr).contains("off the table"));
    assert_eq!(std::fs::read_to_string(&out).unwrap(), "previous run\n");
    assert_eq!(listing(dir.path()).unwrap(), ["out.jsonl", "s.json"]);
}

#[test]
fn an_unwritable_output_path_is_named_and_nothing_is_created() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("missing-dir").join("out.jsonl");
    let path = common::gym_v4_scenario_path(0);
    let output = run_replay(&[
        "--task",
        "gym-v4",
        "--scenario",
        path.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("missing-dir"),
        "the error names the path: {stderr}"
    );
    assert!(listing(dir.path()).unwrap().is_empty());
}
