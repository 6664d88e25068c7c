//! 100,000 mutated blobs (truncations, bit flips, random bytes, length-field edits, value
//! edits) through `Policy::from_blob`: each must return `Ok` (and then step without panic)
//! or a typed `BlobError`, and each mutation family must be rejected the way it should.
//! Most mutations re-seal the CRC, or the CRC check alone would hide the parser.

#![allow(clippy::needless_range_loop)] // index loops read closer to the formulas

mod common;

use std::collections::BTreeMap;

use common::Rng;
use policy_core::{BlobError, Policy, PolicyState};

const N: usize = 100_000;

// Sealing uses the (faster, independent) `crc` crate; the decoder checks with its own.
const CRC: crc::Crc<u32, crc::Table<16>> =
    crc::Crc::<u32, crc::Table<16>>::new(&crc::CRC_32_ISO_HDLC);

fn seal(mut body: Vec<u8>) -> Vec<u8> {
    let crc = CRC.checksum(&body);
    body.extend_from_slice(&crc.to_le_bytes());
    body
}

fn body(blob: &[u8]) -> Vec<u8> {
    blob[..blob.len() - 4].to_vec()
}

/// Byte ranges of every varint in the header (counts, lengths, dims, offsets…), found by
/// walking the postcard layout of FORMAT.md independently of the decoder.
fn varints(blob: &[u8]) -> (Vec<(usize, usize)>, usize) {
    let mut out = Vec::new();
    let mut at = 4; // magic
    let varint = |at: &mut usize, out: &mut Vec<(usize, usize)>| -> u64 {
        let start = *at;
        let mut v = 0u64;
        for shift in (0..).step_by(7) {
            let b = blob[*at];
            *at += 1;
            v |= u64::from(b & 0x7f) << shift;
            if b & 0x80 == 0 {
                break;
            }
        }
        out.push((start, *at - start));
        v
    };
    varint(&mut at, &mut out); // version
    varint(&mut at, &mut out); // kind
    varint(&mut at, &mut out); // precision
    at += 4; // obs_clip
    let n = varint(&mut at, &mut out);
    for _ in 0..n {
        let len = varint(&mut at, &mut out) as usize;
        at += len;
        let rank = varint(&mut at, &mut out);
        for _ in 0..rank {
            varint(&mut at, &mut out);
        }
        varint(&mut at, &mut out); // dtype
        varint(&mut at, &mut out); // offset
        varint(&mut at, &mut out); // len
    }
    (out, at)
}

fn encode_varint(mut v: u64) -> Vec<u8> {
    let mut out = Vec::new();
    loop {
        let b = (v & 0x7f) as u8;
        v >>= 7;
        if v == 0 {
            out.push(b);
            return out;
        }
        out.push(b | 0x80);
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
enum Family {
    Truncate,
    TruncateSealed,
    FewBitFlips,
    HeaderBitFlipsSealed,
    HeaderBytesSealed,
    LengthFieldSealed,
    SpliceSealed,
    RandomBytes,
    RandomAfterMagicSealed,
    NonFiniteValueSealed,
}

const FAMILIES: [Family; 10] = [
    Family::Truncate,
    Family::TruncateSealed,
    Family::FewBitFlips,
    Family::HeaderBitFlipsSealed,
    Family::HeaderBytesSealed,
    Family::LengthFieldSealed,
    Family::SpliceSealed,
    Family::RandomBytes,
    Family::RandomAfterMagicSealed,
    Family::NonFiniteValueSealed,
];

struct Golden {
    blob: Vec<u8>,
    fields: Vec<(usize, usize)>,
    header_len: usize,
    f32_ranges: Vec<(usize, usize)>,
}

fn golden(name: &str) -> Golden {
    let blob = common::read(name);
    let (fields, header_len) = varints(&blob);
    let f32_ranges = {
        let raw = policy_core::blob::parse(&blob).unwrap();
        assert_eq!(raw.header_len, header_len, "walker agrees with the decoder");
        raw.header
            .tensors
            .iter()
            .filter(|t| t.dtype == policy_core::blob::DType::F32)
            .map(|t| (header_len + t.offset as usize, t.len as usize))
            .collect()
    };
    Golden {
        blob,
        fields,
        header_len,
        f32_ranges,
    }
}

fn mutate(g: &Golden, family: Family, r: &mut Rng) -> Vec<u8> {
    let b = &g.blob;
    match family {
        Family::Truncate => b[..r.below(b.len())].to_vec(),
        Family::TruncateSealed => seal(b[..r.below(b.len() - 4)].to_vec()),
        Family::FewBitFlips => {
            let mut m = b.clone();
            for _ in 0..1 + r.below(2) {
                let i = r.below(m.len());
                m[i] ^= 1 << r.below(8);
            }
            m
        }
        Family::HeaderBitFlipsSealed => {
            let mut m = body(b);
            for _ in 0..1 + r.below(4) {
                let i = r.below(g.header_len);
                m[i] ^= 1 << r.below(8);
            }
            seal(m)
        }
        Family::HeaderBytesSealed => {
            let mut m = body(b);
            let i = r.below(g.header_len);
            m[i] = [0x00, 0x01, 0x7f, 0x80, 0xff, r.next_u64() as u8][r.below(6)];
            seal(m)
        }
        Family::LengthFieldSealed => {
            let (start, len) = g.fields[r.below(g.fields.len())];
            let mut old = 0u64;
            for (k, &byte) in b[start..start + len].iter().enumerate() {
                old |= u64::from(byte & 0x7f) << (7 * k);
            }
            let new = match r.below(6) {
                0 => 0,
                1 => old + 1,
                2 => old.saturating_sub(1),
                3 => old * 2 + 1,
                4 => u64::from(u32::MAX),
                _ => r.next_u64() >> r.below(64),
            };
            let mut m = b[..start].to_vec();
            m.extend(encode_varint(new));
            m.extend_from_slice(&b[start + len..b.len() - 4]);
            seal(m)
        }
        Family::SpliceSealed => {
            // Insert or delete a few bytes inside the header.
            let mut m = body(b);
            let i = r.below(g.header_len);
            if r.below(2) == 0 {
                let n = 1 + r.below(3.min(m.len() - i));
                m.drain(i..i + n);
            } else {
                for _ in 0..1 + r.below(3) {
                    m.insert(i, r.next_u64() as u8);
                }
            }
            seal(m)
        }
        Family::RandomBytes => (0..r.below(256)).map(|_| r.next_u64() as u8).collect(),
        Family::RandomAfterMagicSealed => {
            let mut m = b"SBPL\x01".to_vec();
            m.extend((0..r.below(512)).map(|_| r.next_u64() as u8));
            seal(m)
        }
        Family::NonFiniteValueSealed => {
            let (start, len) = g.f32_ranges[r.below(g.f32_ranges.len())];
            let at = start + 4 * r.below(len / 4);
            let mut m = body(b);
            let v = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY][r.below(3)];
            m[at..at + 4].copy_from_slice(&v.to_le_bytes());
            seal(m)
        }
    }
}

fn variant(e: &BlobError) -> &'static str {
    match e {
        BlobError::Truncated => "Truncated",
        BlobError::BadMagic => "BadMagic",
        BlobError::UnsupportedVersion { .. } => "UnsupportedVersion",
        BlobError::CrcMismatch { .. } => "CrcMismatch",
        BlobError::MalformedHeader => "MalformedHeader",
        BlobError::BadClip => "BadClip",
        BlobError::MissingTensor { .. } => "MissingTensor",
        BlobError::UnexpectedTensor { .. } => "UnexpectedTensor",
        BlobError::TensorOutOfOrder { .. } => "TensorOutOfOrder",
        BlobError::ShapeMismatch { .. } => "ShapeMismatch",
        BlobError::DTypeMismatch { .. } => "DTypeMismatch",
        BlobError::BadOffset { .. } => "BadOffset",
        BlobError::BadLength { .. } => "BadLength",
        BlobError::TrailingData => "TrailingData",
        BlobError::NonFiniteWeight { .. } => "NonFiniteWeight",
        BlobError::BadScale { .. } => "BadScale",
        BlobError::BadNormalizer { .. } => "BadNormalizer",
        BlobError::PrecisionNotBuilt { .. } => "PrecisionNotBuilt",
    }
}

