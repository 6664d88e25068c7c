//! What `step` promises: refusal of bad input without touching the state, the safe action,
//! which head acts for each model kind, and the noise formula.

#![allow(clippy::needless_range_loop)] // index loops read closer to the formulas

mod common;

use common::rng::obs;

use policy_core::{
    Behaviour, Head, ModelKind, Policy, PolicyState, Precision, SAFE_ACTION, StepError, safe_action,
};

fn bits(s: &PolicyState) -> Vec<u32> {
    s.h.iter()
        .chain(&s.c)
        .chain([&s.last_gripper])
        .map(|v| v.to_bits())
        .chain([s.behaviour as u32])
        .collect()
}

#[test]
fn non_finite_input_is_refused_and_state_left_untouched() {
    for name in ["deployed-int8.blob", "deployed-f32.blob"] {
        let blob = common::read(name);
        let p = Policy::from_blob(&blob).unwrap();
        let mut s = PolicyState::new();
        let mut last = 0.0;
        for k in 0..7 {
            last = p.step(&mut s, &obs(k)).unwrap().action[4];
        }
        let before = bits(&s);
        for (index, bad) in [(0, f32::NAN), (7, f32::INFINITY), (27, f32::NEG_INFINITY)] {
            let mut o = obs(99);
            o[index] = bad;
            assert_eq!(p.step(&mut s, &o), Err(StepError::NonFiniteInput { index }));
            assert_eq!(bits(&s), before, "{name}: state changed after refused step");
        }
        let mut noise = [0.0f32; 5];
        noise[3] = f32::NAN;
        assert_eq!(
            p.step_with_noise(&mut s, &obs(1), &noise),
            Err(StepError::NonFiniteNoise { index: 3 })
        );
        assert_eq!(bits(&s), before);
        // The fallback holds position with the gripper command of the last good step.
        assert_ne!(last, 0.0);
        assert_eq!(s.last_gripper, last);
        assert_eq!(s.safe_action(), [0.0, 0.0, 0.0, 0.0, last]);
    }
    assert_eq!(safe_action(f32::NAN), SAFE_ACTION);
}

#[test]
fn non_finite_result_is_refused_and_state_left_untouched() {
    let blob = common::read("deployed-f32.blob");
    let p = Policy::from_blob(&blob).unwrap();
    let mut s = PolicyState::new();
    s.c[5] = f32::INFINITY; // a corrupted state: the cell update produces NaN
    let before = bits(&s);
    assert_eq!(p.step(&mut s, &obs(1)), Err(StepError::NonFiniteOutput));
    assert_eq!(bits(&s), before);
}

#[test]
fn deployed_step_runs_the_argmax_behaviour_head() {
    for name in ["deployed-f32.blob", "deployed-int8.blob"] {
        let blob = common::read(name);
        let p = Policy::from_blob(&blob).unwrap();
        assert_eq!(p.kind(), ModelKind::Deployed);
        let mut s = PolicyState::new();
        let mut seen = [false; 3];
        for k in 0..300u64 {
            if k.is_multiple_of(50) {
                s.reset();
            }
            let o = obs(k);
            let out = p.step(&mut s, &o).unwrap();
            let b = out.behaviour.unwrap();
            seen[b.index()] = true;
            assert_eq!(s.behaviour, b);
            let psum: f32 = out.probabilities.iter().sum();
            assert!((psum - 1.0).abs() < 1e-5);
            let best = out.probabilities.iter().cloned().fold(0.0, f32::max);
            assert_eq!(out.probabilities[b.index()], best);
            assert!(out.value.is_some_and(f32::is_finite));
            // The step path and the direct head call are the same computation.
            assert_eq!(
                out.action,
                p.head_action(b.head(), &o, None).unwrap().action
            );
        }
        assert!(seen.iter().filter(|&&x| x).count() >= 2, "{name}: {seen:?}");
    }
}

