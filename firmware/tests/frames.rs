//! Wire format: golden frames (the bytes in `sim-harness/PROTOCOL.md`), round trips, and
//! rejection of corrupted, truncated, oversized and foreign-version input.

use firmware::frame::{
    self, Counters, FrameError, Identity, MAX_ENCODED, MAX_FRAME, NackReason, Payload, Split,
    Splitter, Status,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn obs_ramp() -> [f32; 28] {
    std::array::from_fn(|i| i as f32 * 0.5 - 2.0)
}

/// The frames PROTOCOL.md spells out, by name.
fn golden_cases() -> Vec<(&'static str, u32, Payload)> {
    vec![
        ("hello", 1, Payload::Hello),
        (
            "hello_ack",
            1,
            Payload::HelloAck(Identity {
                protocol: 1,
                kind: 0,
                precision: 1,
                blob_crc: 0x507e_6ff3,
            }),
        ),
        ("reset", 2, Payload::Reset),
        ("reset_ack", 2, Payload::ResetAck),
        ("observation", 3, Payload::Observation(obs_ramp())),
        (
            "action",
            3,
            Payload::Action {
                action: [0.5, -0.25, 0.0, 1.0, -1.0],
                behaviour: Some(1),
                status: Status::Ok,
            },
        ),
        (
            "action_gap",
            5,
            Payload::Action {
                action: [0.0, 0.0, 0.0, 0.0, -1.0],
                behaviour: None,
                status: Status::Gap,
            },
        ),
        ("get_stats", 300, Payload::GetStats),
        ("nack_version", 7, Payload::Nack(NackReason::WrongVersion)),
    ]
}

fn hex(b: &[u8]) -> String {
    b.iter()
        .map(|x| format!("{x:02x}"))
        .collect::<Vec<_>>()
        .join(" ")
}

fn encode(seq: u32, p: &Payload) -> Vec<u8> {
    let mut buf = [0u8; MAX_FRAME];
    frame::encode(seq, p, &mut buf).expect("fits").to_vec()
}

/// `golden <name>: <hex bytes>` lines of PROTOCOL.md (one frame per line).
fn documented() -> Vec<(String, Vec<u8>)> {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../sim-harness/PROTOCOL.md");
    let text = std::fs::read_to_string(path).expect("PROTOCOL.md");
    text.lines()
        .filter_map(|l| l.trim().strip_prefix("golden ")?.split_once(": "))
        .filter(|(name, bytes)| !name.contains(' ') && is_hex_line(bytes))
        .map(|(name, bytes)| (name.to_string(), parse_hex(bytes)))
        .collect()
}

fn is_hex_line(l: &str) -> bool {
    !l.is_empty()
        && l.split_whitespace()
            .all(|t| t.len() == 2 && u8::from_str_radix(t, 16).is_ok())
}

fn parse_hex(s: &str) -> Vec<u8> {
    s.split_whitespace()
        .map(|t| u8::from_str_radix(t, 16).expect("hex byte"))
        .collect()
}

#[test]
fn golden_frames_match_protocol_md() {
    let docs = documented();
    for (name, seq, payload) in golden_cases() {
        let bytes = encode(seq, &payload);
        let doc = docs.iter().find(|(n, _)| n == name).map(|(_, b)| b.clone());
        assert_eq!(
            doc.as_deref(),
            Some(&bytes[..]),
            "golden {name}: {}",
            hex(&bytes)
        );
        let decoded = frame::decode(&bytes).expect("golden frame decodes");
        assert_eq!((decoded.seq, decoded.payload), (seq, payload), "{name}");
    }
    assert_eq!(
        docs.len(),
        golden_cases().len(),
        "PROTOCOL.md has extra golden frames"
    );
}

#[test]
fn every_payload_round_trips_at_any_sequence_number() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let counters = Counters {
        frames_rx: u32::MAX,
        crc_errors: 12_345,
        steps: 1 << 20,
        ..Counters::default()
    };
    for _ in 0..2000 {
        let seq: u32 = if rng.random_bool(0.5) {
            rng.random()
        } else {
            rng.random_range(0..300)
        };
        let obs: [f32; 28] = std::array::from_fn(|_| rng.random_range(-1e3..1e3));
        let action: [f32; 5] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
        let behaviour = [None, Some(0), Some(1), Some(2)][rng.random_range(0..4)];
        let status =
            [Status::Ok, Status::Gap, Status::Stale, Status::Refused][rng.random_range(0..4)];
        let id = Identity {
            protocol: 1,
            kind: rng.random_range(0..3),
            precision: 1,
            blob_crc: rng.random(),
        };
        for p in [
            Payload::Hello,
            Payload::HelloAck(id),
            Payload::Reset,
            Payload::ResetAck,
            Payload::Observation(obs),
            Payload::Action {
                action,
                behaviour,
                status,
            },
            Payload::GetStats,
            Payload::Stats(counters),
            Payload::Nack(NackReason::Unexpected),
        ] {
            let bytes = encode(seq, &p);
            assert!(bytes.len() <= MAX_FRAME && !bytes[..bytes.len() - 1].contains(&0));
            let f = frame::decode(&bytes).expect("round trip");
            assert_eq!((f.seq, f.payload), (seq, p));
            // Floats travel bit for bit.
            if let (Payload::Observation(a), Payload::Observation(b)) = (p, f.payload) {
                assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()));
            }
        }
    }
    // NaN bit patterns survive too (the firmware, not the frame layer, refuses them).
    let mut obs = [0.0f32; 28];
    obs[5] = f32::from_bits(0x7fc0_1234);
    let Payload::Observation(back) = frame::decode(&encode(9, &Payload::Observation(obs)))
        .unwrap()
        .payload
    else {
        panic!("not an observation");
    };
    assert_eq!(back[5].to_bits(), 0x7fc0_1234);
}