#[test]
fn hundred_thousand_mutated_blobs_give_ok_or_typed_errors() {
    // Small blobs most often, so the test stays at a few seconds.
    let goldens = [
        (golden("end_to_end-int8.blob"), 6),
        (golden("behaviours-int8.blob"), 2),
        (golden("deployed-int8.blob"), 1),
        (golden("end_to_end-f32.blob"), 1),
    ];
    let weights: usize = goldens.iter().map(|g| g.1).sum();
    let mut r = Rng::new(2024);
    let mut seen: BTreeMap<(Family, &'static str), usize> = BTreeMap::new();
    let obs = [0.1f32; 28];
    for i in 0..N {
        let mut pick = r.below(weights);
        let g = &goldens
            .iter()
            .find(|g| {
                pick < g.1 || {
                    pick -= g.1;
                    false
                }
            })
            .unwrap()
            .0;
        let family = FAMILIES[i % FAMILIES.len()];
        let m = mutate(g, family, &mut r);
        let outcome = match Policy::from_blob(&m) {
            Ok(p) => {
                let mut s = PolicyState::new();
                let _ = p.step(&mut s, &obs); // Ok or StepError; a panic fails the test
                "Ok"
            }
            Err(e) => variant(&e),
        };
        match family {
            // Nothing outside the CRC's protection may get through: damage past the
            // version field reads as a CRC mismatch.
            Family::Truncate | Family::FewBitFlips | Family::RandomBytes => {
                assert!(
                    matches!(
                        outcome,
                        "CrcMismatch"
                            | "Truncated"
                            | "BadMagic"
                            | "UnsupportedVersion"
                            | "MalformedHeader"
                    ),
                    "{family:?} gave {outcome} (iteration {i})"
                );
            }
            Family::NonFiniteValueSealed => assert!(
                matches!(outcome, "NonFiniteWeight" | "BadScale" | "BadNormalizer"),
                "{family:?} gave {outcome}"
            ),
            _ => {}
        }
        *seen.entry((family, outcome)).or_default() += 1;
    }
    // Every family of damage must be refused at least once: a mutation that did nothing
    // would only ever load.
    for family in FAMILIES {
        assert!(
            seen.keys()
                .any(|(f, outcome)| *f == family && *outcome != "Ok"),
            "{family:?} was never refused"
        );
    }
    for ((family, outcome), n) in &seen {
        println!("{family:?} -> {outcome}: {n}");
    }
    // The mutations reached every layer of the decoder.
    let outcomes: std::collections::BTreeSet<_> = seen.keys().map(|k| k.1).collect();
    for want in [
        "Truncated",
        "BadMagic",
        "UnsupportedVersion",
        "CrcMismatch",
        "MalformedHeader",
        "MissingTensor",
        "UnexpectedTensor",
        "ShapeMismatch",
        "BadOffset",
        "BadLength",
        "NonFiniteWeight",
        "BadScale",
    ] {
        assert!(
            outcomes.contains(want),
            "no mutation produced {want}: {outcomes:?}"
        );
    }
}
