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

#[test]
fn trainer_all_writes_a_run_directory_that_loads_back() {
    let dir = tempfile::tempdir().expect("temp dir");
    let config = RunConfig {
        task: Task::Rotated,
        object: Object::Cube,
        strategy: Strategy::SeparateFreeze,
        reward: Reward::Dense,
        seed: 3,
        threads: 2,
        bc: BcConfig {
            stage_budget: 6,
            warmup_episodes: 3,
            window: 5,
            pipeline_budget: 4,
            pipeline_window: 1,
            heads_evidence_episodes: 4,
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
        out: dir.path().to_path_buf(),
        resume: false,
        halt_after: None,
    };
    let summary = run_all(&config).expect("run");
    let by_stage = &summary.train_episodes_by_stage;
    assert_eq!(
        summary.train_episodes_total,
        by_stage.approach
            + by_stage.grasp
            + by_stage.retract
            + by_stage.pipeline
            + by_stage.choreographer
    );
    assert_eq!(by_stage.choreographer, 6);
    assert_eq!(summary.eval_episodes, 10);

    let text = std::fs::read_to_string(dir.path().join("summary.json")).expect("summary.json");
    let json: serde_json::Value = serde_json::from_str(&text).expect("summary parses");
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
        "env_time_s",
    ] {
        assert!(json.get(key).is_some(), "summary.json lacks {key}");
    }
    for stage in ["approach", "grasp", "retract", "choreographer"] {
        assert!(
            json["train_episodes_by_stage"].get(stage).is_some(),
            "no {stage}"
        );
    }
    assert_eq!(json["eval_ci95"].as_array().map(Vec::len), Some(2));
    // The pipeline stage ran and, its weak heads never succeeding, spent its budget
    // without evidence (recorded as none, never as proven); the heads' expert-sequenced
    // figure is on the final evaluation's episodes; the profile is recorded.
    assert_eq!(json["train_episodes_by_stage"]["pipeline"], 4);
    assert!(json["heads_evidence"].is_null(), "{json}");
    assert_eq!(
        json["behaviours_expert_sequenced_episodes"],
        config.final_eval_episodes
    );
    assert_eq!(json["profile"]["name"], "ideal");
    // No periodic evaluation of 4 episodes can pass, so the choreographer spends its budget
    // unconfirmed, and the arbiter it ships is measured once more, in full, on the fresh
    // block its first confirmation would have taken.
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
        ("policy-f32.blob", "F32", summary.eval_success_rate),
        ("policy-int8.blob", "Int8", summary.eval_success_rate_int8),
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
        assert_eq!(report.success_rate, reported, "{name}");
    }
    // The f32 blob is the checkpoint, exactly.
    let re_encoded = export::encode(&checkpoint, export::Precision::F32).expect("encode");
    assert_eq!(
        re_encoded,
        std::fs::read(dir.path().join("policy-f32.blob")).expect("blob")
    );

    let metrics = std::fs::read_to_string(dir.path().join("metrics.csv")).expect("metrics.csv");
    assert!(metrics.lines().count() > summary.train_episodes_total - config.bc.warmup_episodes);
    assert!(metrics.lines().any(|l| l.starts_with("choreographer,")));
    let svg = std::fs::read_to_string(dir.path().join("plots/success.svg")).expect("plot");
    assert!(svg.contains("<polyline"));
    let written_config = std::fs::read_to_string(dir.path().join("config.json")).expect("config");
    assert!(written_config.contains("\"separate-freeze\""));
    assert!(written_config.contains("\"train_profile\""));
}
