//! The link image: the firmware controller behind UART0. Every byte received is fed to
//! [`firmware::Firmware`]; every reply frame goes back out on the same UART. The harness
//! runs it under QEMU with `--controller qemu:mps2-an386` (or `qemu:mps2-an500`). One
//! `0x00` is sent once the UART and the policy are ready.
//!
//! With the crate's `estimator` feature the policy runs behind policy-core's state
//! estimator configured for the `realistic` profile's sensor on the rotated-cube task
//! (`Firmware::with_estimator(policy, REALISTIC_CUBE)`); the frames are the same.
#![no_std]
#![no_main]

use cortex_m_rt::entry;
use firmware::Firmware;
use policy_core::Policy;
use subsume_board::uart::{self, Uart};
use subsume_board::{BLOB, Fatal};

#[entry]
fn main() -> ! {
    // SAFETY: UART0 is the MPS2 images' CMSDK UART and this is its only user.
    let mut uart = unsafe { Uart::new(uart::UART0, uart::BAUDDIV_115200) };
    let Ok(policy) = Policy::from_blob(BLOB) else {
        Fatal::BadBlob.stop()
    };
    #[cfg(not(feature = "estimator"))]
    let mut fw = Firmware::new(policy);
    #[cfg(feature = "estimator")]
    let mut fw = Firmware::with_estimator(policy, policy_core::estimator::REALISTIC_CUBE);
    // Ready: a lone terminator is a no-op on the link (PROTOCOL.md), and tells the harness
    // the receiver is on (QEMU drops bytes that arrive before the UART is enabled).
    uart.write_all(&[0]);
    loop {
        match uart.try_read() {
            Some(byte) => fw.feed(&[byte], &mut |reply| uart.write_all(reply)),
            None => uart.wait_for_byte(),
        }
    }
}
