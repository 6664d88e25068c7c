//! 100,000 mutated frames that still carry a valid CRC and valid COBS (the mutation is
//! re-sealed, as a buggy or hostile sender would produce them), so the checks behind the
//! CRC are what is tested: the payload decoder, the canonical-form check and the version
//! check. Every frame must decode or give the typed error its family calls for, and the
//! controller fed all of them must stay consistent and keep serving.

use firmware::Firmware;
use firmware::frame::{self, FrameError, MAX_FRAME, MAX_PAYLOAD, Payload, Status};
use policy_core::{ModelKind, Policy, Precision};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn payloads() -> Vec<Vec<u8>> {
    let mut buf = [0u8; MAX_PAYLOAD];
    [
        Payload::Hello,
        Payload::Reset,
        Payload::GetStats,
        Payload::Observation(std::array::from_fn(|i| i as f32 * 0.25 - 3.0)),
        Payload::Action {
            action: [0.5, -0.5, 0.0, 1.0, -1.0],
            behaviour: Some(2),
            status: Status::Gap,
        },
    ]
    .iter()
    .map(|p| postcard::to_slice(p, &mut buf).unwrap().to_vec())
    .collect()
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
enum Family {
    /// Random byte edits inside the payload.
    Edit,
    /// The payload cut short.
    Truncate,
    /// Bytes appended to the payload.
    Extend,
    /// Any other protocol version.
    Version,
}

const FAMILIES: [Family; 4] = [
    Family::Edit,
    Family::Truncate,
    Family::Extend,
    Family::Version,
];

fn mutate(p: &[u8], family: Family, rng: &mut ChaCha8Rng) -> (u8, Vec<u8>) {
    let mut p = p.to_vec();
    match family {
        Family::Edit => {
            for _ in 0..rng.random_range(1..=3) {
                let i = rng.random_range(0..p.len());
                p[i] = rng.random();
            }
        }
        Family::Truncate => p.truncate(rng.random_range(0..p.len())),
        Family::Extend => p.extend((0..rng.random_range(1..8)).map(|_| rng.random::<u8>())),
        Family::Version => return (rng.random_range(2..=255), p),
    }
    (frame::VERSION, p)
}

/// The spellings PROTOCOL.md's step 6 names: an overlong varint variant index decodes,
/// but is not how postcard writes the payload, so the frame is refused without a reply.
#[test]
fn overlong_varints_in_a_payload_are_non_canonical() {
    let mut buf = [0u8; MAX_FRAME];
    let mut obs = vec![0x84, 0x00]; // Observation (4), index in two bytes
    obs.extend(std::iter::repeat_n(0u8, 4 * 28));
    for payload in [vec![0x80, 0x00], vec![0x86, 0x00], obs] {
        let wire = frame::encode_raw(frame::VERSION, 1, &payload, &mut buf).unwrap();
        assert!(
            matches!(frame::decode(wire), Err(FrameError::NonCanonical)),
            "{payload:02x?}"
        );
    }
}

#[test]
fn hundred_thousand_resealed_mutations_give_frames_or_typed_errors() {
    let blob = export::encode(
        &export::Checkpoint::random(ModelKind::Deployed, 5),
        Precision::Int8,
    )
    .unwrap();
    let mut fw = Firmware::new(Policy::from_blob(&blob).unwrap());
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let originals = payloads();
    let mut seen = std::collections::HashMap::<(Family, &str), usize>::new();
    let mut buf = [0u8; MAX_FRAME];
    let mut fed = 0u32;
    for round in 0..100_000u32 {
        let family = FAMILIES[round as usize % FAMILIES.len()];
        let original = &originals[rng.random_range(0..originals.len())];
        let (version, payload) = mutate(original, family, &mut rng);
        let seq = rng.random();
        let wire = frame::encode_raw(version, seq, &payload, &mut buf).unwrap();
        let outcome = match frame::decode(wire) {
            Ok(f) => {
                assert_eq!(f.seq, seq);
                // What decodes is canonical: it encodes back to the same bytes.
                let mut again = [0u8; MAX_FRAME];
                assert_eq!(frame::encode(seq, &f.payload, &mut again).unwrap(), wire);
                "decoded"
            }
            Err(FrameError::Payload { seq: s }) => {
                assert_eq!(s, seq);
                "payload"
            }
            Err(FrameError::Version { got, seq: s }) => {
                assert_eq!((got, s), (version, seq));
                "version"
            }
            Err(FrameError::NonCanonical) => "non-canonical",
            Err(e) => panic!("{family:?}: a sealed frame failed a wire check: {e}"),
        };
        match (family, outcome) {
            (Family::Version, o) => assert_eq!(o, "version"),
            (Family::Truncate | Family::Extend, o) => assert_ne!(o, "decoded", "{family:?}"),
            _ => {}
        }
        *seen.entry((family, outcome)).or_default() += 1;
        let mut replies = 0;
        fw.feed(wire, &mut |r| {
            frame::decode(r).expect("firmware replies are valid frames");
            replies += 1;
        });
        assert!(replies <= 1);
        fed += 1;
    }
    let c = fw.counters();
    assert_eq!(c.frames_rx, fed);
    assert_eq!(c.crc_errors + c.cobs_errors + c.oversized, 0);
    assert!(c.version_errors >= 25_000 && c.malformed > 0, "{c:?}");
    for key in [
        (Family::Edit, "decoded"),
        (Family::Edit, "payload"),
        (Family::Truncate, "payload"),
        (Family::Extend, "payload"),
    ] {
        assert!(
            seen.get(&key).is_some_and(|&n| n > 0),
            "{key:?} never seen: {seen:?}"
        );
    }
    // Still serving after all of it.
    let mut replies = Vec::new();
    let mut out = [0u8; MAX_FRAME];
    let hello = frame::encode(7, &Payload::Hello, &mut out)
        .unwrap()
        .to_vec();
    fw.feed(&hello, &mut |r| {
        replies.push(frame::decode(r).unwrap().payload)
    });
    assert!(matches!(replies.as_slice(), [Payload::HelloAck(_)]));
}
