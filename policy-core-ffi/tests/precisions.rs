//! Which blobs the library takes, with and without policy-core's f32 engine (feature
//! `f32`, default): without it an f32 blob is refused by its own code, and int8 blobs
//! step as usual. `cargo test -p policy-core-ffi --no-default-features --test precisions`

mod common;

use std::ptr;

use common::{Mem, read};
use subsume_policy::{SubsumePolicy, SubsumeStatus, subsume_policy_init};

fn init(blob: &[u8]) -> SubsumeStatus {
    let mut mem = Mem::new();
    let mut out = ptr::null_mut::<SubsumePolicy>();
    // SAFETY: live memory of the stated lengths, and a local for `out`.
    unsafe { subsume_policy_init(mem.ptr(), mem.0.len(), blob.as_ptr(), blob.len(), &mut out) }
}

#[test]
fn blobs_of_each_precision() {
    let f32_status = if cfg!(feature = "f32") {
        SubsumeStatus::OK
    } else {
        SubsumeStatus::PRECISION_NOT_BUILT
    };
    for name in common::BLOBS {
        let want = if name.contains("f32") {
            f32_status
        } else {
            SubsumeStatus::OK
        };
        assert_eq!(init(&read(name)), want, "{name}");
    }
}
