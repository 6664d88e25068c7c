//! Parity on small random-weight models: a model against itself is perfect, int8 over the
//! in-process firmware equals int8 in process, and bad inputs are refused.

use policy_core::{BlobError, ModelKind, Precision};
use sim_harness::link::{ControllerSpec, LinkOptions};
use sim_harness::parity::{self, ParityConfig, ParityReport, Thresholds};
use sim_harness::{BlobRole, Object, RunError, Task};

use sim_harness::rollout::Conditions;

mod common;

fn blob(kind: ModelKind, precision: Precision) -> Vec<u8> {
    export::encode(&export::Checkpoint::random(kind, 41), precision).unwrap()
}

fn report(
    candidate: &[u8],
    reference: &[u8],
    controller: &ControllerSpec,
    n: usize,
) -> Result<ParityReport, RunError> {
    let cfg = ParityConfig {
        scene: common::scene(Object::Cube),
        task: Task::Rotated,
        candidate,
        reference,
        controller,
        link: LinkOptions::default(),
        conditions: &Conditions::ideal(Object::Cube),
        threads: 2,
        thresholds: Thresholds::default(),
    };
    parity::run(&cfg, 9, &sim_harness::seeds::harness_episode_seeds(9, n))
}

#[test]
fn a_model_against_itself_is_perfect() {
    for kind in [ModelKind::Deployed, ModelKind::EndToEnd] {
        let f32 = blob(kind, Precision::F32);
        let r = report(&f32, &f32, &ControllerSpec::Loopback, 4).unwrap();
        assert_eq!(r.success_delta_pp, 0.0);
        assert_eq!(r.behaviour_agreement, 1.0);
        assert_eq!(r.action_abs_err.max, 0.0);
        assert_eq!(r.divergence.episodes_diverged, 0);
        assert_eq!(r.divergence.identical_episodes, 4);
        assert_eq!(r.open_loop_steps, 200);
        assert_eq!(r.arbiter, kind == ModelKind::Deployed);
        assert!(r.passed && r.failures.is_empty());
        assert!(r.latency.is_some_and(|l| l.p99_us.is_some()));
    }
}

#[test]
fn int8_over_loopback_equals_int8_in_process() {
    let (c, r) = (
        blob(ModelKind::Deployed, Precision::Int8),
        blob(ModelKind::Deployed, Precision::F32),
    );
    let a = report(&c, &r, &ControllerSpec::Inproc, 6).unwrap();
    let mut b = report(&c, &r, &ControllerSpec::Loopback, 6).unwrap();
    assert!(
        a.action_abs_err.max > 0.0,
        "int8 differs from f32 somewhere"
    );
    assert!(a.action_abs_err.mean < 0.05, "{:?}", a.action_abs_err);
    assert_eq!(b.link.harness_safe, 0);
    b.controller = a.controller.clone();
    b.latency = a.latency;
    b.link = a.link.clone();
    assert_eq!(a, b);
    // The JSON carries the contract's fields.
    let json = serde_json::to_value(&a).unwrap();
    for k in [
        "episodes",
        "reference_success",
        "candidate_success",
        "success_delta_pp",
        "behaviour_agreement",
        "sim_faults",
    ] {
        assert!(json.get(k).is_some(), "{k}");
    }
    for k in ["max", "mean", "p99"] {
        assert!(json["action_abs_err"].get(k).is_some(), "{k}");
    }
}

#[test]
fn thresholds_decide_pass_and_fail() {
    let (c, r) = (
        blob(ModelKind::Deployed, Precision::Int8),
        blob(ModelKind::Deployed, Precision::F32),
    );
    let ideal = Conditions::ideal(Object::Cube);
    let cfg = |t| ParityConfig {
        scene: common::scene(Object::Cube),
        task: Task::Rotated,
        candidate: &c,
        reference: &r,
        controller: &ControllerSpec::Inproc,
        link: LinkOptions::default(),
        conditions: &ideal,
        threads: 2,
        thresholds: t,
    };
    let seeds = sim_harness::seeds::harness_episode_seeds(9, 3);
    let strict = parity::run(
        &cfg(Thresholds {
            max_delta_pp: 1.0,
            min_agreement: 1.01,
        }),
        9,
        &seeds,
    )
    .unwrap();
    assert!(!strict.passed && strict.failures.len() == 1);
    let lax = parity::run(
        &cfg(Thresholds {
            max_delta_pp: 100.0,
            min_agreement: 0.0,
        }),
        9,
        &seeds,
    )
    .unwrap();
    assert!(lax.passed);
}

#[test]
fn the_reference_must_be_f32_and_of_the_same_kind() {
    let i8 = blob(ModelKind::Deployed, Precision::Int8);
    let err = report(&i8, &i8, &ControllerSpec::Inproc, 1).err();
    assert!(
        matches!(
            err,
            Some(RunError::ReferenceNotF32 {
                precision: Precision::Int8
            })
        ),
        "{err:?}"
    );
    let e2e = blob(ModelKind::EndToEnd, Precision::F32);
    let err = report(&i8, &e2e, &ControllerSpec::Inproc, 1).err();
    assert!(
        matches!(
            err,
            Some(RunError::ReferenceCandidateMismatch {
                reference: ModelKind::EndToEnd,
                candidate: ModelKind::Deployed
            })
        ),
        "{err:?}"
    );
    let message = err.map(|e| e.to_string()).unwrap_or_default();
    assert!(
        message
            .contains("the reference is a `end_to_end` model and the candidate a `deployed` model"),
        "{message}"
    );
}

#[test]
fn a_blob_policy_core_refuses_is_named_by_its_role() {
    let f32 = blob(ModelKind::Deployed, Precision::F32);
    let garbage = b"not a policy blob".as_slice();
    let err = report(&f32, garbage, &ControllerSpec::Inproc, 1).err();
    assert!(
        matches!(
            err,
            Some(RunError::ParityBlob {
                role: BlobRole::Reference,
                source: BlobError::BadMagic
            })
        ),
        "{err:?}"
    );
    let err = report(garbage, &f32, &ControllerSpec::Inproc, 1).err();
    assert!(
        matches!(
            err,
            Some(RunError::ParityBlob {
                role: BlobRole::Candidate,
                ..
            })
        ),
        "{err:?}"
    );
    let message = err.map(|e| e.to_string()).unwrap_or_default();
    assert!(message.starts_with("the candidate blob "), "{message}");
}
