//! The controller state machine: actions equal policy-core's, sequence gaps and stale
//! frames get the safe action, bad frames are counted, and no input crashes it.

use firmware::Firmware;
use firmware::frame::{self, Counters, Frame, MAX_FRAME, NackReason, Payload, Status};
use policy_core::{ModelKind, Policy, PolicyState, Precision};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn blob(kind: ModelKind) -> Vec<u8> {
    export::encode(&export::Checkpoint::random(kind, 11), Precision::Int8)
        .expect("random blob encodes")
}

fn obs(rng: &mut ChaCha8Rng) -> [f32; 28] {
    std::array::from_fn(|_| rng.random_range(-2.0..2.0))
}

/// Feeds one frame, returns the decoded replies.
fn ask(fw: &mut Firmware<'_>, seq: u32, p: &Payload) -> Vec<Frame> {
    let mut buf = [0u8; MAX_FRAME];
    let bytes = frame::encode(seq, p, &mut buf).unwrap().to_vec();
    feed(fw, &bytes)
}

fn feed(fw: &mut Firmware<'_>, bytes: &[u8]) -> Vec<Frame> {
    let mut out = Vec::new();
    fw.feed(bytes, &mut |r| {
        out.push(frame::decode(r).expect("firmware replies are valid frames"))
    });
    out
}

fn action(f: &[Frame]) -> ([f32; 5], Option<u8>, Status) {
    match f {
        [
            Frame {
                payload:
                    Payload::Action {
                        action,
                        behaviour,
                        status,
                    },
                ..
            },
        ] => (*action, *behaviour, *status),
        other => panic!("expected one action, got {other:?}"),
    }
}

#[test]
fn actions_are_policy_core_actions_bit_for_bit() {
    for kind in ModelKind::ALL {
        let blob = blob(kind);
        let policy = Policy::from_blob(&blob).unwrap();
        let mut fw = Firmware::new(policy);
        let mut state = PolicyState::new();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        assert_eq!(
            ask(&mut fw, 1, &Payload::Reset)[0].payload,
            Payload::ResetAck
        );
        for seq in 2..60 {
            let o = obs(&mut rng);
            let want = policy.step(&mut state, &o).unwrap();
            let (a, b, s) = action(&ask(&mut fw, seq, &Payload::Observation(o)));
            assert_eq!(s, Status::Ok);
            assert_eq!(
                a.map(f32::to_bits),
                want.action.map(f32::to_bits),
                "{kind:?} seq {seq}"
            );
            assert_eq!(b, want.behaviour.map(|b| b.index() as u8));
        }
    }
}

#[test]
fn gaps_and_stale_frames_get_the_safe_action() {
    let blob = blob(ModelKind::Deployed);
    let mut fw = Firmware::new(Policy::from_blob(&blob).unwrap());
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    ask(&mut fw, 10, &Payload::Reset);
    let (a, _, s) = action(&ask(&mut fw, 11, &Payload::Observation(obs(&mut rng))));
    assert_eq!(s, Status::Ok);
    let gripper = a[4];
    // 12 and 13 lost.
    let r = ask(&mut fw, 14, &Payload::Observation(obs(&mut rng)));
    assert_eq!(r[0].seq, 14);
    assert_eq!(
        action(&r),
        ([0.0, 0.0, 0.0, 0.0, gripper], None, Status::Gap)
    );
    // Duplicate and old frames: no step.
    let steps = fw.counters().steps;
    assert_eq!(
        action(&ask(&mut fw, 14, &Payload::Observation(obs(&mut rng)))).2,
        Status::Stale
    );
    assert_eq!(
        action(&ask(&mut fw, 3, &Payload::Observation(obs(&mut rng)))).2,
        Status::Stale
    );
    assert_eq!(fw.counters().steps, steps);
    // Back in step.
    assert_eq!(
        action(&ask(&mut fw, 15, &Payload::Observation(obs(&mut rng)))).2,
        Status::Ok
    );
    // Wrapping is not a gap.
    ask(&mut fw, u32::MAX, &Payload::Reset);
    assert_eq!(
        action(&ask(&mut fw, 0, &Payload::Observation(obs(&mut rng)))).2,
        Status::Ok
    );
    let c = fw.counters();
    assert_eq!((c.gaps, c.frames_missed, c.stale, c.resets), (1, 2, 2, 2));
}

#[test]
fn reset_restores_the_initial_state() {
    let blob = blob(ModelKind::Deployed);
    let mut fw = Firmware::new(Policy::from_blob(&blob).unwrap());
    let inputs: Vec<[f32; 28]> = {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        (0..20).map(|_| obs(&mut rng)).collect()
    };
    let episode = |fw: &mut Firmware<'_>, base: u32| {
        ask(fw, base, &Payload::Reset);
        (0..20)
            .map(|i| {
                action(&ask(
                    fw,
                    base + 1 + i as u32,
                    &Payload::Observation(inputs[i]),
                ))
                .0
            })
            .collect::<Vec<_>>()
    };
    let first = episode(&mut fw, 100);
    let second = episode(&mut fw, 500);
    assert_eq!(first, second);
}

