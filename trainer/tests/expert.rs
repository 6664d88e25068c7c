//! The hand-engineered expert on a small sample of seeds, in the real simulator.

use policy_core::arch::Behaviour;
use sim_harness::{FetchEnv, Object, RewardKind, Scene, Task};
use trainer::expert::{Expert, ExpertConfig};
use trainer::expert_eval::evaluate_expert;

#[test]
fn expert_solves_every_task_on_a_sample_of_seeds() {
    for (task, object) in [
        (Task::GymV4, Object::Cube),
        (Task::Rotated, Object::Cube),
        (Task::Rotated, Object::Bar),
    ] {
        let report = evaluate_expert(task, object, 24, 7, 2, true).expect("expert runs");
        assert_eq!(report.episodes, 24);
        assert!(
            report.success_rate >= 0.95,
            "{}/{}: {}",
            task.name(),
            object.name(),
            report.success_rate
        );
        assert_eq!(report.sim_faults, 0);
        assert_eq!(
            report.by_yaw_bin.iter().map(|b| b.episodes).sum::<usize>(),
            24
        );
    }
}

#[test]
fn without_yaw_alignment_the_bar_fails_when_crosswise() {
    // A bar turned 80° from the fingers cannot be grasped without turning the gripper.
    let scene = Scene::load(Object::Bar).expect("scene");
    let mut env = FetchEnv::new(&scene, Task::Rotated, RewardKind::Sparse).expect("env");
    let run = |align: bool, env: &mut FetchEnv| {
        let config = ExpertConfig {
            align_yaw_enabled: align,
            ..ExpertConfig::default()
        };
        let expert = Expert::new(Object::Bar, scene.initial().height_offset, config);
        let mut conditions = env.sample_initial_conditions();
        conditions.object_yaw = 80f64.to_radians();
        let mut obs = env.reset_to(&conditions).expect("reset");
        loop {
            let action = expert.act(&obs.policy_input()).map(f64::from);
            let step = env
                .step(&Task::Rotated.from_policy_action(&action))
                .expect("step");
            if step.truncated {
                return step.is_success;
            }
            obs = step.observation;
        }
    };
    env.reseed(3);
    assert!(run(true, &mut env), "aligned expert failed");
    env.reseed(3);
    assert!(
        !run(false, &mut env),
        "unaligned expert lifted a crosswise bar"
    );
}

#[test]
fn phases_follow_the_episode_in_order_and_preconditions_match_the_phase() {
    let scene = Scene::load(Object::Cube).expect("scene");
    let expert = Expert::new(
        Object::Cube,
        scene.initial().height_offset,
        ExpertConfig::default(),
    );
    let mut env = FetchEnv::new(&scene, Task::Rotated, RewardKind::Sparse).expect("env");
    let mut obs = env.reset_seeded(5);
    let mut seen = Vec::new();
    loop {
        let input = obs.policy_input();
        let phase = expert.phase(&input);
        if seen.last() != Some(&phase) {
            seen.push(phase);
        }
        for b in Behaviour::ALL {
            assert_eq!(expert.precondition(b, &input), b == phase);
        }
        let step = env
            .step(&Task::Rotated.from_policy_action(&expert.act(&input).map(f64::from)))
            .expect("step");
        if step.truncated {
            assert!(step.is_success);
            break;
        }
        obs = step.observation;
    }
    assert_eq!(
        seen,
        vec![Behaviour::Approach, Behaviour::Grasp, Behaviour::Retract]
    );
}
