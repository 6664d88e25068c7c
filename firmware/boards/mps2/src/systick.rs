//! SysTick as an instruction counter. Under QEMU with `-icount shift=0` each executed
//! instruction advances virtual time by 1 ns, and SysTick (clocked from the core clock,
//! 25 MHz on MPS2) by one tick per 40 instructions; [`calibrate`] measures that ratio on
//! the running emulator instead of assuming it.

use core::ptr::{read_volatile, write_volatile};

const CSR: usize = 0xE000_E010;
const RVR: usize = 0xE000_E014;
const CVR: usize = 0xE000_E018;
const MASK: u32 = 0x00FF_FFFF;

/// Starts SysTick free-running from the core clock over its full 24-bit range, without
/// interrupts.
pub fn start() {
    // SAFETY: the SysTick registers are architecturally defined on every Cortex-M; nothing
    // else in these images uses SysTick.
    unsafe {
        write_volatile(RVR as *mut u32, MASK);
        write_volatile(CVR as *mut u32, 0);
        write_volatile(CSR as *mut u32, 0b101); // enable, core clock, no interrupt
    }
}

/// The current count (counts down).
pub fn now() -> u32 {
    // SAFETY: as in `start`; reading CVR has no side effect.
    unsafe { read_volatile(CVR as *const u32) }
}

/// Ticks from `earlier` to `later` (both from [`now`]); valid below 2^24 ticks.
pub fn since(earlier: u32, later: u32) -> u32 {
    earlier.wrapping_sub(later) & MASK
}

/// Runs a loop of exactly `2 * n` instructions (`subs`, `bne`) and returns its ticks.
#[inline(never)]
pub fn calibrate(n: u32) -> u32 {
    let t0 = now();
    // SAFETY: a register-only countdown loop; touches no memory or flags anyone reads.
    unsafe {
        core::arch::asm!(
            "2:",
            "subs {0}, #1",
            "bne 2b",
            inout(reg) n.max(1) => _,
            options(nomem, nostack),
        );
    }
    since(t0, now())
}
