//! Link-time proof that the step path cannot panic.
//!
//! `#[no_panic]` makes a function's unwinding path call a symbol that does not exist, so the
//! build fails to link unless the optimiser proved there is no panic to unwind from. Build
//! (release, whole-program, as firmware is built):
//!
//! ```sh
//! CARGO_PROFILE_RELEASE_LTO=fat CARGO_PROFILE_RELEASE_CODEGEN_UNITS=1 \
//!   cargo run -p policy-core --release --features check-no-panic --example no_panic
//! ```
//!
//! A link error naming `step_f32`/`step_int8`/… means a panic path was introduced. The
//! state estimator that may run in front of the policy is held to the same.

use no_panic::no_panic;
use policy_core::estimator::{Estimator, REALISTIC_CUBE};
use policy_core::{ACTION_DIM, Head, HeadOut, OBS_DIM, Policy, PolicyState, StepError, StepOut};

#[no_panic]
#[inline(never)]
fn step(p: &Policy<'_>, s: &mut PolicyState, obs: &[f32; OBS_DIM]) -> Result<StepOut, StepError> {
    p.step(s, obs)
}

#[no_panic]
#[inline(never)]
fn step_with_noise(
    p: &Policy<'_>,
    s: &mut PolicyState,
    obs: &[f32; OBS_DIM],
    noise: &[f32; ACTION_DIM],
) -> Result<StepOut, StepError> {
    p.step_with_noise(s, obs, noise)
}

#[no_panic]
#[inline(never)]
fn head_action(
    p: &Policy<'_>,
    head: Head,
    obs: &[f32; OBS_DIM],
    noise: Option<&[f32; ACTION_DIM]>,
) -> Result<HeadOut, StepError> {
    p.head_action(head, obs, noise)
}

#[no_panic]
#[inline(never)]
fn safe(s: &PolicyState) -> [f32; ACTION_DIM] {
    s.safe_action()
}

#[no_panic]
#[inline(never)]
fn estimate(e: &mut Estimator, obs: &[f32; OBS_DIM]) -> [f32; OBS_DIM] {
    e.estimate(obs)
}

#[no_panic]
#[inline(never)]
fn commanded(e: &mut Estimator, action: &[f32; ACTION_DIM]) {
    e.commanded(action)
}

fn main() {
    for blob in [
        &include_bytes!("../tests/data/deployed-int8.blob")[..],
        &include_bytes!("../tests/data/deployed-f32.blob")[..],
        &include_bytes!("../tests/data/end_to_end-int8.blob")[..],
        &include_bytes!("../tests/data/behaviours-int8.blob")[..],
    ] {
        let p = Policy::from_blob(std::hint::black_box(blob)).expect("golden blob");
        let mut s = PolicyState::new();
        let mut e = Estimator::new(REALISTIC_CUBE);
        let mut obs = [0.0f32; OBS_DIM];
        let mut sum = 0.0;
        for k in 0..100 {
            obs[k % OBS_DIM] = (k as f32 * 0.37).sin();
            let seen = estimate(&mut e, std::hint::black_box(&obs));
            let a = match step(&p, &mut s, &seen) {
                Ok(o) => o.action,
                Err(_) => safe(&s),
            };
            commanded(&mut e, &a);
            sum += a[0];
            let _ = step_with_noise(&p, &mut s, &obs, &[0.1; ACTION_DIM]);
            let _ = head_action(&p, Head::EndToEnd, &obs, None);
        }
        println!(
            "{:?} {:?}: 100 steps ok, checksum {sum:.6}",
            p.kind(),
            p.precision()
        );
    }
}
