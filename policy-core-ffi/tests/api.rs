//! The C ABI called as C calls it (raw pointers), on policy-core's golden blobs: what it
//! computes is policy-core's `Policy::step`, bit for bit, and every misuse and every bad
//! blob gives its own status code.

mod common;

use std::ffi::{CStr, c_void};
use std::ptr;

use common::rng::obs;
use common::{BLOBS, Mem, bits, read, reseal, sealed, set_f32};
use policy_core::{Behaviour, Policy, PolicyState};
use subsume_policy::{
    SUBSUME_BEHAVIOUR_APPROACH, SUBSUME_BEHAVIOUR_NONE, SUBSUME_INPUT_LEN, SUBSUME_OUTPUT_LEN,
    SUBSUME_POLICY_MAX_ALIGN, SUBSUME_POLICY_MAX_SIZE, SubsumePolicy, SubsumeStatus,
    subsume_policy_align, subsume_policy_init, subsume_policy_reset, subsume_policy_size,
    subsume_policy_step, subsume_status_name,
};

/// `subsume_policy_init` on `mem` and `blob`: its status and `*out`.
fn init(mem: *mut c_void, mem_len: usize, blob: &[u8]) -> (SubsumeStatus, *mut SubsumePolicy) {
    let mut out = ptr::dangling_mut::<SubsumePolicy>();
    // SAFETY: `mem` is the caller's valid memory of `mem_len` bytes (or deliberately
    // null), `blob` a live slice, `out` a local.
    let s = unsafe { subsume_policy_init(mem, mem_len, blob.as_ptr(), blob.len(), &mut out) };
    (s, out)
}

/// A policy object over `blob` in `mem`, which must succeed.
fn ready(mem: &mut Mem, blob: &[u8]) -> *mut SubsumePolicy {
    let (s, p) = init(mem.ptr(), mem.0.len(), blob);
    assert_eq!(s, SubsumeStatus::OK);
    assert_eq!(
        p.cast::<c_void>(),
        mem.ptr(),
        "the object lives at the start of mem"
    );
    p
}

/// One step through the C ABI: status, action, behaviour byte (0xEE if not written).
fn step(p: *mut SubsumePolicy, input: &[f32; 28]) -> (SubsumeStatus, [f32; 5], u8) {
    let mut out = [f32::NAN; 5];
    let mut b = 0xEE;
    // SAFETY: `p` came from a successful init on live memory; the arrays are locals of
    // the right lengths.
    let s = unsafe { subsume_policy_step(p, input.as_ptr(), out.as_mut_ptr(), &mut b) };
    (s, out, b)
}

fn status_of_blob(blob: &[u8]) -> SubsumeStatus {
    let mut mem = Mem::new();
    let before = mem.0;
    let (s, out) = init(mem.ptr(), mem.0.len(), blob);
    if s != SubsumeStatus::OK {
        assert!(out.is_null(), "*out is NULL after a failed init");
        assert_eq!(mem.0, before, "a failed init leaves mem as it was");
    }
    s
}

#[test]
fn size_and_alignment_fit_the_compile_time_bounds() {
    let (size, align) = (subsume_policy_size(), subsume_policy_align());
    assert!(size > 0 && size <= SUBSUME_POLICY_MAX_SIZE, "{size}");
    assert!(
        align.is_power_of_two() && align <= SUBSUME_POLICY_MAX_ALIGN,
        "{align}"
    );
    assert_eq!(size % align, 0);
    assert_eq!((SUBSUME_INPUT_LEN, SUBSUME_OUTPUT_LEN), (28, 5));
    // The object is the policy, its state and a mark: no hidden buffers.
    let parts = size_of::<Policy<'static>>() + size_of::<PolicyState>();
    assert!(size >= parts && size <= parts + 16, "{size} vs {parts}");
}

