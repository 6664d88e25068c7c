//! `Policy::from_blob` on arbitrary bytes. The first input byte picks the mode: even bytes
//! feed the rest unchanged; odd bytes append its correct CRC first, because libFuzzer
//! cannot guess a CRC-32 and would otherwise never get past the checksum into the header
//! and tensor-table parser. Any accepted blob is then stepped.
#![no_main]

use libfuzzer_sys::fuzz_target;
use policy_core::{Head, Policy, PolicyState, crc32};

fuzz_target!(|data: &[u8]| {
    let Some((&mode, rest)) = data.split_first() else {
        return;
    };
    let mut sealed;
    let blob = if mode & 1 == 1 {
        sealed = rest.to_vec();
        sealed.extend_from_slice(&crc32(rest).to_le_bytes());
        &sealed[..]
    } else {
        rest
    };
    if let Ok(p) = Policy::from_blob(blob) {
        let mut s = PolicyState::new();
        let mut obs = [0.0f32; 28];
        for (o, b) in obs.iter_mut().zip(rest.iter().rev()) {
            *o = (*b as i8) as f32 * 0.25;
        }
        let _ = p.step(&mut s, &obs);
        let _ = p.step_with_noise(&mut s, &obs, &[0.5; 5]);
        let _ = p.head_action(Head::EndToEnd, &obs, None);
    }
});
