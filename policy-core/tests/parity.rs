//! policy-core's f32 path against an independent f64 model of the same weights (the
//! golden safetensors), and the int8 path against the f32 path with a stated bound.

#![allow(clippy::needless_range_loop)] // index loops read closer to the formulas

mod common;

use common::reference::Reference;
use policy_core::{Behaviour, Head, Policy, PolicyState};

/// f32 path vs reference: |a − b| ≤ TOL · max(1, |b|).
const TOL: f64 = 1e-5;
/// Documented int8 bound (README, FORMAT.md): per-component |a_int8 − a_f32| on the
/// golden checkpoints' typical inputs. Measured ≈ 6e-3; the bound leaves 2.5× margin.
const INT8_ACTION_BOUND: f32 = 1.5e-2;
/// int8 bound on arbiter probabilities.
const INT8_PROB_BOUND: f32 = 5e-3;

fn close(a: f32, b: f64) -> bool {
    (a as f64 - b).abs() <= TOL * b.abs().max(1.0)
}

fn assert_close(what: &str, a: &[f32], b: &[f64]) {
    assert_eq!(a.len(), b.len());
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(
            close(*x, *y),
            "{what}[{i}]: policy-core {x} vs reference {y}"
        );
    }
}

fn policy(blob: &[u8]) -> Policy<'_> {
    Policy::from_blob(blob).unwrap()
}

#[test]
fn every_head_matches_reference_on_1000_inputs() {
    for (stem, heads) in [
        (
            "deployed",
            &[Head::Approach, Head::Grasp, Head::Retract][..],
        ),
        ("end_to_end", &[Head::EndToEnd][..]),
    ] {
        let r = Reference::load(stem);
        let blob = common::read(&format!("{stem}-f32.blob"));
        let p = policy(&blob);
        let obs = common::observations(&r, 1000, 11);
        let mut rng = common::Rng::new(5);
        let mut clipped = 0;
        for o in &obs {
            clipped += usize::from(
                o.iter()
                    .zip(&r.mean)
                    .zip(&r.std)
                    .any(|((v, m), s)| ((*v as f64 - m) / s).abs() > r.clip),
            );
            let f_ref = r.features(o);
            assert_close("features", &p.features(o).unwrap(), &f_ref);
            for &head in heads {
                let noise: [f32; 5] = std::array::from_fn(|_| rng.normal() as f32);
                for n in [None, Some(&noise)] {
                    let got = p.head_action(head, o, n).unwrap();
                    let want = r.head(head.name(), &f_ref, n);
                    assert_close("mean", &got.mean, &want.mean);
                    assert_close("log_std", &got.log_std, &want.log_std);
                    assert_close("action", &got.action, &want.action);
                }
            }
        }
        assert!(clipped > 10, "inputs must exercise the clip, got {clipped}");
    }
}

#[test]
fn lstm_arbiter_matches_reference_over_50_step_sequences() {
    let r = Reference::load("deployed");
    let blob = common::read("deployed-f32.blob");
    let p = policy(&blob);
    let obs = common::observations(&r, 1000, 23);
    let mut chosen = [0usize; 3];
    for episode in obs.chunks(50) {
        let mut state = PolicyState::new();
        let (mut h, mut c) = (vec![0.0; 32], vec![0.0; 32]);
        for o in episode {
            let f = r.features(o);
            let want = r.lstm(&f, &h, &c);
            let out = p.step(&mut state, o).unwrap();
            assert_close("h", &state.h, &want.h);
            assert_close("c", &state.c, &want.c);
            assert_close("probabilities", &out.probabilities, &want.probabilities);
            assert!(close(out.value.unwrap(), want.value));
            let mut sorted = want.logits.clone();
            sorted.sort_by(|a, b| b.total_cmp(a));
            let best = (0..3)
                .max_by(|&a, &b| want.logits[a].total_cmp(&want.logits[b]))
                .unwrap();
            if sorted[0] - sorted[1] > 1e-4 {
                assert_eq!(out.behaviour, Behaviour::from_index(best));
            }
            let b = out.behaviour.unwrap();
            chosen[b.index()] += 1;
            assert_close("action", &out.action, &r.head(b.name(), &f, None).action);
            // Continue the reference from its own state: errors must not accumulate.
            (h, c) = (want.h, want.c);
        }
    }
    assert!(
        chosen.iter().filter(|&&n| n > 0).count() >= 2,
        "arbiter must switch: {chosen:?}"
    );
}

/// int8 vs f32 on the same inputs: per-component action error, reported and bounded.
#[test]
fn int8_action_error_is_within_documented_bound() {
    for (stem, heads) in [
        (
            "deployed",
            &[Head::Approach, Head::Grasp, Head::Retract][..],
        ),
        ("end_to_end", &[Head::EndToEnd][..]),
    ] {
        let r = Reference::load(stem);
        let (b32, b8) = (
            common::read(&format!("{stem}-f32.blob")),
            common::read(&format!("{stem}-int8.blob")),
        );
        let (p32, p8) = (policy(&b32), policy(&b8));
        let obs = common::observations(&r, 1000, 11);
        for &head in heads {
            let mut max = [0.0f32; 5];
            let mut sum = [0.0f64; 5];
            for o in &obs {
                let (a, b) = (
                    p8.head_action(head, o, None).unwrap(),
                    p32.head_action(head, o, None).unwrap(),
                );
                for k in 0..5 {
                    let d = (a.action[k] - b.action[k]).abs();
                    max[k] = max[k].max(d);
                    sum[k] += d as f64;
                }
            }
            let mean: Vec<f64> = sum.iter().map(|s| s / obs.len() as f64).collect();
            println!("int8 {stem}/{}: max {max:?} mean {mean:?}", head.name());
            assert!(
                max.iter().all(|&m| m <= INT8_ACTION_BOUND),
                "{}: {max:?}",
                head.name()
            );
            assert!(
                max.iter().any(|&m| m > 0.0),
                "int8 must differ from f32 at all"
            );
        }
    }
    // Arbiter: probabilities stay close and the chosen behaviour almost always agrees.
    let r = Reference::load("deployed");
    let (b32, b8) = (
        common::read("deployed-f32.blob"),
        common::read("deployed-int8.blob"),
    );
    let (p32, p8) = (policy(&b32), policy(&b8));
    let (mut agree, mut steps, mut max_p) = (0, 0, 0.0f32);
    for episode in common::observations(&r, 1000, 23).chunks(50) {
        let (mut s32, mut s8) = (PolicyState::new(), PolicyState::new());
        for o in episode {
            let (a, b) = (p8.step(&mut s8, o).unwrap(), p32.step(&mut s32, o).unwrap());
            for (x, y) in a.probabilities.iter().zip(&b.probabilities) {
                max_p = max_p.max((x - y).abs());
            }
            agree += usize::from(a.behaviour == b.behaviour);
            steps += 1;
        }
    }
    println!("int8 arbiter: max |dp| {max_p:.2e}, agreement {agree}/{steps}");
    assert!(max_p <= INT8_PROB_BOUND, "{max_p}");
    assert!(agree * 100 >= steps * 99, "{agree}/{steps}");
}
