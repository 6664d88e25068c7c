//! The fault path: a forced non-finite state ends the episode as a simulator fault, the fault
//! is counted, and the next reset is clean and exactly a fresh environment's.

mod common;

use sim_harness::{Object, SimError, SimFault, Task};

fn all_finite(o: &sim_harness::Observation) -> bool {
    o.observation
        .iter()
        .chain(&o.achieved_goal)
        .chain(&o.desired_goal)
        .all(|v| v.is_finite())
}

#[test]
fn a_non_finite_state_is_a_fault_and_the_env_recovers() {
    for task in [Task::GymV4, Task::Rotated] {
        let actions = common::random_actions(task, 50, 5);
        let mut env = common::env(task, Object::Cube);
        assert_eq!(env.fault_count(), 0);
        env.reset_seeded(17);
        for a in &actions[..3] {
            assert!(env.step(a).unwrap().fault.is_none());
        }
        env.inject_nonfinite_state();
        let s = env
            .step(&actions[3])
            .expect("a fault is reported, not an error");
        let fault = s.fault.clone().expect("the non-finite state is detected");
        eprintln!("{task:?}: fault {fault:?}");
        assert!(matches!(
            fault,
            SimFault::Warning(_) | SimFault::NonFiniteState
        ));
        assert!(s.truncated, "a fault ends the episode");
        assert_eq!(env.fault_count(), 1);
        assert!(matches!(env.step(&actions[4]), Err(SimError::EpisodeOver)));

        // The next reset is clean: finite, and identical to a fresh environment's.
        let recovered = env.reset_seeded(23);
        assert!(all_finite(&recovered));
        let mut fresh = common::env(task, Object::Cube);
        let expected = common::rollout_bits(&mut fresh, 23, &actions);
        let mut got = vec![common::obs_bits(&recovered)];
        for a in &actions {
            let s = env.step(a).unwrap();
            assert!(s.fault.is_none(), "no lingering fault after the reset");
            got.push(common::step_bits(&s));
        }
        assert_eq!(
            got, expected,
            "{task:?}: the recovered episode equals a fresh one"
        );
        assert_eq!(env.fault_count(), 1, "the count survives resets");

        // Faults keep being counted.
        env.reset();
        env.inject_nonfinite_state();
        assert!(env.step(&actions[0]).unwrap().fault.is_some());
        assert_eq!(env.fault_count(), 2);
        assert_eq!(fresh.fault_count(), 0);
    }
}

#[test]
fn a_fault_on_the_first_step_after_reset_is_caught() {
    let mut env = common::env(Task::Rotated, Object::Bar);
    env.reset_seeded(1);
    env.inject_nonfinite_state();
    let s = env.step(&[0.0; 5]).unwrap();
    assert!(s.fault.is_some() && s.truncated);
    assert_eq!(env.steps(), 1);
    let o = env.reset();
    assert!(all_finite(&o));
    assert!(env.step(&[0.0; 5]).unwrap().fault.is_none());
}
