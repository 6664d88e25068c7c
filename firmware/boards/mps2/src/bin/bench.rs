//! The measurement image: peak stack (by painting) and SysTick instruction counts for
//! `from_blob`, one policy step and one frame handled by the firmware, printed over
//! semihosting as `key value` lines. Run under QEMU with `-icount shift=0` (see
//! `cargo xtask embedded bench`).
//!
//! With the crate's `estimator` feature the same figures are taken behind policy-core's
//! state estimator (`REALISTIC_CUBE`), as the link image with that feature runs the policy:
//! the step loop runs estimate, step, commanded; the frames go through
//! `Firmware::with_estimator`; and the estimator alone (estimate + commanded) is timed too.
//! One source for both, so that the figures with and without differ only by the estimator.
#![no_std]
#![no_main]

use cortex_m_rt::entry;
use firmware::Firmware;
use firmware::frame::{self, MAX_FRAME, Payload};
#[cfg(feature = "estimator")]
use policy_core::estimator::{Estimator, REALISTIC_CUBE};
use policy_core::{OBS_DIM, Policy, PolicyState};
use subsume_board::semihosting::{Line, exit};
use subsume_board::{BLOB, Fatal, kernel, stack, systick};

/// Steps timed together (the SysTick resolution is divided by this).
const STEPS: u32 = 50;
/// Runs of the timed 128×128 int8 layer.
const KERNEL_RUNS: u32 = 20;
/// Calibration loop length, iterations of two instructions.
const CALIBRATION: u32 = 1_000_000;

/// A deterministic, slowly varying observation (the firmware example's triangle wave).
fn observation(t: u32) -> [f32; OBS_DIM] {
    let mut obs = [0.0f32; OBS_DIM];
    for (i, o) in obs.iter_mut().enumerate() {
        let k = (t + 7 * i as u32) % 100;
        *o = if k < 50 { k as f32 } else { (100 - k) as f32 } / 50.0 - 0.5;
    }
    obs
}

/// Kept out of line so its frame is its own, not part of `main`'s.
#[inline(never)]
fn from_blob() -> Result<Policy<'static>, policy_core::BlobError> {
    Policy::from_blob(BLOB)
}

fn report(key: &str, value: u64) {
    Line::new().str(key).str(" ").num(value).emit();
}

/// The int8 kernel alone: bit-exactness against the portable kernel, then one 128×128
/// layer (weights: the first 16 KiB of the blob in flash) timed `KERNEL_RUNS` times. Out of
/// line so its buffers are not part of `main`'s frame (the stack figures' caller share).
#[inline(never)]
fn kernel_figures() {
    report("kernel_mismatches", u64::from(kernel::mismatches()));
    let w = BLOB
        .get(..kernel::TIMED_ROWS * kernel::TIMED_COLS)
        .unwrap_or(&[]);
    let x = kernel::timed_input();
    let mut y = [0.0f32; kernel::TIMED_ROWS];
    let t0 = systick::now();
    for _ in 0..KERNEL_RUNS {
        kernel::timed_layer(w, &x, &mut y);
    }
    report(
        "kernel_ticks",
        u64::from(systick::since(t0, systick::now())),
    );
    // The products of one step alone, STEPS times: the step's share in them.
    let inputs = kernel::step_inputs();
    let t0 = systick::now();
    for _ in 0..STEPS {
        kernel::step_products(w, &inputs, &mut y);
    }
    report(
        "products_ticks",
        u64::from(systick::since(t0, systick::now())),
    );
    report(
        "kernel_macs",
        u64::from(KERNEL_RUNS) * (kernel::TIMED_ROWS * kernel::TIMED_COLS) as u64,
    );
}

/// The estimator alone: estimate + commanded (a fixed action), `STEPS` times in one
/// window (observation generation inside, as in the step loop), and its state's size.
/// Out of line, as `kernel_figures`.
#[cfg(feature = "estimator")]
#[inline(never)]
fn estimator_figures() {
    report(
        "estimator_state_bytes",
        core::mem::size_of::<Estimator>() as u64,
    );
    let mut estimator = Estimator::new(REALISTIC_CUBE);
    let action = core::hint::black_box([0.2f32, -0.1, 0.05, 0.1, -0.3]);
    let t0 = systick::now();
    for t in 0..STEPS {
        let obs = observation(t);
        core::hint::black_box(estimator.estimate(core::hint::black_box(&obs)));
        estimator.commanded(&action);
    }
    report(
        "estimator_ticks",
        u64::from(systick::since(t0, systick::now())),
    );
}

#[entry]
fn main() -> ! {
    systick::start();
    report("stack_capacity_bytes", stack::capacity() as u64);
    report("calibration_instructions", 2 * u64::from(CALIBRATION));
    report(
        "calibration_ticks",
        u64::from(systick::calibrate(CALIBRATION)),
    );

    // The caller's share of every peak below: this frame (its locals) and the reset code.
    report("main_frame_bytes", stack::depth() as u64);
    stack::paint();
    let t0 = systick::now();
    let policy = from_blob();
    let ticks = systick::since(t0, systick::now());
    report("from_blob_stack_bytes", stack::peak() as u64);
    report("from_blob_ticks", u64::from(ticks));
    let Ok(policy) = policy else {
        Fatal::BadBlob.stop()
    };

    let mut state = PolicyState::new();
    #[cfg(feature = "estimator")]
    let mut estimator = Estimator::new(REALISTIC_CUBE);
    let mut checksum = 0.0f32;
    stack::paint();
    let t0 = systick::now();
    for t in 0..STEPS {
        let obs = observation(t);
        #[cfg(feature = "estimator")]
        let obs = estimator.estimate(core::hint::black_box(&obs));
        if let Ok(out) = policy.step(&mut state, core::hint::black_box(&obs)) {
            checksum += out.action.iter().sum::<f32>();
            // (The observations are finite: no step is refused, whose safe action the
            // estimator would be told instead.)
            #[cfg(feature = "estimator")]
            estimator.commanded(&out.action);
        }
    }
    let ticks = systick::since(t0, systick::now());
    report("step_stack_bytes", stack::peak() as u64);
    report("steps", u64::from(STEPS));
    report("steps_ticks", u64::from(ticks));
    // Observation generation is inside the timed loop; time it alone to subtract it.
    let t0 = systick::now();
    for t in 0..STEPS {
        core::hint::black_box(observation(core::hint::black_box(t)));
    }
    report(
        "observations_ticks",
        u64::from(systick::since(t0, systick::now())),
    );
    report("checksum_finite", u64::from(checksum.is_finite()));

    kernel_figures();
    #[cfg(feature = "estimator")]
    estimator_figures();

    #[cfg(not(feature = "estimator"))]
    let mut fw = Firmware::new(policy);
    #[cfg(feature = "estimator")]
    let mut fw = Firmware::with_estimator(policy, REALISTIC_CUBE);
    let mut buf = [0u8; MAX_FRAME];
    let mut replies = 0u64;
    let mut frame_ticks = 0u64;
    stack::paint();
    for seq in 1..=STEPS {
        let obs = observation(seq);
        let Ok(request) = frame::encode(seq, &Payload::Observation(obs), &mut buf) else {
            exit(6)
        };
        let t0 = systick::now();
        fw.feed(request, &mut |_reply| replies += 1);
        frame_ticks += u64::from(systick::since(t0, systick::now()));
    }
    report("frame_stack_bytes", stack::peak() as u64);
    report("frames", u64::from(STEPS));
    report("frames_ticks", frame_ticks);
    report("replies", replies);
    exit(0)
}
