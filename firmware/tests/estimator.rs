//! The controller behind policy-core's state estimator: its actions are a host loop's of
//! `Estimator::estimate` → `Policy::step` → `Estimator::commanded` bit for bit, gaps tell
//! the estimator of the hold the host applied, stale frames leave it alone, and `Reset`
//! forgets it.

use firmware::frame::{self, Frame, MAX_FRAME, Payload, Status};
use firmware::{Firmware, MAX_MISSED_STEPS};
use policy_core::estimator::{Estimator, REALISTIC_CUBE};
use policy_core::layout::{
    DESIRED_GOAL, GRIP_POS, GRIPPER_STATE, OBJECT_POS, OBJECT_REL_POS, OBJECT_YAW,
};
use policy_core::{ModelKind, Policy, PolicyState, Precision, safe_action};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn blob(kind: ModelKind, precision: Precision) -> Vec<u8> {
    export::encode(&export::Checkpoint::random(kind, 13), precision).expect("random blob encodes")
}

/// `n` policy inputs of a plausible episode under a noisy sensor: the gripper drifts to
/// the block, closes on it and carries it (so the estimator filters, gates and counts the
/// block as held), with per-step noise of the `realistic` profile's size and an
/// occasional knock (a jump the gate restarts on).
fn episode(seed: u64, n: usize) -> Vec<[f32; 28]> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut noise = |s: f32| rng.random_range(-s..s);
    let block = [1.30f32, 0.75, 0.425];
    (0..n)
        .map(|t| {
            let u = (t as f32 / 20.0).min(1.0);
            let lift = if t > 25 { 0.01 * (t - 25) as f32 } else { 0.0 };
            let grip = [1.20 + 0.10 * u, 0.70 + 0.05 * u, 0.55 - 0.125 * u + lift];
            let mut object = if t > 25 {
                [grip[0], grip[1], grip[2] - 0.005]
            } else {
                block
            };
            if t == 12 {
                object[0] += 0.08; // a knock
            }
            let width = if t > 22 { 0.025 } else { 0.05 };
            let mut x = [0.0f32; 28];
            for k in 0..3 {
                x[GRIP_POS.start + k] = grip[k] + noise(0.001);
                x[OBJECT_POS.start + k] = object[k] + noise(0.005);
                x[OBJECT_REL_POS.start + k] = x[OBJECT_POS.start + k] - x[GRIP_POS.start + k];
                x[DESIRED_GOAL.start + k] = [1.35, 0.80, 0.60][k];
            }
            x[GRIPPER_STATE.start] = width + noise(0.001);
            x[GRIPPER_STATE.start + 1] = width + noise(0.001);
            x[OBJECT_YAW] = 0.3 - 0.01 * t as f32 + noise(0.05);
            x
        })
        .collect()
}

fn request(seq: u32, p: &Payload) -> Vec<u8> {
    let mut buf = [0u8; MAX_FRAME];
    frame::encode(seq, p, &mut buf).unwrap().to_vec()
}

fn only(mut replies: Vec<Frame>) -> Frame {
    assert_eq!(replies.len(), 1, "one reply per request");
    replies.remove(0)
}

/// One request to the firmware behind the estimator, its one reply.
fn ask(fw: &mut Firmware<'_, Estimator>, seq: u32, p: &Payload) -> Frame {
    let mut out = Vec::new();
    fw.feed(&request(seq, p), &mut |r| {
        out.push(frame::decode(r).unwrap())
    });
    only(out)
}

/// The same to the firmware without one.
fn ask_direct(fw: &mut Firmware<'_>, seq: u32, p: &Payload) -> Frame {
    let mut out = Vec::new();
    fw.feed(&request(seq, p), &mut |r| {
        out.push(frame::decode(r).unwrap())
    });
    only(out)
}

fn action(f: &Frame) -> ([f32; 5], Option<u8>, Status) {
    match f.payload {
        Payload::Action {
            action,
            behaviour,
            status,
        } => (action, behaviour, status),
        ref other => panic!("expected an action, got {other:?}"),
    }
}

