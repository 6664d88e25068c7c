//! Which blob precisions a build runs: both with the `f32` feature (the default), int8
//! only without it (`cargo test -p policy-core --no-default-features --test precisions`,
//! as the int8 board image is built), where an f32 blob is refused by name.

use policy_core::{OBS_DIM, Policy, PolicyState, Precision};

static INT8: &[u8] = include_bytes!("data/deployed-int8.blob");
static F32: &[u8] = include_bytes!("data/deployed-f32.blob");

#[test]
fn int8_blobs_run_in_every_build() {
    let policy = Policy::from_blob(INT8).unwrap();
    assert_eq!(policy.precision(), Precision::Int8);
    let out = policy
        .step(&mut PolicyState::new(), &[0.1; OBS_DIM])
        .unwrap();
    assert!(out.action.iter().all(|a| a.is_finite() && a.abs() <= 1.0));
}

#[cfg(feature = "f32")]
#[test]
fn f32_blobs_run_with_the_f32_engine() {
    let policy = Policy::from_blob(F32).unwrap();
    assert_eq!(policy.precision(), Precision::F32);
    assert!(
        policy
            .step(&mut PolicyState::new(), &[0.1; OBS_DIM])
            .is_ok()
    );
}

#[cfg(not(feature = "f32"))]
#[test]
fn f32_blobs_are_refused_without_the_f32_engine() {
    use policy_core::BlobError;
    assert_eq!(
        Policy::from_blob(F32).unwrap_err(),
        BlobError::PrecisionNotBuilt {
            precision: Precision::F32
        }
    );
    let e = BlobError::PrecisionNotBuilt {
        precision: Precision::F32,
    };
    assert_eq!(e.to_string(), "this build has no f32 engine");
}
