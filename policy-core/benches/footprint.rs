//! Memory footprint: state and policy sizes, blob sizes, and the stack `step` uses,
//! measured by painting. Exits non-zero if a budget is exceeded.
//!
//! `cargo bench -p policy-core --bench footprint`

use std::hint::black_box;
use std::mem::size_of;

use policy_core::estimator::{Estimator, REALISTIC_CUBE};
use policy_core::{Head, OBS_DIM, Policy, PolicyState, StepOut};

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/");
/// Budget for `size_of::<PolicyState>()` plus the stack of one step, and for the control
/// loop behind the state estimator (both states, the estimate and the step's stack).
const STATE_PLUS_SCRATCH_BUDGET: usize = 2048;
/// Budget for the deployed int8 blob (flash).
const INT8_BLOB_BUDGET: usize = 56 * 1024;

const PAINT: usize = 32 * 1024;
const MARGIN: usize = 256;
const COLOUR: u8 = 0xA5;

/// Bytes of stack below this frame that `f` touched: paint a region below the current stack
/// pointer, run `f`, find the lowest byte that changed.
#[inline(never)]
fn stack_used(f: &dyn Fn()) -> usize {
    let marker = 0u8;
    let top = black_box(&marker) as *const u8 as usize - MARGIN;
    let bottom = top - PAINT;
    for a in bottom..top {
        // SAFETY: [bottom, top) lies inside this thread's 1 MiB stack (spawned below), below
        // every live frame; nothing else uses it while we paint and read it back.
        unsafe { std::ptr::write_volatile(a as *mut u8, COLOUR) };
    }
    f();
    let mut lowest = top;
    for a in bottom..top {
        // SAFETY: as above.
        if unsafe { std::ptr::read_volatile(a as *const u8) } != COLOUR {
            lowest = a;
            break;
        }
    }
    top + MARGIN - lowest
}

fn on_big_stack<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> T {
    std::thread::Builder::new()
        .stack_size(1 << 20)
        .spawn(f)
        .unwrap()
        .join()
        .unwrap()
}

fn main() {
    // `cargo bench` passes `--bench`; ignore arguments.
    print_type_sizes();
    let mut ok = blobs_within_budget();
    for name in ["deployed-int8", "deployed-f32"] {
        ok &= stacks_within_budget(name, &measure_stacks(name));
    }
    if !ok {
        eprintln!("footprint budget exceeded");
        std::process::exit(1);
    }
}

/// The sizes of the types firmware holds in RAM: printed for the record, no budget of
/// their own (the state's counts in the stack budget of [`stacks_within_budget`]).
fn print_type_sizes() {
    println!("size_of::<PolicyState>() = {} B", size_of::<PolicyState>());
    println!(
        "size_of::<Policy>()      = {} B (borrowed views into the blob; can live in a static)",
        size_of::<Policy<'static>>()
    );
    println!("size_of::<StepOut>()     = {} B", size_of::<StepOut>());
    println!("size_of::<Estimator>()   = {} B", size_of::<Estimator>());
}

/// Prints the size of every golden blob; whether the deployed int8 blob (what the board
/// image carries in flash) is within [`INT8_BLOB_BUDGET`].
fn blobs_within_budget() -> bool {
    let mut ok = true;
    for name in [
        "deployed-int8",
        "deployed-f32",
        "behaviours-int8",
        "end_to_end-int8",
        "end_to_end-f32",
    ] {
        let len = std::fs::metadata(format!("{DATA}{name}.blob"))
            .unwrap()
            .len() as usize;
        let note = if name == "deployed-int8" {
            let pass = len <= INT8_BLOB_BUDGET;
            ok &= pass;
            format!(
                "  (budget {INT8_BLOB_BUDGET} B: {})",
                if pass { "ok" } else { "EXCEEDED" }
            )
        } else {
            String::new()
        };
        println!(
            "blob {name:<16} {len:>7} B = {:>6.1} KiB{note}",
            len as f64 / 1024.0
        );
    }
    ok
}

/// Stack bytes each call of one blob touched, from painting ([`stack_used`]); `baseline`
/// is what measuring an empty closure costs, subtracted from the others.
struct Stacks {
    baseline: usize,
    step: usize,
    noisy: usize,
    load: usize,
    estimated: usize,
}

/// Measures the stack of `step`, of `step_with_noise` with `head_action`, of `from_blob`
/// and of the control loop behind the estimator, for the golden blob `name`, on a thread
/// of its own with a stack large enough to paint ([`on_big_stack`]).
fn measure_stacks(name: &'static str) -> Stacks {
    on_big_stack(move || {
        let blob: &'static [u8] = Box::leak(
            std::fs::read(format!("{DATA}{name}.blob"))
                .unwrap()
                .into_boxed_slice(),
        );
        let policy = Policy::from_blob(blob).unwrap();
        let obs = [0.3f32; OBS_DIM];
        let baseline = stack_used(&|| {
            black_box(());
        });
        let step = stack_used(&|| {
            let mut s = PolicyState::new();
            black_box(policy.step(black_box(&mut s), black_box(&obs)).ok());
        });
        let noisy = stack_used(&|| {
            let mut s = PolicyState::new();
            black_box(
                policy
                    .step_with_noise(black_box(&mut s), black_box(&obs), &[0.5; 5])
                    .ok(),
            );
            black_box(
                policy
                    .head_action(Head::Grasp, black_box(&obs), Some(&[0.5; 5]))
                    .ok(),
            );
        });
        let load = stack_used(&|| {
            black_box(Policy::from_blob(black_box(blob)).ok());
        });
        // A controller behind a noisy, late sensor: both states live as long as the
        // loop, the estimate feeds the step, the action goes back to the estimator.
        let estimated = stack_used(&|| {
            let mut s = PolicyState::new();
            let mut e = Estimator::new(REALISTIC_CUBE);
            let seen = e.estimate(black_box(&obs));
            if let Ok(out) = policy.step(black_box(&mut s), black_box(&seen)) {
                e.commanded(&out.action);
            }
            black_box(&e);
        });
        Stacks {
            baseline,
            step,
            noisy,
            load,
            estimated,
        }
    })
}

/// Prints the stacks of blob `name`; whether the step and the control loop behind the
/// estimator are each within [`STATE_PLUS_SCRATCH_BUDGET`].
fn stacks_within_budget(name: &str, stacks: &Stacks) -> bool {
    let Stacks {
        baseline,
        step,
        noisy,
        load,
        estimated,
    } = *stacks;
    // The closures hold the state on the stack, so `step` includes the state itself.
    let step_net = step - baseline;
    let step_pass = step_net <= STATE_PLUS_SCRATCH_BUDGET;
    println!(
        "{name}: stack of step (state on the stack included) {step_net} B; step_with_noise/head_action {} B; from_blob {} B  \
         (state + scratch budget {STATE_PLUS_SCRATCH_BUDGET} B: {})",
        noisy - baseline,
        load - baseline,
        if step_pass { "ok" } else { "EXCEEDED" }
    );
    let estimated_net = estimated - baseline;
    let estimated_pass = estimated_net <= STATE_PLUS_SCRATCH_BUDGET;
    println!(
        "{name}: stack of estimate + step + commanded (both states on the stack included) {estimated_net} B  \
         (state + scratch budget {STATE_PLUS_SCRATCH_BUDGET} B: {})",
        if estimated_pass { "ok" } else { "EXCEEDED" }
    );
    step_pass && estimated_pass
}
