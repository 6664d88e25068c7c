//! Condition profiles on the real Fetch model: dynamics draws change the model of one
//! environment only, knocks really move the block out of the gripper, and the ideal
//! profile leaves every rollout bit-identical.

mod common;

use common::{env, rollout_bits};
use sim_harness::conditions::{
    Dynamics, KnockPlan, Knocker, LIFT_HEIGHT_M, Perturbation, Profile, UnknownProfile,
};
use sim_harness::estimator::{Estimated, for_profile};
use sim_harness::layout::{
    self, ACTION_GRIPPER, ACTION_YAW, OBJECT_REL_POS, OBJECT_YAW, POLICY_ACTION_LEN,
    POLICY_INPUT_LEN,
};
use sim_harness::rollout::{Conditions, Controller, run_episode_in};
use sim_harness::{InitialConditions, Object, Task};

/// Fingers closed, down to the table beside the block, then a sweep through it along +x
/// (open fingers would pass around it).
fn push_actions() -> Vec<Vec<f64>> {
    let mut actions = vec![vec![0.0, 0.0, -1.0, 0.0, -1.0]; 8];
    actions.extend(vec![vec![1.0, 0.0, 0.0, 0.0, -1.0]; 8]);
    actions
}

fn block_after_push(mass: f64, friction: f64) -> [f64; 3] {
    let mut e = env(Task::Rotated, Object::Cube);
    e.set_dynamics(&Dynamics {
        object_mass: mass,
        table_friction: friction,
    })
    .expect("dynamics");
    let home = e.gripper_home();
    let start = InitialConditions {
        object_xy: [home[0] + 0.07, home[1]],
        object_yaw: 0.0,
        goal: [home[0], home[1] + 0.1, e.table_height()],
    };
    let mut last = e.reset_to(&start).expect("reset");
    for a in push_actions() {
        last = e.step(&a).expect("step").observation;
    }
    last.achieved_goal
}

#[test]
fn dynamics_scale_this_environment_only_and_nominal_restores_the_model() {
    let mut scaled = env(Task::Rotated, Object::Cube);
    let untouched = env(Task::Rotated, Object::Cube);
    let (mass, friction) = (scaled.object_mass(), scaled.block_table_friction());
    assert!(mass > 0.0 && friction > 0.0, "{mass} {friction}");
    scaled
        .set_dynamics(&Dynamics {
            object_mass: 1.3,
            table_friction: 0.7,
        })
        .expect("dynamics");
    assert!((scaled.object_mass() - 1.3 * mass).abs() < 1e-12);
    assert!((scaled.block_table_friction() - 0.7 * friction).abs() < 1e-12);
    assert_eq!(
        untouched.object_mass(),
        mass,
        "the shared scene is unchanged"
    );
    // Factors apply to the model as loaded, not cumulatively.
    scaled
        .set_dynamics(&Dynamics {
            object_mass: 0.5,
            table_friction: 1.5,
        })
        .expect("dynamics");
    assert!((scaled.object_mass() - 0.5 * mass).abs() < 1e-12);
    scaled.set_dynamics(&Dynamics::NOMINAL).expect("nominal");
    assert_eq!(scaled.object_mass(), mass);
    assert_eq!(scaled.block_table_friction(), friction);
}

#[test]
fn bad_factors_are_refused() {
    let mut e = env(Task::Rotated, Object::Cube);
    for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let err = e.set_dynamics(&Dynamics {
            object_mass: bad,
            table_friction: 1.0,
        });
        assert!(err.is_err(), "factor {bad} accepted");
    }
    assert_eq!(e.dynamics(), Dynamics::NOMINAL);
}

#[test]
fn nominal_dynamics_leave_rollouts_bit_identical_and_changed_dynamics_change_them() {
    let actions = common::random_actions(Task::Rotated, 30, 4);
    let mut a = env(Task::Rotated, Object::Cube);
    let mut b = env(Task::Rotated, Object::Cube);
    b.set_dynamics(&Dynamics {
        object_mass: 1.5,
        table_friction: 1.5,
    })
    .expect("dynamics");
    b.set_dynamics(&Dynamics::NOMINAL).expect("nominal");
    assert_eq!(
        rollout_bits(&mut a, 21, &actions),
        rollout_bits(&mut b, 21, &actions)
    );
    let nominal = block_after_push(1.0, 1.0);
    let slippery = block_after_push(0.5, 0.5);
    assert!(
        nominal[0] > 1.45,
        "the sweep pushes the block along +x: {nominal:?}"
    );
    let moved = (nominal[0] - slippery[0]).abs() + (nominal[1] - slippery[1]).abs();
    assert!(
        moved > 1e-3,
        "pushing a lighter, slipperier block ends the same: {nominal:?} {slippery:?}"
    );
}

#[test]
fn a_knock_moves_the_lifted_block_away_from_the_gripper_and_stops_it() {
    let mut e = env(Task::Rotated, Object::Cube);
    let _ = e.reset_seeded(3);
    let plan = KnockPlan::draw(3);
    let mut knocker = Knocker::new(plan);
    let table = e.table_height();
    let held = [
        e.gripper_home()[0],
        e.gripper_home()[1],
        table + 2.0 * LIFT_HEIGHT_M,
    ];
    let resting = [held[0], held[1], table];
    assert!(
        !knocker.after_step(&mut e, &resting),
        "no knock before the lift"
    );
    let mut knocked_after = None;
    for k in 0..=plan.steps_after_lift {
        if knocker.after_step(&mut e, &held) {
            knocked_after = Some(k);
        }
    }
    assert_eq!(knocked_after, Some(plan.steps_after_lift));
    let block = e.observe().achieved_goal;
    let away = (block[0] - held[0]).hypot(block[1] - held[1]);
    assert!(
        away >= 0.1 - 1e-9,
        "the block landed {away} m from the gripper"
    );
    assert!((block[2] - table).abs() < 1e-6, "on the table: {block:?}");
    assert!(!knocker.after_step(&mut e, &held), "one knock per episode");
    let velocity = &e.observe().observation[14..17];
    assert!(velocity.iter().all(|v| v.abs() < 0.02), "{velocity:?}");
}