/// Every golden blob, 150 steps with a reset every 50 (both sides), the C ABI against
/// `Policy::step` on a `PolicyState` of its own: the same action bits, the same behaviour.
#[test]
fn steps_equal_policy_core_bit_for_bit_on_every_golden_blob() {
    for name in BLOBS {
        let blob = read(name);
        let mut mem = Mem::new();
        let p = ready(&mut mem, &blob);
        let policy = Policy::from_blob(&blob).unwrap();
        let mut state = PolicyState::new();
        let mut seen = [false; 3];
        for k in 0..150u64 {
            if k > 0 && k.is_multiple_of(50) {
                // SAFETY: `p` is the live object built above.
                assert_eq!(unsafe { subsume_policy_reset(p) }, SubsumeStatus::OK);
                state.reset();
            }
            let o = obs(1000 + k);
            let want = policy.step(&mut state, &o).unwrap();
            let (s, action, b) = step(p, &o);
            assert_eq!(s, SubsumeStatus::OK, "{name} step {k}");
            assert_eq!(bits(&action), bits(&want.action), "{name} step {k}");
            let code = want.behaviour.map_or(SUBSUME_BEHAVIOUR_NONE, |b| b as u8);
            assert_eq!(b, code, "{name} step {k}");
            if let Some(b) = want.behaviour {
                seen[b.index()] = true;
            }
        }
        match name {
            // The arbiter switches behaviours on these inputs (as in policy-core's tests).
            n if n.starts_with("deployed") => {
                assert!(seen.iter().filter(|s| **s).count() >= 2, "{name}: {seen:?}")
            }
            // Behaviours-only models run the state's behaviour, approach after a reset.
            n if n.starts_with("behaviours") => assert_eq!(seen, [true, false, false]),
            _ => assert_eq!(seen, [false; 3]),
        }
    }
}

#[test]
fn behaviour_pointer_is_optional_and_changes_nothing() {
    let blob = read("deployed-int8.blob");
    let (mut m1, mut m2) = (Mem::new(), Mem::new());
    let (p1, p2) = (ready(&mut m1, &blob), ready(&mut m2, &blob));
    for k in 0..20 {
        let o = obs(k);
        let (s1, a1, _) = step(p1, &o);
        let mut a2 = [0.0f32; 5];
        // SAFETY: live object, local arrays; a NULL behaviour pointer is allowed.
        let s2 = unsafe { subsume_policy_step(p2, o.as_ptr(), a2.as_mut_ptr(), ptr::null_mut()) };
        assert_eq!((s1, s2), (SubsumeStatus::OK, SubsumeStatus::OK));
        assert_eq!(bits(&a1), bits(&a2));
    }
}

/// After a history of steps the arbiter's memory changes which behaviour an input gets;
/// after a reset the input gets what it gets from a fresh state.
#[test]
fn reset_starts_a_new_episode() {
    for name in ["deployed-f32.blob", "deployed-int8.blob"] {
        let blob = read(name);
        let policy = Policy::from_blob(&blob).unwrap();
        let mut history = PolicyState::new();
        for k in 0..30 {
            policy.step(&mut history, &obs(k)).unwrap();
        }
        // An input whose behaviour the history changes (policy-core decides which).
        let behaviour = |s: &PolicyState, o: &[f32; 28]| policy.step(&mut { *s }, o).unwrap();
        let probe = (100..1100)
            .map(obs)
            .find(|o| {
                behaviour(&history, o).behaviour != behaviour(&PolicyState::new(), o).behaviour
            })
            .expect("some input's behaviour depends on the history");
        let fresh = behaviour(&PolicyState::new(), &probe);
        let mut mem = Mem::new();
        let p = ready(&mut mem, &blob);
        for k in 0..30 {
            step(p, &obs(k));
        }
        // SAFETY: live object.
        assert_eq!(unsafe { subsume_policy_reset(p) }, SubsumeStatus::OK);
        let (s, action, b) = step(p, &probe);
        assert_eq!(s, SubsumeStatus::OK);
        assert_eq!(b, fresh.behaviour.unwrap() as u8, "{name}");
        assert_eq!(bits(&action), bits(&fresh.action), "{name}");
    }
}