#[test]
fn non_finite_input_is_refused_with_the_safe_action() {
    let blob = blob(ModelKind::Deployed);
    let mut fw = Firmware::new(Policy::from_blob(&blob).unwrap());
    let mut o = [0.1f32; 28];
    let (a, _, _) = action(&ask(&mut fw, 1, &Payload::Observation(o)));
    o[7] = f32::NAN;
    assert_eq!(
        action(&ask(&mut fw, 2, &Payload::Observation(o))),
        ([0.0, 0.0, 0.0, 0.0, a[4]], None, Status::Refused)
    );
    o[7] = f32::INFINITY;
    assert_eq!(
        action(&ask(&mut fw, 3, &Payload::Observation(o))).2,
        Status::Refused
    );
    assert_eq!(fw.counters().refused, 2);
}

#[test]
fn valid_frames_it_cannot_serve_are_nacked() {
    let blob = blob(ModelKind::EndToEnd);
    let mut fw = Firmware::new(Policy::from_blob(&blob).unwrap());
    let mut buf = [0u8; MAX_FRAME];
    let v9 = frame::encode_versioned(9, 5, &Payload::Hello, &mut buf)
        .unwrap()
        .to_vec();
    assert_eq!(
        feed(&mut fw, &v9)[0],
        Frame {
            seq: 5,
            payload: Payload::Nack(NackReason::WrongVersion)
        }
    );
    let junk = frame::encode_raw(frame::VERSION, 6, &[99], &mut buf)
        .unwrap()
        .to_vec();
    assert_eq!(
        feed(&mut fw, &junk)[0].payload,
        Payload::Nack(NackReason::Malformed)
    );
    let r = ask(
        &mut fw,
        7,
        &Payload::Action {
            action: [0.0; 5],
            behaviour: None,
            status: Status::Ok,
        },
    );
    assert_eq!(r[0].payload, Payload::Nack(NackReason::Unexpected));
    let Payload::HelloAck(id) = ask(&mut fw, 8, &Payload::Hello)[0].payload else {
        panic!("no HelloAck")
    };
    assert_eq!((id.protocol, id.kind, id.precision), (1, 1, 1));
    let c = fw.counters();
    assert_eq!((c.version_errors, c.malformed, c.unexpected), (1, 1, 1));
}

/// Hostile input: random bytes, zero-heavy bytes, mutated valid frames, truncations,
/// splices and oversized runs. The firmware must never panic, every reply must be a valid
/// frame, the counters must add up, and a valid frame afterwards must still be served.
#[test]
fn hostile_streams_never_crash_the_core() {
    let blob = blob(ModelKind::Deployed);
    let policy = Policy::from_blob(&blob).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let mut buf = [0u8; MAX_FRAME];
    let valid: Vec<Vec<u8>> = [
        Payload::Hello,
        Payload::Reset,
        Payload::GetStats,
        Payload::Observation([0.3; 28]),
        Payload::Stats(Counters::default()),
    ]
    .iter()
    .enumerate()
    .map(|(i, p)| frame::encode(i as u32 + 1, p, &mut buf).unwrap().to_vec())
    .collect();
    let mut fw = Firmware::new(policy);
    let mut replies = 0u64;
    for round in 0..20_000 {
        let mut chunk: Vec<u8> = match round % 6 {
            0 => (0..rng.random_range(0..400))
                .map(|_| rng.random())
                .collect(),
            1 => (0..rng.random_range(0..400))
                .map(|_| {
                    if rng.random_bool(0.3) {
                        0
                    } else {
                        rng.random()
                    }
                })
                .collect(),
            2 => {
                let mut f = valid[rng.random_range(0..valid.len())].clone();
                for _ in 0..rng.random_range(1..4) {
                    let i = rng.random_range(0..f.len());
                    f[i] ^= rng.random_range(1..=255u8);
                }
                f
            }
            3 => {
                let f = &valid[rng.random_range(0..valid.len())];
                f[..rng.random_range(0..f.len())].to_vec()
            }
            4 => {
                let (a, b) = (
                    &valid[rng.random_range(0..valid.len())],
                    &valid[rng.random_range(0..valid.len())],
                );
                let (i, j) = (rng.random_range(0..a.len()), rng.random_range(0..b.len()));
                [&a[..i], &b[j..]].concat()
            }
            _ => vec![rng.random_range(1..=255u8); rng.random_range(200..2000)],
        };
        if rng.random_bool(0.5) {
            chunk.push(0);
        }
        fw.feed(&chunk, &mut |r| {
            frame::decode(r).expect("replies are valid frames");
            replies += 1;
        });
    }
    // Resynchronise with a lone terminator, then a valid request is served.
    feed(&mut fw, &[0]);
    let r = ask(&mut fw, 1_000_000, &Payload::Hello);
    assert!(matches!(
        r[..],
        [Frame {
            payload: Payload::HelloAck(_),
            ..
        }]
    ));
    let c = fw.counters();
    assert!(
        c.rejected() > 1000 && c.frames_ok > 100 && replies > 100,
        "{c:?}"
    );
    assert_eq!(c.frames_rx, c.frames_ok + c.rejected(), "{c:?}");
    assert_eq!(c.encode_errors, 0);
}