#[test]
fn profiles_record_themselves_for_run_directories() {
    let json = serde_json::to_value(Profile::realistic()).expect("serialise");
    assert_eq!(json["name"], "realistic");
    assert_eq!(json["delay_steps"], 1);
    assert_eq!(json["sensor"]["object_pos_m"], 0.005);
    assert_eq!(json["dynamics"]["object_mass"], 0.3);
}

fn sim_harness_cli(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_sim-harness"))
        .args(args)
        .output()
        .expect("run sim-harness")
}

#[test]
fn the_conditions_command_records_each_profile_and_refuses_unknown_names() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("conditions.json");
    let blob = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../policy-core/tests/data/deployed-int8.blob"
    );
    let out_arg = out.to_string_lossy().into_owned();
    let bad = sim_harness_cli(&[
        "conditions",
        "--blob",
        blob,
        "--profile",
        "ideal,noisy",
        "--out",
        &out_arg,
    ]);
    assert!(!bad.status.success());
    let stderr = String::from_utf8_lossy(&bad.stderr);
    assert!(stderr.contains("unknown profile `noisy`"), "{stderr}");
    assert!(!out.exists(), "nothing written on a refused command");
    let ok = sim_harness_cli(&[
        "conditions",
        "--blob",
        blob,
        "--profile",
        "ideal,harsh",
        "--episodes",
        "2",
        "--perturb",
        "knock",
        "--out",
        &out_arg,
    ]);
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    let rows: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).expect("read")).expect("json");
    assert_eq!(rows[0]["profile"]["name"], "ideal");
    assert_eq!(rows[1]["profile"]["name"], "harsh");
    assert_eq!(rows[1]["profile"]["delay_steps"], 2);
    assert_eq!(rows[1]["perturbation"], "knock");
    assert_eq!(rows[1]["episodes"], 2);
}

/// Reaches for the block (and turns to its yaw) from whatever it is given, and keeps
/// every input it was given.
#[derive(Default)]
struct Reacher {
    inputs: Vec<[f32; POLICY_INPUT_LEN]>,
}

impl Controller for Reacher {
    fn act(&mut self, input: &[f32; POLICY_INPUT_LEN]) -> [f32; POLICY_ACTION_LEN] {
        self.inputs.push(*input);
        let mut action = [0.0; POLICY_ACTION_LEN];
        for (a, k) in action.iter_mut().zip(OBJECT_REL_POS) {
            *a = (10.0 * input[k]).clamp(-1.0, 1.0);
        }
        action[ACTION_YAW] = input[OBJECT_YAW].clamp(-1.0, 1.0);
        action[ACTION_GRIPPER] = 1.0;
        action
    }
}

#[test]
fn a_profile_with_the_estimator_gives_the_controller_the_estimate_of_what_it_senses() {
    let (task, object) = (Task::Rotated, Object::Cube);
    let run = |profile: &Profile, wrap: bool| {
        let mut env = env(task, object);
        let mut conditions = Conditions::new(profile.clone(), Perturbation::None, object);
        let config = for_profile(profile, object.yaw_period(), true);
        let mut wrapped = Estimated::new(config, Reacher::default());
        let mut plain = Reacher::default();
        let controller: &mut dyn Controller = if wrap { &mut wrapped } else { &mut plain };
        let result = run_episode_in(&mut env, controller, 21, &mut conditions).expect("episode");
        let inputs = if wrap {
            wrapped.inner.inputs
        } else {
            plain.inputs
        };
        (result.first_success_step, result.steps, inputs)
    };
    let realistic = Profile::named("realistic+estimator").expect("a profile name");
    assert!(realistic.estimator && !realistic.same_conditions(&Profile::realistic()));
    // The same as the controller wrapped in the estimator under the plain profile ...
    let behind = run(&realistic, false);
    assert_eq!(behind, run(&Profile::realistic(), true));
    // ... which is not what the sensor reports ...
    assert_ne!(behind.2, run(&Profile::realistic(), false).2);
    // ... and, when the sensor is exact and immediate, the sensor's positions with
    // velocities of the estimator's own (finite differences), so the episode goes as it
    // would without it while the velocity entries do not.
    let ideal = Profile::ideal().with_estimator();
    assert_eq!(ideal.name, "ideal+estimator");
    let (behind, plain) = (run(&ideal, false), run(&Profile::ideal(), false));
    assert_eq!((behind.0, behind.1), (plain.0, plain.1));
    let (b, p) = (&behind.2[1], &plain.2[1]);
    for i in layout::GRIP_POS.chain(layout::OBJECT_POS) {
        assert!(
            (b[i] - p[i]).abs() < 1e-6,
            "entry {i}: {} vs {}",
            b[i],
            p[i]
        );
    }
    assert_ne!(b[layout::GRIP_VELP], p[layout::GRIP_VELP]);
    assert_eq!(
        Profile::named("noisy+estimator"),
        Err(UnknownProfile("noisy+estimator".into()))
    );
}