/// Estimator states compared by their printed form: the same as `==` except that a NaN (a
/// refused reading the state keeps) equals itself. `{:?}` prints each f32 so that it reads
/// back to the same value.
fn same(a: &Estimator, b: &Estimator) -> bool {
    format!("{a:?}") == format!("{b:?}")
}

fn bits(a: [f32; 5]) -> [u32; 5] {
    a.map(f32::to_bits)
}

#[test]
fn actions_behind_the_estimator_are_the_host_loops_bit_for_bit() {
    for precision in [Precision::Int8, Precision::F32] {
        for kind in ModelKind::ALL {
            let blob = blob(kind, precision);
            let policy = Policy::from_blob(&blob).unwrap();
            let mut fw = Firmware::with_estimator(policy, REALISTIC_CUBE);
            let mut plain = Firmware::new(policy);
            let (mut estimator, mut state) = (Estimator::new(REALISTIC_CUBE), PolicyState::new());
            ask(&mut fw, 1, &Payload::Reset);
            ask_direct(&mut plain, 1, &Payload::Reset);
            let (mut changed_inputs, mut changed_actions) = (0, 0);
            for (t, o) in episode(1, 50).into_iter().enumerate() {
                let seq = t as u32 + 2;
                let seen = estimator.estimate(&o);
                let want = policy.step(&mut state, &seen).unwrap();
                estimator.commanded(&want.action);
                let (a, b, s) = action(&ask(&mut fw, seq, &Payload::Observation(o)));
                assert_eq!(s, Status::Ok);
                assert_eq!(bits(a), bits(want.action), "{kind:?} {precision:?} t {t}");
                assert_eq!(b, want.behaviour.map(|b| b.index() as u8));
                assert_eq!(fw.estimator(), &estimator, "t {t}");
                changed_inputs += usize::from(seen.map(f32::to_bits) != o.map(f32::to_bits));
                let (direct, _, _) = action(&ask_direct(&mut plain, seq, &Payload::Observation(o)));
                changed_actions += usize::from(bits(direct) != bits(a));
            }
            // Not vacuous: the estimator changed the inputs and so the actions.
            assert!(changed_inputs >= 49, "{changed_inputs}");
            assert!(changed_actions >= 25, "{kind:?} {changed_actions}");
        }
    }
}

#[test]
fn gaps_tell_the_estimator_of_the_hosts_hold_and_stale_frames_leave_it_alone() {
    let blob = blob(ModelKind::Deployed, Precision::Int8);
    let policy = Policy::from_blob(&blob).unwrap();
    let mut fw = Firmware::with_estimator(policy, REALISTIC_CUBE);
    let (mut estimator, mut state) = (Estimator::new(REALISTIC_CUBE), PolicyState::new());
    let inputs = episode(2, 40);
    ask(&mut fw, 10, &Payload::Reset);
    let mut gripper = 0.0f32;
    // seq 11..: 14-15 lost (gap of 2), 30..49 lost (gap beyond MAX_MISSED_STEPS).
    let mut seq = 10u32;
    let mut stale_checked = false;
    for (t, o) in inputs.iter().enumerate() {
        let jump = match t {
            3 => 3,
            20 => 25,
            _ => 1,
        };
        seq += jump;
        for _ in 1..jump.min(MAX_MISSED_STEPS + 1) {
            estimator.commanded(&safe_action(gripper));
        }
        let seen = estimator.estimate(o);
        let out = policy.step(&mut state, &seen).unwrap();
        let (a, _, s) = action(&ask(&mut fw, seq, &Payload::Observation(*o)));
        if jump > 1 {
            assert_eq!(s, Status::Gap);
            assert_eq!(bits(a), bits(safe_action(gripper)));
        } else {
            assert_eq!(s, Status::Ok);
            assert_eq!(bits(a), bits(out.action), "t {t}");
            gripper = out.action[4];
        }
        estimator.commanded(&a);
        assert_eq!(fw.estimator(), &estimator, "t {t}");
        if t == 8 {
            // A duplicate and an old frame: safe action, estimator and policy untouched.
            let before = fw.estimator().clone();
            for old in [seq, seq - 5] {
                let (_, _, s) = action(&ask(&mut fw, old, &Payload::Observation(inputs[0])));
                assert_eq!(s, Status::Stale);
                assert_eq!(fw.estimator(), &before);
            }
            stale_checked = true;
        }
    }
    assert!(stale_checked);
    let c = fw.counters();
    assert_eq!((c.gaps, c.frames_missed, c.stale), (2, 2 + 24, 2));
}

