//! Board support shared by the images of this crate: the policy blob in flash, the CMSDK
//! UART, Arm semihosting (exit codes and measurement output under QEMU), SysTick, stack
//! painting, the int8 kernel check, and the panic and fault handlers.
//!
//! One source for every board: MPS2 AN385 (Cortex-M3), AN386 (M4F), AN500 (M7) and, for
//! the measurement image only, the micro:bit (M0). What differs is the target triple,
//! `-C target-cpu` and the memory map (`build.rs`).
#![no_std]
#![warn(missing_docs)]

pub mod kernel;
pub mod semihosting;
pub mod stack;
pub mod systick;
pub mod uart;

use cortex_m_rt::{ExceptionFrame, exception};

/// The policy blob, placed in flash by the linker (`SUBSUME_BLOB` at build time, default
/// the demo's deployed int8 blob).
pub static BLOB: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/policy.blob"));

/// Exit codes an image reports through semihosting; the harness maps them to a reason.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u32)]
pub enum Fatal {
    /// The blob in flash failed `Policy::from_blob` (invalid, or f32 in an int8-only image).
    BadBlob = 2,
    /// A HardFault (bus error, undefined instruction, lockup cause).
    HardFault = 3,
    /// Any other exception without a handler.
    UnexpectedException = 4,
    /// A panic (unreachable with `panic-never`, which makes it a link error).
    Panic = 5,
}

impl Fatal {
    /// The reason in words, as the harness prints it.
    pub const fn reason(self) -> &'static str {
        match self {
            Fatal::BadBlob => "the blob in flash is invalid or of a precision not built in",
            Fatal::HardFault => "HardFault",
            Fatal::UnexpectedException => "unexpected exception",
            Fatal::Panic => "panic",
        }
    }

    /// Stops the board: under QEMU (semihosting enabled) the emulator exits with this code.
    pub fn stop(self) -> ! {
        semihosting::exit(self as u32)
    }
}

#[exception]
unsafe fn HardFault(_frame: &ExceptionFrame) -> ! {
    Fatal::HardFault.stop()
}

#[exception]
unsafe fn DefaultHandler(_irq: i16) {
    Fatal::UnexpectedException.stop()
}

#[cfg(not(feature = "panic-never"))]
#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    Fatal::Panic.stop()
}

#[cfg(feature = "panic-never")]
#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    unsafe extern "C" {
        // Deliberately undefined: referencing it makes any reachable panic a link error.
        fn board_image_contains_a_reachable_panic() -> !;
    }
    // SAFETY: never runs; if this call survives optimisation the image does not link.
    unsafe { board_image_contains_a_reachable_panic() }
}
