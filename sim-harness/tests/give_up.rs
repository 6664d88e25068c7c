//! Parallel episodes that give up after too many failures return exactly what a serial
//! run stopped at the deciding failure returns, whatever the thread count.

use policy_core::Policy;
use sim_harness::conditions::{Perturbation, Profile};
use sim_harness::rollout::{
    Conditions, PolicyController, Sequencing, run_episodes_in, run_episodes_until_failures,
};
use sim_harness::seeds::harness_episode_seeds;
use sim_harness::{Object, Task};

mod common;

#[test]
fn giving_up_keeps_the_serial_prefix_up_to_the_deciding_failure() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../policy-core/tests/data/deployed-int8.blob"
    );
    let blob = std::fs::read(path).unwrap();
    let policy = Policy::from_blob(&blob).unwrap();
    let make = || PolicyController::new(policy, Sequencing::Arbiter);
    let scene = common::scene(Object::Cube);
    // The harsh profile makes the test blob fail often, but not always (on these seeds:
    // the assertion below checks it).
    let conditions = Conditions::new(Profile::harsh(), Perturbation::None, Object::Cube);
    let seeds = harness_episode_seeds(1, 24);
    let serial = run_episodes_in(scene, Task::Rotated, &seeds, 1, make, &conditions).unwrap();
    let failures: Vec<usize> = (0..serial.len()).filter(|&i| !serial[i].success).collect();
    assert!(
        failures.len() > 3 && failures.len() < serial.len(),
        "the test needs a mix of outcomes: {} failures of {}",
        failures.len(),
        serial.len()
    );
    for max_failures in [0, 3] {
        let deciding = failures[max_failures];
        for threads in [1, 2] {
            let given_up = run_episodes_until_failures(
                scene,
                Task::Rotated,
                &seeds,
                threads,
                make,
                &conditions,
                Some(max_failures),
            )
            .unwrap();
            assert_eq!(
                given_up,
                serial[..=deciding],
                "{max_failures} allowed, {threads} threads"
            );
        }
    }
    // A run that never fails often enough is the full run.
    let all = run_episodes_until_failures(
        scene,
        Task::Rotated,
        &seeds,
        2,
        make,
        &conditions,
        Some(failures.len()),
    )
    .unwrap();
    assert_eq!(all, serial);
}
