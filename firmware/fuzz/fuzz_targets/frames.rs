//! The firmware's attack surface on arbitrary bytes: `frame::decode` and the controller
//! (`Firmware::feed`, which splits, decodes, steps the policy and encodes replies). The
//! first input byte picks the mode: even bytes feed the rest as a raw stream; odd bytes
//! seal it first (the rest is `version, seq (4 bytes LE), payload`, wrapped in a valid
//! envelope, CRC and COBS), because libFuzzer cannot guess a CRC-32 and would otherwise
//! never reach the payload decoder. Every reply must itself decode.
#![no_main]

use firmware::Firmware;
use firmware::frame::{self, MAX_FRAME};
use libfuzzer_sys::fuzz_target;
use policy_core::Policy;

static BLOB: &[u8] = include_bytes!("../../../policy-core/tests/data/deployed-int8.blob");
/// Decoded once: the target is the frame path, not the blob decoder (fuzzed on its own).
static POLICY: std::sync::OnceLock<Option<Policy<'static>>> = std::sync::OnceLock::new();

fuzz_target!(|data: &[u8]| {
    let Some((&mode, rest)) = data.split_first() else {
        return;
    };
    let Some(policy) = *POLICY.get_or_init(|| Policy::from_blob(BLOB).ok()) else {
        return;
    };
    let mut fw = Firmware::new(policy);
    let mut sealed = [0u8; MAX_FRAME];
    let stream: &[u8] = if mode & 1 == 1 {
        let (Some(&version), Some(seq)) = (rest.first(), rest.get(1..5)) else {
            return;
        };
        let seq = u32::from_le_bytes([seq[0], seq[1], seq[2], seq[3]]);
        match frame::encode_raw(version, seq, rest.get(5..).unwrap_or(&[]), &mut sealed) {
            Ok(bytes) => bytes,
            Err(_) => return,
        }
    } else {
        rest
    };
    for part in stream.split(|&b| b == 0) {
        let _ = frame::decode(part);
    }
    fw.feed(stream, &mut |reply| {
        assert!(frame::decode(reply).is_ok(), "the firmware sent an invalid frame");
    });
    let c = fw.counters();
    assert!(c.frames_ok <= c.frames_rx);
});
