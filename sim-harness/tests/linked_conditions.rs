//! The linked-run engine under condition profiles: `ideal` is today's linked run bit for
//! bit, the profile's delay is what the link sees, and the conditions are those of the
//! in-process rollout.

use policy_core::Policy;
use sim_harness::conditions::{Perturbation, Profile};
use sim_harness::link::{ControllerSpec, LinkOptions};
use sim_harness::linked::{self, Faults, RunConfig};
use sim_harness::rollout::{Conditions, PolicyController, Sequencing, run_episodes_in};
use sim_harness::{Object, Task};

mod common;

fn deployed_int8() -> Vec<u8> {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../policy-core/tests/data/deployed-int8.blob"
    );
    std::fs::read(path).unwrap()
}

/// The four episode seeds the fingerprint below was measured on: the harness's seeds for
/// `--seed 7` before harness runs ran the trainer's evaluation episodes.
fn fingerprinted_seeds() -> Vec<u64> {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    (0..4).map(|_| rng.random()).collect()
}

fn run(blob: &[u8], controller: &ControllerSpec, conditions: &Conditions) -> linked::Run {
    let cfg = RunConfig {
        scene: common::scene(Object::Cube),
        task: Task::Rotated,
        blob,
        controller,
        link: LinkOptions::default(),
        conditions,
        faults: Faults::default(),
        fault_seed: 7,
        threads: 1,
    };
    linked::run_linked(&cfg, &fingerprinted_seeds()).unwrap()
}

/// FNV-1a over the bits of every input and action of every episode.
fn fingerprint(run: &linked::Run) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for e in &run.episodes {
        let values = e.trace.actions.iter().flatten();
        for a in values.chain(e.trace.inputs.iter().flatten()) {
            h = (h ^ u64::from(a.to_bits())).wrapping_mul(0x0100_0000_01b3);
        }
    }
    h
}

fn conditions(profile: Profile, perturbation: Perturbation) -> Conditions {
    Conditions::new(profile, perturbation, Object::Cube)
}

#[test]
fn an_ideal_linked_run_is_the_old_path_bit_for_bit() {
    let blob = deployed_int8();
    let ideal = Conditions::ideal(Object::Cube);
    let run = run(&blob, &ControllerSpec::Loopback, &ideal);
    // Measured with the engine before it ran under `Conditions` (its own noise and
    // latency model, both off): the same seeds, inputs and actions.
    assert_eq!(fingerprint(&run), 8_214_445_671_031_451_556);
    assert_eq!(run.episodes.len(), 4);
    assert!(run.episodes.iter().all(|e| e.trace.actions.len() == 50));
}

#[test]
fn linked_runs_under_a_profile_equal_the_in_process_rollout_under_it() {
    let blob = deployed_int8();
    let policy = Policy::from_blob(&blob).unwrap();
    let seeds = fingerprinted_seeds();
    for c in [
        Conditions::ideal(Object::Cube),
        conditions(Profile::realistic(), Perturbation::Knock),
        conditions(Profile::harsh(), Perturbation::None),
    ] {
        let linked = run(&blob, &ControllerSpec::Loopback, &c);
        let make = || PolicyController::new(policy, Sequencing::Arbiter);
        let scene = common::scene(Object::Cube);
        let direct = run_episodes_in(scene, Task::Rotated, &seeds, 2, make, &c).unwrap();
        let results: Vec<_> = linked.episodes.iter().map(|e| e.result.clone()).collect();
        assert_eq!(results, direct, "{}", c.profile.name);
    }
    let ideal = run(
        &blob,
        &ControllerSpec::Inproc,
        &Conditions::ideal(Object::Cube),
    );
    let noisy = run(
        &blob,
        &ControllerSpec::Inproc,
        &conditions(Profile::realistic(), Perturbation::None),
    );
    assert_ne!(fingerprint(&ideal), fingerprint(&noisy));
}

#[test]
fn the_link_sees_the_observation_delay_steps_old() {
    let blob = deployed_int8();
    let delayed = conditions(Profile::ideal().with_delay(2), Perturbation::None);
    let run = run(&blob, &ControllerSpec::Inproc, &delayed);
    let mut env = common::env(Task::Rotated, Object::Cube);
    for e in &run.episodes {
        // Replay the applied actions: the true inputs of every step.
        let mut truth = vec![env.reset_to(&e.result.initial).unwrap().policy_input()];
        for a in &e.trace.actions {
            let action = Task::Rotated.from_policy_action(&a.map(f64::from));
            truth.push(env.step(&action).unwrap().observation.policy_input());
        }
        for (t, seen) in e.trace.inputs.iter().enumerate() {
            assert_eq!(
                *seen,
                truth[t.saturating_sub(2)],
                "seed {} step {t}",
                e.result.seed
            );
        }
    }
}