#[test]
fn every_single_bit_flip_is_rejected() {
    for (name, seq, p) in golden_cases() {
        let good = encode(seq, &p);
        for i in 0..good.len() - 1 {
            for bit in 0..8 {
                let mut bad = good.clone();
                bad[i] ^= 1 << bit;
                // A flip to 0x00 splits the frame: both halves must be refused.
                for part in bad[..bad.len() - 1].split(|&b| b == 0) {
                    if !part.is_empty() {
                        assert!(
                            frame::decode(part).is_err(),
                            "{name}: flip byte {i} bit {bit} accepted"
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn random_multi_byte_corruption_is_rejected() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let good = encode(77, &Payload::Observation(obs_ramp()));
    let mut kinds = [0usize; 3];
    for _ in 0..100_000 {
        let mut bad = good.clone();
        for _ in 0..rng.random_range(1..=4) {
            let i = rng.random_range(0..bad.len() - 1);
            bad[i] ^= rng.random_range(1..=255u8);
        }
        for part in bad[..bad.len() - 1]
            .split(|&b| b == 0)
            .filter(|p| !p.is_empty())
        {
            match frame::decode(part) {
                Err(FrameError::Cobs) => kinds[0] += 1,
                Err(FrameError::Crc { .. }) => kinds[1] += 1,
                Err(_) => kinds[2] += 1,
                Ok(f) => panic!("corrupted frame accepted: {f:?}"),
            }
        }
    }
    assert!(
        kinds[0] > 0 && kinds[1] > 0,
        "both COBS and CRC checks fired: {kinds:?}"
    );
}

#[test]
fn truncated_and_extended_frames_are_rejected() {
    let good = encode(3, &Payload::Observation(obs_ramp()));
    let body = &good[..good.len() - 1];
    for n in 1..body.len() {
        assert!(
            frame::decode(&body[..n]).is_err(),
            "prefix of {n} bytes accepted"
        );
    }
    let mut longer = body.to_vec();
    longer.push(0x01);
    assert!(frame::decode(&longer).is_err());
    assert_eq!(frame::decode(&[]), Err(FrameError::Empty));
    assert_eq!(frame::decode(&[0]), Err(FrameError::Empty));
    assert_eq!(
        frame::decode(&[0x55; MAX_ENCODED + 1]),
        Err(FrameError::Oversized)
    );
}

#[test]
fn foreign_versions_and_payloads_are_typed_errors() {
    let mut buf = [0u8; MAX_FRAME];
    let v2 = frame::encode_versioned(2, 41, &Payload::Hello, &mut buf)
        .unwrap()
        .to_vec();
    assert_eq!(
        frame::decode(&v2),
        Err(FrameError::Version { got: 2, seq: 41 })
    );
    // Valid envelope and CRC, payload variant 200 does not exist.
    let junk = frame::encode_raw(frame::VERSION, 42, &[200, 1], &mut buf)
        .unwrap()
        .to_vec();
    assert_eq!(frame::decode(&junk), Err(FrameError::Payload { seq: 42 }));
    // Trailing bytes after a valid payload are refused too.
    let trailing = frame::encode_raw(frame::VERSION, 43, &[0, 0], &mut buf)
        .unwrap()
        .to_vec();
    assert_eq!(
        frame::decode(&trailing),
        Err(FrameError::Payload { seq: 43 })
    );
    // A payload longer than any v1 payload cannot even be encoded.
    assert!(frame::encode_raw(frame::VERSION, 1, &[7; 300], &mut buf).is_err());
}

#[test]
fn splitter_bounds_memory_and_resynchronises() {
    let mut s: Splitter = Splitter::new();
    let good = encode(1, &Payload::Hello);
    let mut events = Vec::new();
    let stream: Vec<u8> = [
        vec![0, 0],
        vec![0x11; 1000],
        vec![0],
        good.clone(),
        good.clone(),
    ]
    .concat();
    for b in stream {
        match s.push(b) {
            Split::Pending => {}
            Split::Frame(f) => events.push(Some(f.to_vec())),
            Split::Oversized => events.push(None),
        }
    }
    let frame = good[..good.len() - 1].to_vec();
    assert_eq!(events, vec![None, Some(frame.clone()), Some(frame)]);
}

/// CRC-32/ISO-HDLC, bit by bit, as PROTOCOL.md defines it (independent of the `crc` crate
/// the firmware uses).
fn spec_crc32(bytes: &[u8]) -> u32 {
    let mut crc = 0xFFFF_FFFFu32;
    for &b in bytes {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 == 1 {
                (crc >> 1) ^ 0xEDB8_8320 // 0x04C11DB7 reflected
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

/// LEB128, as postcard writes a `u32` varint.
fn spec_varint(mut v: u32, out: &mut Vec<u8>) {
    loop {
        let byte = (v & 0x7f) as u8;
        v >>= 7;
        if v == 0 {
            out.push(byte);
            return;
        }
        out.push(byte | 0x80);
    }
}

/// COBS of `data` (blocks of at most 254 non-zero bytes), then the `0x00` terminator.
fn spec_cobs(data: &[u8]) -> Vec<u8> {
    let mut out = vec![0u8];
    let mut code_at = 0;
    for &b in data {
        if b != 0 {
            out.push(b);
        }
        let len = out.len() - code_at;
        if b == 0 || len == 0xFF {
            out[code_at] = len as u8;
            code_at = out.len();
            out.push(0);
        }
    }
    out[code_at] = (out.len() - code_at) as u8;
    out.push(0);
    out
}

/// A frame assembled from PROTOCOL.md's envelope table: version, seq, payload length and
/// bytes, CRC over all of them, COBS, terminator.
fn spec_frame(seq: u32, payload: &[u8]) -> Vec<u8> {
    let mut env = vec![frame::VERSION];
    spec_varint(seq, &mut env);
    spec_varint(payload.len() as u32, &mut env);
    env.extend_from_slice(payload);
    let crc = spec_crc32(&env);
    env.extend_from_slice(&crc.to_le_bytes());
    spec_cobs(&env)
}

fn f32s(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

#[test]
fn the_encoder_builds_frames_as_protocol_md_specifies_them() {
    // The worked example's CRC, so the helper itself is checked against the page.
    assert_eq!(spec_crc32(&[0x01, 0x01, 0x01, 0x00]), 0x8121_e30f);
    let action = [0.5, -0.25, 0.0, 1.0, -1.0];
    let mut action_bytes = vec![5];
    action_bytes.extend(f32s(&action));
    action_bytes.extend([0x01, 0x01, 0x00]); // Some(1), status Ok
    let mut obs_bytes = vec![4];
    obs_bytes.extend(f32s(&obs_ramp()));
    let cases: Vec<(u32, Payload, Vec<u8>)> = vec![
        (1, Payload::Hello, vec![0]),
        (2, Payload::Reset, vec![2]),
        (2, Payload::ResetAck, vec![3]),
        (300, Payload::GetStats, vec![6]),
        (u32::MAX, Payload::Hello, vec![0]),
        (3, Payload::Observation(obs_ramp()), obs_bytes),
        (
            3,
            Payload::Action {
                action,
                behaviour: Some(1),
                status: Status::Ok,
            },
            action_bytes,
        ),
    ];
    for (seq, payload, bytes) in cases {
        let want = spec_frame(seq, &bytes);
        assert_eq!(
            hex(&encode(seq, &payload)),
            hex(&want),
            "{payload:?} at seq {seq}"
        );
        assert_eq!(
            frame::decode(&want[..want.len() - 1]).map(|f| f.seq),
            Ok(seq)
        );
    }
}
