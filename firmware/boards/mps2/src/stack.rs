//! Peak stack use by painting: fill the unused stack (between the end of static RAM and the
//! current stack pointer) with a pattern, run the code, find the deepest word changed.
//! Depths are measured from the top of the stack, so they include every caller's frame:
//! they are what the RAM budget has to hold.

use core::ptr::{addr_of, read_volatile, write_volatile};

const PAINT: u32 = 0xC0DE_CAFE;
/// Left untouched below the stack pointer while painting (the painter's own frame).
const GUARD: usize = 64;

unsafe extern "C" {
    // cortex-m-rt's link.x: the first address after static RAM, and the stack's top.
    static __sheap: u32;
    static _stack_start: u32;
}

fn bounds() -> (usize, usize) {
    // Only the addresses of these linker symbols are taken (safe), never their contents.
    (addr_of!(__sheap) as usize, addr_of!(_stack_start) as usize)
}

fn sp() -> usize {
    let sp: usize;
    // SAFETY: reads the stack pointer register only.
    unsafe { core::arch::asm!("mov {}, sp", out(reg) sp, options(nomem, nostack)) };
    sp
}

/// Bytes from the end of static RAM to the top of the stack: the most the stack can take.
pub fn capacity() -> usize {
    let (low, top) = bounds();
    top - low
}

/// Bytes of stack in use at the caller (from the top of the stack to its stack pointer).
#[inline(always)]
pub fn depth() -> usize {
    let (_, top) = bounds();
    top.saturating_sub(sp())
}

/// Paints the free stack.
#[inline(never)]
pub fn paint() {
    let (low, _) = bounds();
    let high = sp().saturating_sub(GUARD) & !3;
    let mut a = (low + 3) & !3;
    while a < high {
        // SAFETY: [low, sp - GUARD) is RAM between the end of .bss/.uninit and the live
        // stack: nothing owns it until the stack grows into it, and this frame sits above.
        unsafe { write_volatile(a as *mut u32, PAINT) };
        a += 4;
    }
}

/// Deepest stack use since the last [`paint`], bytes from the top of the stack.
#[inline(never)]
pub fn peak() -> usize {
    let (low, top) = bounds();
    let mut a = (low + 3) & !3;
    while a < top {
        // SAFETY: as in `paint`, plus the live stack above it, which is readable RAM.
        if unsafe { read_volatile(a as *const u32) } != PAINT {
            break;
        }
        a += 4;
    }
    top - a
}
