//! `trainer eval --trace`: traces replay the evaluated episodes step for step.

use sim_harness::conditions::{Perturbation, Profile};
use sim_harness::{Object, Scene, Task};
use trainer::evaluate::{Evaluation, Sequencing};
use trainer::expert::{Expert, ExpertConfig};

fn evaluation(scene: &Scene, profile: Profile) -> Evaluation<'_> {
    Evaluation {
        scene,
        task: Task::Rotated,
        sequencing: Sequencing::Arbiter,
        seed: 5,
        episodes: 3,
        offset: 0,
        threads: 2,
        profile,
        perturbation: Perturbation::Knock,
    }
}

#[test]
fn a_trace_replays_each_evaluated_episode_and_records_what_the_policy_was_given() {
    let scene = Scene::load(Object::Cube).expect("provisioned scene (run `cargo xtask setup`)");
    let expert = Expert::new(
        Object::Cube,
        scene.initial().height_offset,
        ExpertConfig::default(),
    );
    let random = export::Checkpoint::random(policy_core::ModelKind::Deployed, 3);
    let blob = export::encode(&random, policy_core::Precision::F32).expect("blob");
    let realistic = Profile::named("realistic+estimator").expect("profile");
    for (profile, sensed_differs) in [(Profile::ideal(), false), (realistic, true)] {
        let eval = evaluation(&scene, profile);
        let results = eval.results(&blob).expect("evaluation");
        let seeds: Vec<u64> = results.iter().map(|r| r.seed).collect();
        let steps = trainer::trace::trace(&eval, &blob, &seeds, &expert).expect("trace");
        let mut offset = 0;
        for result in &results {
            let episode = &steps[offset..offset + result.steps];
            offset += result.steps;
            assert!(episode.iter().all(|s| s.episode_seed == result.seed));
            assert_eq!(episode.last().map(|s| s.success), Some(result.success));
            let first = episode.iter().position(|s| s.success).map(|i| i + 1);
            assert_eq!(first, result.first_success_step);
            assert!(
                episode
                    .iter()
                    .enumerate()
                    .all(|(i, s)| s.step == i + 1 && s.behaviour.is_some() && !s.refused)
            );
            let differs = episode.iter().any(|s| s.block != s.block_sensed);
            assert_eq!(differs, sensed_differs, "{}", eval.profile.name);
        }
        assert_eq!(offset, steps.len());
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("trace.jsonl");
    let eval = evaluation(&scene, Profile::ideal());
    let steps = trainer::trace::trace(&eval, &blob, &[1, 2], &expert).expect("trace");
    trainer::trace::write_json_lines(&path, &steps).expect("written");
    let text = std::fs::read_to_string(&path).expect("read back");
    assert_eq!(text.lines().count(), steps.len());
    let first: serde_json::Value =
        serde_json::from_str(text.lines().next().expect("a line")).expect("json");
    assert_eq!(first["episode_seed"], 1);
    assert_eq!(first["step"], 1);
    let missing = dir.path().join("no-such-dir").join("trace.jsonl");
    assert!(trainer::trace::write_json_lines(&missing, &steps).is_err());
}
