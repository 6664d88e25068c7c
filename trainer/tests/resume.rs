//! `--resume`: a run stopped right after a checkpoint (inside a behaviour-cloning stage, at
//! a stage's end, inside the choreographer) continues to exactly the result of the run that
//! was never stopped: same summary apart from times, same metrics, same weights.

mod common;

use common::summary_without_times;
use sim_harness::conditions::{Perturbation, Profile};
use std::path::Path;

use sim_harness::{Object, Task};
use trainer::a3c::{A3cConfig, Reward};
use trainer::bc::{BcConfig, Strategy};
use trainer::error::TrainError;
use trainer::run::record::FILE;
use trainer::run::{RunConfig, run_all};

/// A tiny one-thread run: 3 stages of 12 episodes (threshold above 1, so no stage stops
/// early and every stage has checkpoints inside it), no pipeline stage, 20 choreographer
/// episodes. It cannot meet its targets, so it ends failed at the choreographer's
/// verification, with every file written.
fn config(dir: &Path) -> RunConfig {
    RunConfig {
        task: Task::Rotated,
        object: Object::Cube,
        strategy: Strategy::SeparateFreeze,
        reward: Reward::Dense,
        seed: 9,
        threads: 1,
        bc: BcConfig {
            stage_budget: 12,
            warmup_episodes: 3,
            window: 5,
            threshold: 1.01,
            updates_per_episode: 5,
            batch_size: 64,
            pipeline_budget: 0,
            pipeline_window: 2,
            ..BcConfig::default()
        },
        a3c: A3cConfig {
            budget: 20,
            ..A3cConfig::default()
        },
        train_profile: Profile::ideal(),
        train_perturbation: Perturbation::None,
        ideal_share: 0.0,
        eval_every: 10,
        periodic_eval_episodes: 4,
        evidence_offset: 10_000,
        final_eval_episodes: 10,
        choreographer: true,
        behaviours_from: None,
        checkpoint_every: 5,
        out: dir.to_path_buf(),
        resume: false,
        halt_after: None,
    }
}

/// A run that went to the end: it shipped, and failed only its verification.
fn finished(result: trainer::error::Result<trainer::run::Summary>) {
    match result {
        Err(TrainError::StageFailed { stage, .. }) => assert_eq!(stage, "choreographer"),
        Err(e) => panic!("the run did not finish: {e}"),
        Ok(_) => panic!("a tiny run cannot meet its targets"),
    }
}

fn read(dir: &Path, file: &str) -> Vec<u8> {
    std::fs::read(dir.join(file)).unwrap_or_else(|e| panic!("{file}: {e}"))
}

#[test]
fn a_halted_run_resumes_to_the_result_of_an_uninterrupted_one() {
    let straight_dir = tempfile::tempdir().expect("temp dir");
    finished(run_all(&config(straight_dir.path())));
    let straight = straight_dir.path();

    // Checkpoints fall every 5 episodes and at each stage's end (12, 24, 36); the
    // choreographer runs episodes 37–56 in rounds of two. Halting at or after 7 stops at 10
    // (inside the approach stage), 21 at 24 (the grasp stage's end), 41 at 46 (the round
    // inside the choreographer that crosses 45).
    for halt in [7, 21, 41] {
        let dir = tempfile::tempdir().expect("temp dir");
        let halted = run_all(&RunConfig {
            halt_after: Some(halt),
            ..config(dir.path())
        });
        let error = halted.expect_err("the halted run must stop");
        assert!(
            matches!(error, TrainError::Halted(n) if n >= halt),
            "{error}"
        );
        assert!(dir.path().join(FILE).exists());
        assert!(!dir.path().join("summary.json").exists());

        finished(run_all(&RunConfig {
            resume: true,
            ..config(dir.path())
        }));
        assert_eq!(
            summary_without_times(straight),
            summary_without_times(dir.path()),
            "summary after halting at {halt}"
        );
        for file in [
            "metrics.csv",
            "checkpoints/policy.safetensors",
            "policy-int8.blob",
        ] {
            assert!(
                read(straight, file) == read(dir.path(), file),
                "{file} differs after halting at {halt}"
            );
        }
    }
}

#[test]
fn resume_refuses_other_settings_and_a_damaged_checkpoint() {
    let dir = tempfile::tempdir().expect("temp dir");
    let halted = run_all(&RunConfig {
        halt_after: Some(5),
        ..config(dir.path())
    });
    assert!(halted.is_err());

    let other_seed = run_all(&RunConfig {
        resume: true,
        seed: 10,
        ..config(dir.path())
    });
    let message = other_seed
        .expect_err("a different seed must be refused")
        .to_string();
    assert!(message.contains("seed"), "{message}");

    let path = dir.path().join(FILE);
    let bytes = std::fs::read(&path).expect("checkpoint");
    std::fs::write(&path, &bytes[..bytes.len() / 2]).expect("truncate");
    let damaged = run_all(&RunConfig {
        resume: true,
        ..config(dir.path())
    });
    let error = damaged.expect_err("a truncated checkpoint must be refused");
    assert!(
        matches!(&error, TrainError::File { path: p, .. } if *p == path),
        "{error}"
    );
}