#[test]
fn refused_inputs_tell_the_estimator_of_the_safe_action() {
    let blob = blob(ModelKind::Deployed, Precision::Int8);
    let policy = Policy::from_blob(&blob).unwrap();
    let mut fw = Firmware::with_estimator(policy, REALISTIC_CUBE);
    let (mut estimator, mut state) = (Estimator::new(REALISTIC_CUBE), PolicyState::new());
    let mut inputs = episode(3, 10);
    // A non-finite finger reading passes the estimator through and is refused.
    inputs[5][GRIPPER_STATE.start] = f32::NAN;
    let (mut gripper, mut refused) = (0.0, 0);
    for (t, o) in inputs.iter().enumerate() {
        let seen = estimator.estimate(o);
        let (a, _, s) = action(&ask(&mut fw, t as u32 + 1, &Payload::Observation(*o)));
        match policy.step(&mut state, &seen) {
            Ok(out) => {
                assert_eq!((bits(a), s), (bits(out.action), Status::Ok));
                gripper = out.action[4];
            }
            Err(_) => {
                // The NaN itself, then the finger velocity differenced from it.
                assert!(t == 5 || t == 6, "t {t}");
                refused += 1;
                assert_eq!((bits(a), s), (bits(safe_action(gripper)), Status::Refused));
            }
        }
        estimator.commanded(&a);
        assert!(same(fw.estimator(), &estimator), "t {t}");
    }
    assert!(refused >= 1);
    assert_eq!(fw.counters().refused, refused);
}

#[test]
fn reset_forgets_the_estimator() {
    let blob = blob(ModelKind::Deployed, Precision::Int8);
    let policy = Policy::from_blob(&blob).unwrap();
    let inputs = episode(4, 30);
    let run = |fw: &mut Firmware<'_, Estimator>, base: u32| {
        ask(fw, base, &Payload::Reset);
        assert_eq!(fw.estimator(), &Estimator::new(REALISTIC_CUBE));
        (0..inputs.len())
            .map(|i| {
                bits(
                    action(&ask(
                        fw,
                        base + 1 + i as u32,
                        &Payload::Observation(inputs[i]),
                    ))
                    .0,
                )
            })
            .collect::<Vec<_>>()
    };
    let mut fw = Firmware::with_estimator(policy, REALISTIC_CUBE);
    let first = run(&mut fw, 100);
    assert_ne!(fw.estimator(), &Estimator::new(REALISTIC_CUBE));
    let second = run(&mut fw, 500);
    assert_eq!(first, second);
    let fresh = run(&mut Firmware::with_estimator(policy, REALISTIC_CUBE), 7);
    assert_eq!(first, fresh);

    // What a reset of the recurrent state alone would give: the estimator still in the
    // first episode. It differs, so the equalities above do test the estimator's reset.
    let mut estimator = Estimator::new(REALISTIC_CUBE);
    let mut stale = Vec::new();
    for round in 0..2 {
        let mut state = PolicyState::new();
        for o in &inputs {
            let out = policy.step(&mut state, &estimator.estimate(o)).unwrap();
            estimator.commanded(&out.action);
            if round == 1 {
                stale.push(bits(out.action));
            }
        }
    }
    assert_ne!(stale, first);
}

#[test]
fn without_an_estimator_nothing_changes() {
    // The same observations, firmware without a front vs policy-core alone.
    let blob = blob(ModelKind::Behaviours, Precision::Int8);
    let policy = Policy::from_blob(&blob).unwrap();
    let mut fw = Firmware::new(policy);
    let mut state = PolicyState::new();
    for (t, o) in episode(5, 30).into_iter().enumerate() {
        let want = policy.step(&mut state, &o).unwrap();
        let (a, _, _) = action(&ask_direct(&mut fw, t as u32 + 1, &Payload::Observation(o)));
        assert_eq!(bits(a), bits(want.action));
    }
}
