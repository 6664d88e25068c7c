//! Scenario validation and action checking: every bad input is a typed error that names the
//! problem, and a rejected input changes nothing.

mod common;

use sim_harness::env::{MAX_EPISODE_STEPS, TABLE_X, TABLE_Y};
use sim_harness::scenario::Scenario;
use sim_harness::{InitialConditions, Object, SimError, Task};

fn action_list(n: usize, len: usize) -> String {
    let one = format!("[{}]", vec!["0.1"; len].join(","));
    format!("[{}]", vec![one; n].join(","))
}

fn scenario_json(xy: &str, yaw: Option<&str>, goal: &str, actions: &str) -> String {
    let yaw = yaw
        .map(|y| format!(r#""object_yaw": {y}, "#))
        .unwrap_or_default();
    format!(r#"{{"object_xy": {xy}, {yaw}"goal": {goal}, "actions": {actions}}}"#)
}

/// Parses and expects a `SimError::Scenario` whose message contains every one of `needles`.
fn rejects(json: &str, task: Task, needles: &[&str]) {
    match Scenario::parse(json, task) {
        Err(SimError::Scenario(msg)) => {
            for needle in needles {
                assert!(
                    msg.contains(needle),
                    "message `{msg}` should mention `{needle}`"
                );
            }
        }
        other => panic!("{json} for {task:?}: expected a scenario error, got {other:?}"),
    }
}

const XY: &str = "[1.25, 0.7]";
const GOAL: &str = "[1.3, 0.8, 0.5]";

#[test]
fn a_valid_scenario_parses() {
    let s = Scenario::parse(
        &scenario_json(XY, Some("0.5"), GOAL, &action_list(3, 5)),
        Task::Rotated,
    )
    .unwrap();
    assert_eq!(
        s.conditions,
        InitialConditions {
            object_xy: [1.25, 0.7],
            object_yaw: 0.5,
            goal: [1.3, 0.8, 0.5]
        }
    );
    assert_eq!(s.actions, vec![vec![0.1; 5]; 3]);
    let s = Scenario::parse(&scenario_json(XY, None, GOAL, "[]"), Task::GymV4).unwrap();
    assert_eq!(s.conditions.object_yaw, 0.0);
    assert!(s.actions.is_empty());
    // Exactly one episode of actions is allowed.
    Scenario::parse(
        &scenario_json(XY, None, GOAL, &action_list(MAX_EPISODE_STEPS, 4)),
        Task::GymV4,
    )
    .unwrap();
}

#[test]
fn malformed_json_is_named() {
    rejects("{", Task::GymV4, &["malformed scenario JSON"]);
    rejects("[1, 2]", Task::GymV4, &["malformed"]);
    rejects(
        &scenario_json(XY, None, GOAL, "[[0.1, 0.1, 0.1, NaN]]"),
        Task::GymV4,
        &["malformed"],
    );
    rejects(
        &scenario_json("[1.25, \"x\"]", None, GOAL, "[]"),
        Task::GymV4,
        &["malformed"],
    );
    // 1e400 does not fit an f64: serde_json refuses it rather than reading infinity.
    rejects(
        &scenario_json("[1e400, 0.7]", None, GOAL, "[]"),
        Task::GymV4,
        &["malformed"],
    );
}

#[test]
fn missing_and_unknown_fields_are_named() {
    rejects(
        r#"{"object_xy": [1.25, 0.7], "actions": []}"#,
        Task::GymV4,
        &["missing field `goal`"],
    );
    rejects(
        r#"{"goal": [1.3, 0.8, 0.5], "actions": []}"#,
        Task::GymV4,
        &["missing field `object_xy`"],
    );
    let extra = r#"{"object_xy": [1.25, 0.7], "goal": [1.3, 0.8, 0.5], "actions": [], "speed": 2}"#;
    rejects(extra, Task::GymV4, &["unknown field `speed`"]);
}

#[test]
fn wrong_lengths_are_named() {
    rejects(
        &scenario_json("[1.25, 0.7, 0.4]", None, GOAL, "[]"),
        Task::GymV4,
        &["object_xy has 3 numbers, expected 2"],
    );
    rejects(
        &scenario_json("[1.25]", None, GOAL, "[]"),
        Task::GymV4,
        &["object_xy has 1 numbers"],
    );
    rejects(
        &scenario_json(XY, None, "[1.3, 0.8]", "[]"),
        Task::GymV4,
        &["goal has 2 numbers, expected 3"],
    );
    // gym-v4 takes 4 components, rotated 5; the message names the action and the task.
    rejects(
        &scenario_json(XY, None, GOAL, &action_list(2, 5)),
        Task::GymV4,
        &["action 0 has 5 components", "gym-v4", "4"],
    );
    rejects(
        &scenario_json(XY, None, GOAL, &action_list(2, 4)),
        Task::Rotated,
        &["action 0 has 4 components", "rotated", "5"],
    );
    let mixed = "[[0.1, 0.1, 0.1, 0.1], [0.1, 0.1, 0.1], [0.1, 0.1, 0.1, 0.1]]";
    rejects(
        &scenario_json(XY, None, GOAL, mixed),
        Task::GymV4,
        &["action 1 has 3 components"],
    );
}

#[test]
fn object_yaw_is_only_for_rotated() {
    rejects(
        &scenario_json(XY, Some("0.3"), GOAL, "[]"),
        Task::GymV4,
        &["object_yaw", "rotated"],
    );
    let mut env = common::env(Task::GymV4, Object::Cube);
    let c = InitialConditions {
        object_xy: [1.25, 0.7],
        object_yaw: 0.3,
        goal: [1.3, 0.8, 0.5],
    };
    match env.reset_to(&c) {
        Err(SimError::Scenario(msg)) => assert!(msg.contains("object_yaw"), "{msg}"),
        other => panic!("expected a scenario error, got {other:?}"),
    }
}

#[test]
fn too_many_actions_are_named() {
    let json = scenario_json(XY, None, GOAL, &action_list(MAX_EPISODE_STEPS + 1, 4));
    rejects(&json, Task::GymV4, &["51 actions", "50 steps"]);
}

#[test]
fn objects_off_the_table_are_rejected_on_reset() {
    let mut env = common::env(Task::Rotated, Object::Cube);
    let on = |x: f64, y: f64| InitialConditions {
        object_xy: [x, y],
        object_yaw: 0.0,
        goal: [1.3, 0.75, 0.5],
    };
    for (x, y) in [
        (2.0, 0.75),
        (TABLE_X.0 - 0.01, 0.75),
        (TABLE_X.1 + 0.01, 0.75),
        (1.3, TABLE_Y.0 - 0.01),
        (1.3, TABLE_Y.1 + 0.01),
        (-1.3, -0.75),
    ] {
        // A scenario with such an object parses (the shape is right) but does not reset.
        let json = scenario_json(&format!("[{x}, {y}]"), None, GOAL, "[]");
        let scenario = Scenario::parse(&json, Task::Rotated).unwrap();
        match env.reset_to(&scenario.conditions) {
            Err(SimError::Scenario(msg)) => {
                assert!(msg.contains("off the table"), "{msg}");
                assert!(
                    msg.contains(&format!("({x}, {y})")),
                    "the message gives the position: {msg}"
                );
            }
            other => panic!("({x}, {y}): expected off-table error, got {other:?}"),
        }
        // The rejected reset did not start an episode.
        assert!(matches!(env.step(&[0.0; 5]), Err(SimError::EpisodeOver)));
    }
    for (x, y) in [
        (1.3, 0.75),
        (TABLE_X.0 + 0.01, TABLE_Y.0 + 0.01),
        (TABLE_X.1 - 0.01, TABLE_Y.1 - 0.01),
    ] {
        env.reset_to(&on(x, y))
            .unwrap_or_else(|e| panic!("({x}, {y}) is on the table: {e}"));
    }
}

#[test]
fn non_finite_initial_conditions_are_rejected_on_reset() {
    let mut env = common::env(Task::Rotated, Object::Cube);
    for c in [
        InitialConditions {
            object_xy: [f64::NAN, 0.75],
            object_yaw: 0.0,
            goal: [1.3, 0.75, 0.5],
        },
        InitialConditions {
            object_xy: [1.3, 0.75],
            object_yaw: f64::INFINITY,
            goal: [1.3, 0.75, 0.5],
        },
        InitialConditions {
            object_xy: [1.3, 0.75],
            object_yaw: 0.0,
            goal: [1.3, f64::NEG_INFINITY, 0.5],
        },
    ] {
        match env.reset_to(&c) {
            Err(SimError::Scenario(msg)) => assert!(msg.contains("non-finite"), "{msg}"),
            other => panic!("{c:?}: expected a non-finite error, got {other:?}"),
        }
    }
}

#[test]
fn bad_actions_are_typed_errors_and_change_nothing() {
    let mut env = common::env(Task::GymV4, Object::Cube);
    // Before any reset there is no episode.
    assert!(matches!(env.step(&[0.0; 4]), Err(SimError::EpisodeOver)));
    let reset = env.reset_seeded(3);
    let cases: [(&[f64], &str); 6] = [
        (
            &[0.0, 0.0, f64::NAN, 0.0],
            "component 2 is not finite (NaN)",
        ),
        (
            &[f64::INFINITY, 0.0, 0.0, 0.0],
            "component 0 is not finite (inf)",
        ),
        (
            &[0.0, 0.0, 0.0, f64::NEG_INFINITY],
            "component 3 is not finite (-inf)",
        ),
        (
            &[0.0, 0.0, 0.0],
            "action has 3 components but task `gym-v4` takes 4",
        ),
        (
            &[0.0; 5],
            "action has 5 components but task `gym-v4` takes 4",
        ),
        (&[], "action has 0 components"),
    ];
    for (action, needle) in cases {
        let err = env.step(action).expect_err("a bad action is an error");
        match (&err, action.len()) {
            (SimError::NonFiniteAction { index, value }, 4) => {
                assert!(!value.is_finite());
                assert_eq!(*index, action.iter().position(|v| !v.is_finite()).unwrap());
            }
            (
                SimError::ActionLength {
                    task,
                    expected,
                    got,
                },
                n,
            ) => {
                assert_eq!((*task, *expected, *got), ("gym-v4", 4, n));
            }
            _ => panic!("{action:?}: unexpected error {err:?}"),
        }
        assert!(
            err.to_string().contains(needle),
            "`{err}` should contain `{needle}`"
        );
        assert_eq!(env.steps(), 0, "a rejected action takes no step");
        assert_eq!(
            common::obs_bits(&env.observe()),
            common::obs_bits(&reset),
            "state unchanged"
        );
    }
    let mut rotated = common::env(Task::Rotated, Object::Cube);
    rotated.reset_seeded(3);
    let err = rotated.step(&[0.0; 4]).unwrap_err();
    assert!(err.to_string().contains("task `rotated` takes 5"), "{err}");
    assert!(matches!(
        rotated.step(&[0.0, 0.0, 0.0, f64::NAN, 0.0]),
        Err(SimError::NonFiniteAction { index: 3, .. })
    ));
    // A good action still works after the rejected ones.
    env.step(&[0.0; 4]).unwrap();
    assert_eq!(env.steps(), 1);
}

#[test]
fn out_of_range_actions_are_clipped() {
    let mut a = common::env(Task::Rotated, Object::Cube);
    let mut b = common::env(Task::Rotated, Object::Cube);
    let big = common::rollout_bits(&mut a, 8, &vec![vec![5.0, -7.0, 1e300, 3.0, -2.0]; 6]);
    let unit = common::rollout_bits(&mut b, 8, &vec![vec![1.0, -1.0, 1.0, 1.0, -1.0]; 6]);
    assert_eq!(big, unit);
}

#[test]
fn episodes_truncate_after_fifty_steps() {
    let mut env = common::env(Task::GymV4, Object::Cube);
    env.reset_seeded(4);
    for t in 1..=MAX_EPISODE_STEPS {
        let s = env.step(&[0.1, 0.0, 0.0, 0.0]).unwrap();
        assert_eq!(s.truncated, t == MAX_EPISODE_STEPS, "step {t}");
        assert!(s.fault.is_none());
        assert_eq!(env.steps(), t);
    }
    let err = env.step(&[0.0; 4]).unwrap_err();
    assert!(matches!(err, SimError::EpisodeOver));
    assert!(err.to_string().contains("episode is over"), "{err}");
    // A reset starts a new episode.
    env.reset();
    assert_eq!(env.steps(), 0);
    env.step(&[0.0; 4]).unwrap();
}

#[test]
fn unknown_task_and_object_names_are_named() {
    let err = "sideways".parse::<Task>().unwrap_err();
    assert!(matches!(&err, SimError::UnknownTask(t) if t == "sideways"));
    assert!(err.to_string().contains("unknown task `sideways`"), "{err}");
    let err = "sphere".parse::<Object>().unwrap_err();
    assert!(err.to_string().contains("unknown object `sphere`"), "{err}");
    assert_eq!("gym-v4".parse::<Task>().unwrap(), Task::GymV4);
    assert_eq!("rotated".parse::<Task>().unwrap(), Task::Rotated);
    assert_eq!("bar".parse::<Object>().unwrap(), Object::Bar);
}
