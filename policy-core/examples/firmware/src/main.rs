//! A minimal firmware image: `#![no_std]`, `#![no_main]`, its own panic handler, the policy
//! blob linked into flash with `include_bytes!`, and a control loop that owns one
//! `PolicyState` on the stack. Nothing here is host-specific except the two small `cfg`
//! blocks that give the program an entry point.
//!
//! Host (here):   `cargo run --release --manifest-path policy-core/examples/firmware/Cargo.toml`
//! Cortex-M4F/M7: `rustup target add thumbv7em-none-eabihf`, then
//!                `cargo build --release --target thumbv7em-none-eabihf --manifest-path …`
//! Whole-image panic freedom: add `--features panic-never` (release only); the link fails
//! if the optimiser could not remove every panic path.
#![no_std]
#![no_main]

use core::panic::PanicInfo;

use policy_core::{ACTION_DIM, OBS_DIM, Policy, PolicyState};

/// The deployed int8 policy, placed in flash by the linker (no copy to RAM).
static BLOB: &[u8] = include_bytes!("../../../tests/data/deployed-int8.blob");

/// Control steps per episode (Fetch runs 50).
const EPISODE: u32 = 50;

/// Stand-in for the robot's sensors: a deterministic, slowly varying observation.
fn read_sensors(t: u32, obs: &mut [f32; OBS_DIM]) {
    for (i, o) in obs.iter_mut().enumerate() {
        let k = (t + 7 * i as u32) % 100; // a triangle wave in [-0.5, 0.5]
        *o = if k < 50 { k as f32 } else { (100 - k) as f32 } / 50.0 - 0.5;
    }
}

/// Stand-in for the motor interface.
fn send_action(action: &[f32; ACTION_DIM], checksum: &mut f32) {
    *checksum += action.iter().sum::<f32>();
}

/// The firmware proper; returns 0 when every step produced an in-range action.
fn run() -> i32 {
    let policy = match Policy::from_blob(BLOB) {
        Ok(p) => p,
        Err(_) => return 1, // a real board would report the BlobError and refuse to arm
    };
    let mut state = PolicyState::new();
    let mut obs = [0.0f32; OBS_DIM];
    let mut checksum = 0.0f32;
    for t in 0..10 * EPISODE {
        if t % EPISODE == 0 {
            state.reset();
        }
        read_sensors(t, &mut obs);
        let action = match policy.step(&mut state, &obs) {
            Ok(out) => out.action,
            Err(_) => state.safe_action(), // hold position, keep the gripper command
        };
        if action.iter().any(|a| !(a.abs() <= 1.0)) {
            return 2;
        }
        send_action(&action, &mut checksum);
    }
    if checksum.is_finite() { 0 } else { 3 }
}

#[cfg(not(feature = "panic-never"))]
#[panic_handler]
fn panic(_: &PanicInfo) -> ! {
    // A real board would log, put the outputs in their safe state and reset.
    loop {}
}

#[cfg(feature = "panic-never")]
#[panic_handler]
fn panic(_: &PanicInfo) -> ! {
    unsafe extern "C" {
        // Deliberately undefined: referencing it makes any reachable panic a link error.
        fn firmware_contains_a_reachable_panic() -> !;
    }
    // SAFETY: never runs; if this call survives optimisation the image does not link.
    unsafe { firmware_contains_a_reachable_panic() }
}

// Entry on a hosted target: the C runtime's `_start` calls `main`.
#[cfg(not(target_os = "none"))]
#[link(name = "c")]
unsafe extern "C" {}

#[cfg(not(target_os = "none"))]
#[unsafe(no_mangle)]
extern "C" fn main(_argc: i32, _argv: *const *const u8) -> i32 {
    run()
}

// Entry on bare metal: `_start` is the linker's default entry symbol. A real board uses
// `cortex-m-rt` instead (vector table, `memory.x`); see policy-core/README.md.
#[cfg(target_os = "none")]
#[unsafe(no_mangle)]
extern "C" fn _start() -> ! {
    let _ = run();
    loop {}
}
