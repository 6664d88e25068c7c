//! The whole pipeline on a tiny budget: train → checkpoints → blobs → policy-core, with the
//! run directory's files parsed back.

use policy_core::Policy;
use policy_core::arch::ModelKind;
use sim_harness::conditions::{Perturbation, Profile};
use sim_harness::{Object, Task};
use trainer::a3c::{A3cConfig, Reward};
use trainer::bc::{BcConfig, Strategy};
use trainer::evaluate::{Evaluation, Sequencing};
use trainer::run::{RunConfig, run_all};

/// A run on a tiny budget in `dir` on `threads`; `pipeline_budget` 0 skips the heads'
/// verification, so the run goes on to the choreographer.
fn tiny_run(dir: &std::path::Path, threads: usize, pipeline_budget: usize) -> RunConfig {
    RunConfig {
        task: Task::Rotated,
        object: Object::Cube,
        strategy: Strategy::SeparateFreeze,
        reward: Reward::Dense,
        seed: 3,
        threads,
        bc: BcConfig {
            stage_budget: 6,
            warmup_episodes: 3,
            window: 5,
            pipeline_budget,
            pipeline_window: 1,
            ..BcConfig::default()
        },
        a3c: A3cConfig {
            budget: 6,
            ..A3cConfig::default()
        },
        train_profile: Profile::ideal(),
        train_perturbation: Perturbation::None,
        ideal_share: 0.0,
        eval_every: 5,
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

/// summary.json of a run directory.
fn summary_json(dir: &std::path::Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary.json");
    serde_json::from_str(&text).expect("summary parses")
}

#[test]
fn heads_that_miss_their_target_fail_the_run_before_the_choreographer() {
    let root = tempfile::tempdir().expect("temp dir");
    // An earlier run that succeeded: `latest` points at it and must stay there.
    std::fs::create_dir(root.path().join("earlier")).expect("dir");
    std::os::unix::fs::symlink("earlier", root.path().join("latest")).expect("link");
    let dir = root.path().join("run");
    let config = tiny_run(&dir, 2, 4);
    let err = run_all(&config).expect_err("heads this weak cannot be verified");
    let message = err.to_string();
    assert!(message.contains("stage behaviours"), "{message}");
    assert!(
        message.contains("pipeline budget of 4 episodes"),
        "{message}"
    );
    let json = summary_json(&dir);
    assert_eq!(json["status"], "failed", "{json}");
    assert_eq!(json["failure"]["stage"], "behaviours");
    assert_eq!(json["train_episodes_by_stage"]["pipeline"], 4);
    assert_eq!(json["train_episodes_by_stage"]["choreographer"], 0);
    assert!(json.get("eval_success_rate").is_none(), "nothing shipped");
    assert!(!dir.join("policy-int8.blob").exists(), "nothing shipped");
    assert_eq!(
        std::fs::read_link(root.path().join("latest")).expect("latest"),
        std::path::PathBuf::from("earlier")
    );
}

#[test]
fn the_same_run_on_one_and_four_threads_writes_the_same_blobs() {
    let one = tempfile::tempdir().expect("temp dir");
    let four = tempfile::tempdir().expect("temp dir");
    for (dir, threads) in [(&one, 1), (&four, 4)] {
        let err = run_all(&tiny_run(dir.path(), threads, 0)).expect_err("unconfirmed");
        assert!(err.to_string().contains("stage choreographer"), "{err}");
    }
    for blob in ["policy-f32.blob", "policy-int8.blob", "metrics.csv"] {
        let read = |dir: &tempfile::TempDir| std::fs::read(dir.path().join(blob)).expect(blob);
        assert_eq!(
            read(&one),
            read(&four),
            "{blob} depends on the thread count"
        );
    }
}

#[test]
fn trainer_all_writes_a_run_directory_that_loads_back() {
    let dir = tempfile::tempdir().expect("temp dir");
    let config = tiny_run(dir.path(), 2, 0);
    // No periodic evaluation of 4 episodes can pass: the run ships, measures, and fails
    // at the choreographer's verification, with every file written.
    let err = run_all(&config).expect_err("unconfirmed");
    assert!(err.to_string().contains("stage choreographer"), "{err}");
    let json = summary_json(dir.path());
    assert_eq!(json["status"], "failed");
    assert_eq!(json["failure"]["stage"], "choreographer");
    let by_stage = &json["train_episodes_by_stage"];
    assert_eq!(by_stage["choreographer"], 6);
    assert_eq!(by_stage["pipeline"], 0);
    assert_eq!(json["eval_episodes"], 10);
    for key in [
        "task",
        "object",
        "strategy",
        "reward",
        "seed",
        "threads",
        "train_episodes_total",
        "train_episodes_by_stage",
        "eval_episodes",
        "eval_success_rate",
        "eval_ci95",
        "wall_clock_s",
        "train_wall_clock_s",
        "env_time_s",
    ] {
        assert!(json.get(key).is_some(), "summary.json lacks {key}");
    }
    assert!(
        json["train_wall_clock_s"].as_f64() <= json["wall_clock_s"].as_f64(),
        "{json}"
    );
    assert_eq!(json["eval_ci95"].as_array().map(Vec::len), Some(2));
    assert_eq!(
        json["behaviours_expert_sequenced_episodes"],
        config.final_eval_episodes
    );
    assert_eq!(json["profile"]["name"], "ideal");
    // The choreographer spent its budget unconfirmed, and the arbiter it ships is measured
    // once more, in full, on the fresh block its first confirmation would have taken.
    let rule = config.a3c.stopping_rule().expect("stopping rule");
    let (_, fresh) = rule.confirmation_episodes(0, 0).expect("confirmation size");
    assert_eq!(json["choreographer_evidence"]["stops"], false, "{json}");
    assert_eq!(
        json["choreographer_evidence"]["evidence"]["episodes"],
        fresh
    );

    let checkpoint = export::Checkpoint::load(
        &dir.path().join("checkpoints/policy.safetensors"),
        &dir.path().join("checkpoints/policy.json"),
    )
    .expect("checkpoint loads");
    assert_eq!(checkpoint.kind(), ModelKind::Deployed);
    // Each blob is what the summary measured: re-evaluating it on the same evaluation
    // seeds through policy-core gives the reported success rate exactly.
    let scene = sim_harness::Scene::load(Object::Cube).expect("scene");
    for (name, precision, reported) in [
        ("policy-f32.blob", "F32", &json["eval_success_rate"]),
        ("policy-int8.blob", "Int8", &json["eval_success_rate_int8"]),
    ] {
        let bytes = std::fs::read(dir.path().join(name)).expect("blob");
        let policy = Policy::from_blob(&bytes).expect("blob decodes");
        assert_eq!(policy.kind(), ModelKind::Deployed);
        assert_eq!(format!("{:?}", policy.precision()), precision);
        let report = Evaluation {
            scene: &scene,
            task: Task::Rotated,
            sequencing: Sequencing::Arbiter,
            seed: config.seed,
            episodes: config.final_eval_episodes,
            offset: 0,
            threads: 1,
            profile: Profile::ideal(),
            perturbation: sim_harness::conditions::Perturbation::None,
        }
        .report(&bytes)
        .expect("evaluation");
        assert_eq!(Some(report.success_rate), reported.as_f64(), "{name}");
    }
    // The f32 blob is the checkpoint, exactly.
    let re_encoded = export::encode(&checkpoint, export::Precision::F32).expect("encode");
    assert_eq!(
        re_encoded,
        std::fs::read(dir.path().join("policy-f32.blob")).expect("blob")
    );

    let metrics = std::fs::read_to_string(dir.path().join("metrics.csv")).expect("metrics.csv");
    // One row per training episode after warm-up, each stage's episodes in order.
    let total = json["train_episodes_total"].as_u64().expect("total") as usize;
    assert_eq!(
        metrics.lines().count(),
        1 + total - config.bc.warmup_episodes,
        "{metrics}"
    );
    assert!(metrics.lines().any(|l| l.starts_with("choreographer,")));
    let svg = std::fs::read_to_string(dir.path().join("plots/success.svg")).expect("plot");
    assert!(svg.contains("<polyline"));
    let written_config = std::fs::read_to_string(dir.path().join("config.json")).expect("config");
    assert!(written_config.contains("\"separate-freeze\""));
    assert!(written_config.contains("\"train_profile\""));
}
