//! The CMSDK APB UART of the MPS2 images (Arm's Cortex-M System Design Kit UART; UART0 at
//! `0x4000_4000`): a one-byte transmit and receive holding register, polled.

use core::ptr::{read_volatile, write_volatile};

const DATA: usize = 0x00;
const STATE: usize = 0x04;
const CTRL: usize = 0x08;
const BAUDDIV: usize = 0x10;
const STATE_TX_FULL: u32 = 1 << 0;
const STATE_RX_FULL: u32 = 1 << 1;
const CTRL_TX_EN: u32 = 1 << 0;
const CTRL_RX_EN: u32 = 1 << 1;
const CTRL_RX_INT_EN: u32 = 1 << 3;
const INTSTATUS: usize = 0x0C;
const INT_RX: u32 = 1 << 1;
/// NVIC set-enable and clear-pending registers for interrupts 0–31.
const NVIC_ISER0: usize = 0xE000_E100;
const NVIC_ICPR0: usize = 0xE000_E280;
/// UART0's receive interrupt on MPS2 AN385 / AN386 / AN500.
const UART0_RX_IRQ: u32 = 0;

/// Base address of UART0 on MPS2 AN385, AN386 and AN500.
pub const UART0: usize = 0x4000_4000;
/// MPS2 peripheral clock (25 MHz) / 115 200 baud. QEMU does not time the line, but a
/// divider below 16 is invalid on the hardware.
pub const BAUDDIV_115200: u32 = 217;

/// One CMSDK UART, owned by one user.
pub struct Uart {
    base: usize,
}

impl Uart {
    /// Enables transmit and receive at `bauddiv`.
    ///
    /// # Safety
    /// `base` must be the base address of a CMSDK APB UART, and no other `Uart` may exist
    /// for it.
    pub unsafe fn new(base: usize, bauddiv: u32) -> Self {
        let uart = Uart { base };
        uart.write_reg(BAUDDIV, bauddiv);
        uart.write_reg(CTRL, CTRL_TX_EN | CTRL_RX_EN);
        // Drops a stale byte. Under QEMU this read also matters: it is what makes the
        // emulator poll its input again (a receiver enabled without a read stays deaf until
        // something else wakes QEMU's I/O loop).
        let _ = uart.read_reg(DATA);
        uart
    }

    fn read_reg(&self, offset: usize) -> u32 {
        // SAFETY: `new`'s contract: `base` is a CMSDK UART, so `base + offset` (one of the
        // register offsets above) is a readable device register.
        unsafe { read_volatile((self.base + offset) as *const u32) }
    }

    fn write_reg(&self, offset: usize, value: u32) {
        // SAFETY: as in `read_reg`; writing these registers has no effect beyond the UART.
        unsafe { write_volatile((self.base + offset) as *mut u32, value) }
    }

    /// The received byte, if one is waiting.
    pub fn try_read(&mut self) -> Option<u8> {
        if self.read_reg(STATE) & STATE_RX_FULL != 0 {
            Some(self.read_reg(DATA) as u8)
        } else {
            None
        }
    }

    /// Sleeps (`WFI`) until a byte is waiting. Interrupts stay masked (`PRIMASK`): the
    /// receive interrupt only wakes the core, no handler runs. Saves power on a board and
    /// frees the host CPU under QEMU, where a busy-polling guest takes a whole core.
    pub fn wait_for_byte(&mut self) {
        self.write_reg(CTRL, CTRL_TX_EN | CTRL_RX_EN | CTRL_RX_INT_EN);
        // SAFETY: masks interrupts and enables UART0's receive line in the NVIC; nothing in
        // this image relies on interrupt handlers.
        unsafe {
            core::arch::asm!("cpsid i", options(nomem, nostack));
            write_volatile(NVIC_ISER0 as *mut u32, 1 << UART0_RX_IRQ);
        }
        loop {
            // Clear first, then look: a byte arriving after the look leaves the interrupt
            // pending, and a pending interrupt ends the WFI at once.
            self.write_reg(INTSTATUS, INT_RX);
            // SAFETY: clears the pending bit of UART0's receive interrupt only.
            unsafe { write_volatile(NVIC_ICPR0 as *mut u32, 1 << UART0_RX_IRQ) };
            if self.read_reg(STATE) & STATE_RX_FULL != 0 {
                return;
            }
            // SAFETY: waits for an interrupt; the core resumes here.
            unsafe { core::arch::asm!("wfi", options(nomem, nostack)) };
        }
    }

    /// Sends `bytes`, waiting for the transmit register each time.
    pub fn write_all(&mut self, bytes: &[u8]) {
        for &b in bytes {
            while self.read_reg(STATE) & STATE_TX_FULL != 0 {
                core::hint::spin_loop();
            }
            self.write_reg(DATA, u32::from(b));
        }
    }
}