#[test]
fn behaviours_model_runs_the_behaviour_held_in_the_state() {
    let blob = common::read("behaviours-int8.blob");
    let p = Policy::from_blob(&blob).unwrap();
    assert_eq!(
        (p.kind(), p.precision()),
        (ModelKind::Behaviours, Precision::Int8)
    );
    for b in Behaviour::ALL {
        let mut s = PolicyState {
            behaviour: b,
            ..PolicyState::new()
        };
        let o = obs(b as u64);
        let out = p.step(&mut s, &o).unwrap();
        assert_eq!(out.behaviour, Some(b));
        let mut one_hot = [0.0; 3];
        one_hot[b.index()] = 1.0;
        assert_eq!(out.probabilities, one_hot);
        assert_eq!(out.value, None);
        assert_eq!(
            out.action,
            p.head_action(b.head(), &o, None).unwrap().action
        );
        assert_eq!(
            (s.h, s.c),
            ([0.0; 32], [0.0; 32]),
            "no arbiter, no LSTM state"
        );
    }
    assert_eq!(
        p.head_action(Head::EndToEnd, &obs(0), None),
        Err(StepError::HeadMissing {
            head: Head::EndToEnd
        })
    );
}

#[test]
fn end_to_end_model_has_one_head_and_no_arbiter() {
    let blob = common::read("end_to_end-f32.blob");
    let p = Policy::from_blob(&blob).unwrap();
    assert!(p.has_head(Head::EndToEnd) && !p.has_head(Head::Approach));
    let mut s = PolicyState::new();
    let o = obs(4);
    let out = p.step(&mut s, &o).unwrap();
    assert_eq!(
        (out.behaviour, out.value, out.probabilities),
        (None, None, [0.0; 3])
    );
    assert_eq!(
        out.action,
        p.head_action(Head::EndToEnd, &o, None).unwrap().action
    );
    assert_eq!(
        p.head_action(Head::Grasp, &o, None),
        Err(StepError::HeadMissing { head: Head::Grasp })
    );
}

#[test]
fn noise_enters_as_tanh_of_mean_plus_std_times_epsilon() {
    let blob = common::read("deployed-f32.blob");
    let p = Policy::from_blob(&blob).unwrap();
    let o = obs(8);
    let eps = [1.0f32, -0.5, 2.0, 0.0, -1.5];
    let h = p.head_action(Head::Retract, &o, Some(&eps)).unwrap();
    for k in 0..5 {
        let want = (h.mean[k] + h.log_std[k].exp() * eps[k]).tanh();
        assert!((h.action[k] - want).abs() < 1e-6);
        assert!((-5.0..=2.0).contains(&h.log_std[k]));
    }
    // Zero noise is the deterministic action; step_with_noise uses the same formula.
    let z = p.head_action(Head::Retract, &o, Some(&[0.0; 5])).unwrap();
    assert_eq!(
        z.action,
        p.head_action(Head::Retract, &o, None).unwrap().action
    );
    let (mut s1, mut s2) = (PolicyState::new(), PolicyState::new());
    let a = p.step_with_noise(&mut s1, &o, &eps).unwrap();
    let b = a.behaviour.unwrap();
    assert_eq!(
        a.action,
        p.head_action(b.head(), &o, Some(&eps)).unwrap().action
    );
    assert_ne!(a.action, p.step(&mut s2, &o).unwrap().action);
    assert_eq!(
        bits(&s1)[..64],
        bits(&s2)[..64],
        "noise does not touch the LSTM"
    );
}

#[test]
fn steps_are_deterministic_from_a_fresh_state() {
    let blob = common::read("deployed-int8.blob");
    let p = Policy::from_blob(&blob).unwrap();
    let run = || {
        let mut s = PolicyState::new();
        (0..60)
            .map(|k| p.step(&mut s, &obs(k)).unwrap())
            .collect::<Vec<_>>()
    };
    assert_eq!(run(), run());
}
