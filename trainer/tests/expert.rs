//! The hand-engineered expert on a small sample of seeds, in the real simulator.

use policy_core::arch::Behaviour;
use sim_harness::{FetchEnv, Object, RewardKind, Scene, Task, layout};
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
        assert_eq!(report.outcome.episodes, 24);
        assert!(
            report.outcome.success_rate >= 0.95,
            "{}/{}: {}",
            task.name(),
            object.name(),
            report.outcome.success_rate
        );
        assert_eq!(report.outcome.sim_faults, 0);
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

/// A policy input built by hand: the block at `object`, the gripper at `gripper`, the
/// fingers `width` apart, the goal at `goal`, the block square to the fingers.
fn state(gripper: [f32; 3], object: [f32; 3], width: f32, goal: [f32; 3]) -> [f32; 28] {
    let mut input = [0.0f32; 28];
    for k in 0..3 {
        input[layout::GRIP_POS.start + k] = gripper[k];
        input[layout::OBJECT_POS.start + k] = object[k];
        input[layout::OBJECT_REL_POS.start + k] = object[k] - gripper[k];
        input[layout::DESIRED_GOAL.start + k] = goal[k];
    }
    input[layout::GRIPPER_STATE.start] = width / 2.0;
    input[layout::GRIPPER_STATE.start + 1] = width / 2.0;
    input
}

#[test]
fn preconditions_follow_the_geometry_of_hand_built_states() {
    let rest = 0.425;
    let expert = Expert::new(Object::Cube, f64::from(rest), ExpertConfig::default());
    let block = [1.3, 0.75, rest];
    let far_goal = [1.2, 0.9, rest + 0.2];
    let open = 0.1;
    let closed = 0.04;
    let cases = [
        // 10 cm to the side and above: approach.
        (
            "far",
            state([1.4, 0.75, rest + 0.1], block, open, far_goal),
            Behaviour::Approach,
        ),
        // 5 mm off in xy, 3 cm above, fingers open: aligned, so grasp descends.
        (
            "aligned above",
            state([1.305, 0.75, rest + 0.03], block, open, far_goal),
            Behaviour::Grasp,
        ),
        // Aligned but 10 cm above: still approach (must come down to hover first).
        (
            "too high",
            state([1.3, 0.75, rest + 0.1], block, open, far_goal),
            Behaviour::Approach,
        ),
        // Fingers closed on the block, resting on the table: grasp (it must lift).
        (
            "held on table",
            state(block, block, closed, far_goal),
            Behaviour::Grasp,
        ),
        // Held and 5 cm up: retract carries it to the goal.
        (
            "held and lifted",
            {
                let up = [block[0], block[1], rest + 0.05];
                state(up, up, closed, far_goal)
            },
            Behaviour::Retract,
        ),
        // Held on the table right under a goal on the table: retract (placing, not lifting).
        (
            "placed on goal",
            state(block, block, closed, [1.31, 0.75, rest]),
            Behaviour::Retract,
        ),
        // Fingers closed but the block 5 cm away: not held, so approach.
        (
            "closed, missed",
            state([1.35, 0.75, rest], block, closed, far_goal),
            Behaviour::Approach,
        ),
    ];
    for (name, input, expected) in cases {
        for b in Behaviour::ALL {
            assert_eq!(
                expert.precondition(b, &input),
                b == expected,
                "{name}: precondition of {b:?}"
            );
        }
    }
}

#[test]
fn phases_follow_the_episode_in_order() {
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

#[test]
fn the_expert_renders_to_a_gif_and_a_bad_path_leaves_nothing() {
    use sim_harness::{Object, Task};
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("expert.gif");
    trainer::expert_eval::render_expert((Task::Rotated, Object::Cube), 1, true, 1, &out)
        .expect("render the expert");
    let bytes = std::fs::read(&out).expect("gif written");
    assert!(bytes.starts_with(b"GIF89a"), "not a GIF");
    assert!(
        bytes.len() > 10_000,
        "{} bytes: frames missing",
        bytes.len()
    );
    let missing = dir.path().join("no-such-dir").join("expert.gif");
    let err =
        trainer::expert_eval::render_expert((Task::Rotated, Object::Cube), 1, true, 1, &missing);
    assert!(err.is_err(), "a missing directory is an error");
    assert!(!missing.exists());
}

/// After a knock the block lies on the table and the gripper sets off from carrying height.
/// The nominal approach sweeps the open fingers through the block: on these episodes it
/// pushes the block off the table (the first) or drags it round until the yaw command
/// saturates (the second). The teacher of knock-trained runs keeps a transit clearance
/// and finishes both; without knocks it is the nominal expert.
#[test]
fn the_knock_teacher_clears_the_block_the_nominal_approach_pushes() {
    use sim_harness::conditions::{Perturbation, Profile};
    use sim_harness::rollout::{Conditions, run_episode_in};
    let scene = Scene::load(Object::Cube).expect("scene");
    let mut env = FetchEnv::new(&scene, Task::Rotated, RewardKind::Sparse).expect("env");
    let rest = scene.initial().height_offset;
    let mut run = |config: ExpertConfig, seed: u64| {
        let expert = Expert::new(Object::Cube, rest, config);
        let mut controller = move |x: &trainer::expert::Input| expert.act(x);
        let mut conditions = Conditions::new(Profile::ideal(), Perturbation::Knock, Object::Cube);
        let r = run_episode_in(&mut env, &mut controller, seed, &mut conditions).expect("episode");
        assert_eq!(r.steps, sim_harness::conditions::KNOCK_EPISODE_STEPS);
        r.success
    };
    for seed in [7_889_656_677_536_811_125, 431_836_035_165_423_129] {
        assert!(!run(ExpertConfig::default(), seed), "seed {seed}");
        assert!(
            run(ExpertConfig::teaching(Perturbation::Knock), seed),
            "seed {seed}"
        );
    }
    let nominal = ExpertConfig::teaching(Perturbation::None);
    assert_eq!(
        nominal.transit_clearance,
        ExpertConfig::default().transit_clearance
    );
}