#[test]
fn init_refuses_null_small_and_misaligned_memory() {
    let blob = read("end_to_end-int8.blob");
    let size = subsume_policy_size();
    let mut mem = Mem::new();
    let before = mem.0;
    let p = blob.as_ptr();
    let n = blob.len();
    let mut out = ptr::dangling_mut::<SubsumePolicy>();
    // SAFETY (all calls below): every non-null pointer is to live memory of the stated
    // length; the null and misaligned ones are what is being tested.
    unsafe {
        // out NULL: nothing to report into, nothing written.
        assert_eq!(
            subsume_policy_init(mem.ptr(), size, p, n, ptr::null_mut()),
            SubsumeStatus::NULL_POINTER
        );
        // out misaligned.
        let mut slots = [ptr::null_mut::<SubsumePolicy>(); 2];
        let odd = slots
            .as_mut_ptr()
            .cast::<u8>()
            .add(1)
            .cast::<*mut SubsumePolicy>();
        assert_eq!(
            subsume_policy_init(mem.ptr(), size, p, n, odd),
            SubsumeStatus::MISALIGNED
        );
        assert_eq!(mem.0, before);
        for (mem_ptr, mem_len, blob_ptr, want) in [
            (ptr::null_mut(), size, p, SubsumeStatus::NULL_POINTER),
            (mem.ptr(), size, ptr::null(), SubsumeStatus::NULL_POINTER),
            (mem.ptr(), size - 1, p, SubsumeStatus::BUFFER_TOO_SMALL),
            (mem.ptr(), 0, p, SubsumeStatus::BUFFER_TOO_SMALL),
            (mem.ptr().byte_add(1), size, p, SubsumeStatus::MISALIGNED),
            (
                mem.ptr().byte_add(subsume_policy_align() / 2),
                size,
                p,
                SubsumeStatus::MISALIGNED,
            ),
        ] {
            out = ptr::dangling_mut();
            let s = subsume_policy_init(mem_ptr, mem_len, blob_ptr, n, &mut out);
            assert_eq!(s, want, "{mem_ptr:?} {mem_len} {blob_ptr:?}");
            assert!(out.is_null(), "*out is set to NULL on failure");
            assert_eq!(mem.0, before, "mem untouched on failure");
        }
        // Exactly the size, at exactly the alignment, is enough.
        let s = subsume_policy_init(mem.ptr(), size, p, n, &mut out);
        assert_eq!(s, SubsumeStatus::OK);
        assert_eq!(out.cast::<c_void>(), mem.ptr());
        assert!(
            mem.0[size..].iter().all(|&b| b == 0xA5),
            "nothing written past the size"
        );
    }
}

#[test]
fn init_refuses_impossible_lengths_and_memory_inside_the_blob() {
    let mut blob = read("end_to_end-int8.blob");
    let mut mem = Mem::new();
    let size = subsume_policy_size();
    let mut out = ptr::null_mut();
    // SAFETY: the lengths are refused before the blob is read; the overlapping memory is
    // refused before anything is written.
    unsafe {
        for len in [usize::MAX, isize::MAX as usize + 1] {
            let s = subsume_policy_init(mem.ptr(), size, blob.as_ptr(), len, &mut out);
            assert_eq!(s, SubsumeStatus::BLOB_TOO_LARGE, "{len}");
        }
        // A blob that would wrap past the end of the address space.
        let high = ptr::without_provenance::<u8>(usize::MAX - 8);
        let s = subsume_policy_init(mem.ptr(), size, high, 16, &mut out);
        assert_eq!(s, SubsumeStatus::BLOB_TOO_LARGE);
        // The object placed inside the blob, or the blob inside the object's memory.
        let copy = blob.clone();
        let inside = blob.as_mut_ptr().add(64);
        let inside = inside.add(inside.align_offset(16)).cast::<c_void>();
        let s = subsume_policy_init(inside, size, blob.as_ptr(), blob.len(), &mut out);
        assert_eq!(s, SubsumeStatus::OVERLAP);
        assert_eq!(blob, copy, "the blob is not written");
        let s = subsume_policy_init(mem.ptr(), size, mem.0.as_ptr().add(size - 1), 8, &mut out);
        assert_eq!(s, SubsumeStatus::OVERLAP);
        // Adjacent is not overlapping: the blob right after the object's bytes.
        let s = subsume_policy_init(mem.ptr(), size, mem.0.as_ptr().add(size), 8, &mut out);
        assert_ne!(s, SubsumeStatus::OVERLAP);
    }
}

#[test]
fn reset_and_step_refuse_null_misaligned_and_uninitialised_objects() {
    let blob = read("deployed-int8.blob");
    let mut mem = Mem::new();
    let p = ready(&mut mem, &blob);
    let o = obs(3);
    let mut out = [7.0f32; 5];
    let mut b = 0xEE;
    // Memory that `subsume_policy_init` never touched (zeros, or pattern bytes).
    let mut zeros = Mem::new();
    zeros.0 = [0; 2048];
    let mut pattern = Mem::new();
    // SAFETY: every non-null pointer is to live memory of the needed size; the null,
    // misaligned and uninitialised ones are what is being tested, and are refused
    // before the object or the arrays are accessed beyond the mark.
    unsafe {
        let odd_obj = p.byte_add(subsume_policy_align() / 2);
        for (policy, want) in [
            (ptr::null_mut(), SubsumeStatus::NULL_POINTER),
            (odd_obj, SubsumeStatus::MISALIGNED),
            (zeros.ptr().cast(), SubsumeStatus::INVALID_HANDLE),
            (pattern.ptr().cast(), SubsumeStatus::INVALID_HANDLE),
        ] {
            assert_eq!(subsume_policy_reset(policy), want);
            let s = subsume_policy_step(policy, o.as_ptr(), out.as_mut_ptr(), &mut b);
            assert_eq!(s, want);
            assert_eq!((out, b), ([7.0; 5], 0xEE), "nothing written");
        }
        assert!(
            zeros.0.iter().all(|&x| x == 0),
            "a refused reset writes nothing"
        );
        // Null and misaligned arrays on a valid object.
        let s = subsume_policy_step(p, ptr::null(), out.as_mut_ptr(), &mut b);
        assert_eq!(s, SubsumeStatus::NULL_POINTER);
        let s = subsume_policy_step(p, o.as_ptr(), ptr::null_mut(), &mut b);
        assert_eq!(s, SubsumeStatus::NULL_POINTER);
        let mut wide = [0.0f32; 30];
        let odd_in = wide.as_ptr().cast::<u8>().add(2).cast::<f32>();
        let s = subsume_policy_step(p, odd_in, out.as_mut_ptr(), &mut b);
        assert_eq!(s, SubsumeStatus::MISALIGNED);
        let odd_out = wide.as_mut_ptr().cast::<u8>().add(1).cast::<f32>();
        let s = subsume_policy_step(p, o.as_ptr(), odd_out, &mut b);
        assert_eq!(s, SubsumeStatus::MISALIGNED);
        assert!(wide.iter().all(|&x| x == 0.0));
        assert_eq!((out, b), ([7.0; 5], 0xEE), "nothing written");
    }
    // None of it touched the state: the next step is the first step.
    let policy = Policy::from_blob(&blob).unwrap();
    let want = policy.step(&mut PolicyState::new(), &o).unwrap();
    assert_eq!(bits(&step(p, &o).1), bits(&want.action));
}

/// A NaN or infinity anywhere in the input is refused: the state is unchanged and the
/// output is the safe action (no motion, the last good gripper command).
#[test]
fn non_finite_input_is_refused_with_the_safe_action() {
    for name in [
        "deployed-int8.blob",
        "deployed-f32.blob",
        "end_to_end-int8.blob",
    ] {
        let blob = read(name);
        let mut mem = Mem::new();
        let p = ready(&mut mem, &blob);
        let policy = Policy::from_blob(&blob).unwrap();
        let mut state = PolicyState::new();
        let mut last = [0.0f32; 5];
        for k in 0..9 {
            last = step(p, &obs(k)).1;
            policy.step(&mut state, &obs(k)).unwrap();
        }
        assert_ne!(last[4], 0.0);
        for index in 0..SUBSUME_INPUT_LEN {
            for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
                let mut o = obs(50);
                o[index] = bad;
                let (s, action, b) = step(p, &o);
                assert_eq!(
                    s,
                    SubsumeStatus::NON_FINITE_INPUT,
                    "{name} [{index}] = {bad}"
                );
                assert_eq!(bits(&action), bits(&[0.0, 0.0, 0.0, 0.0, last[4]]));
                assert_eq!(b, 0xEE, "behaviour not written on a refused step");
            }
        }
        // The refused steps changed nothing: the stream goes on as if they never came.
        for k in 9..20 {
            let want = policy.step(&mut state, &obs(k)).unwrap();
            assert_eq!(bits(&step(p, &obs(k)).1), bits(&want.action), "{name} {k}");
        }
    }
}

/// A valid blob whose weights overflow f32 on any input (the first layer's biases at
/// `f32::MAX`): the network's output is not finite, and the step is refused.
#[test]
fn non_finite_output_is_refused_with_the_safe_action() {
    let mut blob = read("deployed-f32.blob");
    for row in 0..128 {
        set_f32(&mut blob, "features.0.bias", row, f32::MAX);
    }
    let mut mem = Mem::new();
    let p = ready(&mut mem, &blob);
    let (s, action, b) = step(p, &obs(1));
    assert_eq!(s, SubsumeStatus::NON_FINITE_OUTPUT);
    assert_eq!(
        bits(&action),
        bits(&[0.0; 5]),
        "safe action before any good step"
    );
    assert_eq!(b, 0xEE);
    let policy = Policy::from_blob(&blob).unwrap();
    let e = policy.step(&mut PolicyState::new(), &obs(1)).unwrap_err();
    assert_eq!(SubsumeStatus::from(e), s);
}

/// Real blobs damaged in one place each, most re-sealed with a correct CRC so that the
/// check behind the CRC is reached: each gives its own code, the one policy-core's
/// `BlobError` maps to.
#[test]
fn every_reachable_blob_error_has_its_code() {
    let good = read("end_to_end-f32.blob");
    let int8 = read("deployed-int8.blob");
    let body = &good[..good.len() - 4];
    let edit = |at: usize, bytes: &[u8]| {
        let mut b = good.clone();
        b[at..at + bytes.len()].copy_from_slice(bytes);
        reseal(&mut b);
        b
    };
    // Offsets in end_to_end-f32.blob's header are FORMAT.md's annotated dump: kind at
    // 0x05, obs_clip at 0x07, tensor count at 0x0b, "normalizer.mean" at 0x0d (15 bytes),
    // its shape at 0x1c, dtype 0x1e, offset 0x1f, len 0x20; normalizer.std's offset 0x33.
    assert_eq!(&good[0x0d..0x1c], b"normalizer.mean");
    assert_eq!(&good[0x1c..0x21], [0x01, 0x1c, 0x00, 0x00, 0x70]);
    let mut flipped = good.clone();
    let mid = flipped.len() / 2;
    flipped[mid] ^= 0x01;
    let mut bad_crc = good.clone();
    let last = bad_crc.len() - 1;
    bad_crc[last] ^= 0x80;
    // The last entry (heads.end_to_end.log_std.bias, 0x111..0x136, up to the data) cut
    // out of the table and the count lowered to 9: the data is intact, a tensor missing.
    assert_eq!(&good[0x112..0x12f], b"heads.end_to_end.log_std.bias");
    let mut short_table = [&body[..0x111], &body[0x136..]].concat();
    short_table[0x0b] = 9;
    let short_table = sealed(&short_table);
    let mut trailing = body.to_vec();
    trailing.extend_from_slice(&[0; 4]);
    let cases: Vec<(&str, Vec<u8>, SubsumeStatus)> = vec![
        ("empty", vec![], SubsumeStatus::TRUNCATED),
        ("three bytes", good[..3].to_vec(), SubsumeStatus::TRUNCATED),
        (
            "header cut short, CRC right",
            sealed(&good[..40]),
            SubsumeStatus::TRUNCATED,
        ),
        (
            "data cut short, CRC right",
            sealed(&body[..body.len() - 100]),
            SubsumeStatus::TRUNCATED,
        ),
        (
            "last 100 bytes lost",
            good[..good.len() - 100].to_vec(),
            SubsumeStatus::CRC_MISMATCH,
        ),
        (
            "bit flipped in the data",
            flipped,
            SubsumeStatus::CRC_MISMATCH,
        ),
        ("stored CRC damaged", bad_crc, SubsumeStatus::CRC_MISMATCH),
        ("bad magic", edit(0, b"SBPX"), SubsumeStatus::BAD_MAGIC),
        (
            "version 2",
            edit(4, &[2]),
            SubsumeStatus::UNSUPPORTED_VERSION,
        ),
        ("kind tag 7", edit(5, &[7]), SubsumeStatus::MALFORMED_HEADER),
        (
            "obs_clip 0",
            edit(7, &0.0f32.to_le_bytes()),
            SubsumeStatus::BAD_CLIP,
        ),
        (
            "obs_clip NaN",
            edit(7, &f32::NAN.to_le_bytes()),
            SubsumeStatus::BAD_CLIP,
        ),
        (
            "table without its last entry",
            short_table,
            SubsumeStatus::MISSING_TENSOR,
        ),
        (
            "unknown name",
            edit(0x0d, b"normalizer.meal"),
            SubsumeStatus::UNEXPECTED_TENSOR,
        ),
        (
            "known name, wrong place",
            edit(0x0d, b"features.0.bias"),
            SubsumeStatus::TENSOR_OUT_OF_ORDER,
        ),
        (
            "shape [27]",
            edit(0x1d, &[0x1b]),
            SubsumeStatus::SHAPE_MISMATCH,
        ),
        ("dtype i8", edit(0x1e, &[1]), SubsumeStatus::DTYPE_MISMATCH),
        ("offset 1", edit(0x1f, &[1]), SubsumeStatus::BAD_OFFSET),
        ("len 108", edit(0x20, &[0x6c]), SubsumeStatus::BAD_LENGTH),
        (
            "bytes after the last tensor",
            sealed(&trailing),
            SubsumeStatus::TRAILING_DATA,
        ),
        (
            "NaN bias",
            {
                let mut b = good.clone();
                set_f32(&mut b, "features.0.bias", 3, f32::NAN);
                b
            },
            SubsumeStatus::NON_FINITE_WEIGHT,
        ),
        (
            "zero std",
            {
                let mut b = good.clone();
                set_f32(&mut b, "normalizer.std", 5, 0.0);
                b
            },
            SubsumeStatus::BAD_NORMALIZER,
        ),
        (
            "zero int8 scale",
            {
                let mut b = int8.clone();
                set_f32(&mut b, "features.0.weight_scale", 2, 0.0);
                b
            },
            SubsumeStatus::BAD_SCALE,
        ),
    ];
    for (what, blob, want) in &cases {
        let rust = Policy::from_blob(blob)
            .map(|_| ())
            .map_err(SubsumeStatus::from);
        assert_eq!(rust, Err(*want), "{what}: policy-core says {rust:?}");
        assert_eq!(status_of_blob(blob), *want, "{what}");
    }
    // Every blob-error code but PRECISION_NOT_BUILT (only without policy-core's f32
    // engine) is reached above.
    let reached: std::collections::BTreeSet<i32> = cases.iter().map(|c| c.2 as i32).collect();
    let blob_codes: Vec<i32> = SubsumeStatus::ALL
        .iter()
        .map(|s| *s as i32)
        .filter(|v| (16..48).contains(v) && *v != SubsumeStatus::PRECISION_NOT_BUILT as i32)
        .collect();
    assert_eq!(reached.into_iter().collect::<Vec<_>>(), blob_codes);
    // The original blobs are all fine.
    for name in BLOBS {
        assert_eq!(status_of_blob(&read(name)), SubsumeStatus::OK, "{name}");
    }
}

#[test]
fn every_code_has_its_header_name() {
    let header = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("include/subsume_policy.h"),
    )
    .unwrap();
    // The enumerators as the header defines them: `SUBSUME_STATUS_<NAME> = <value>,`.
    let in_header: Vec<(String, i32)> = header
        .lines()
        .filter_map(|l| {
            let (name, value) = l.trim().strip_suffix(',')?.split_once(" = ")?;
            name.starts_with("SUBSUME_STATUS_")
                .then(|| (name.to_string(), value.parse().unwrap()))
        })
        .collect();
    assert_eq!(in_header.len(), SubsumeStatus::ALL.len());
    for (s, (name, value)) in SubsumeStatus::ALL.iter().zip(&in_header) {
        assert_eq!(*s as i32, *value);
        let p = subsume_status_name(*value);
        // SAFETY: the function returns a static NUL-terminated string, never NULL.
        let got = unsafe { CStr::from_ptr(p) }.to_str().unwrap();
        assert_eq!(got, name);
        assert_eq!(s.name().to_str().unwrap(), name);
        assert_eq!(
            subsume_status_name(*value),
            p,
            "the same static string every time"
        );
    }
    for raw in [-1, 7, 15, 34, 47, 52, 64, i32::MIN, i32::MAX] {
        // SAFETY: as above.
        let got = unsafe { CStr::from_ptr(subsume_status_name(raw)) };
        assert_eq!(got, c"SUBSUME_STATUS_UNKNOWN", "{raw}");
    }
    let distinct: std::collections::BTreeSet<&str> =
        in_header.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(distinct.len(), in_header.len());
}

#[test]
fn behaviours_model_reports_approach_until_told_otherwise() {
    let blob = read("behaviours-int8.blob");
    let mut mem = Mem::new();
    let p = ready(&mut mem, &blob);
    for k in 0..5 {
        assert_eq!(step(p, &obs(k)).2, SUBSUME_BEHAVIOUR_APPROACH);
    }
    assert_eq!(Behaviour::Approach as u8, SUBSUME_BEHAVIOUR_APPROACH);
}
