//! Arm semihosting, the few calls the images need: write a string to the host's console and
//! exit with a code. Under QEMU it needs `-semihosting-config enable=on`; on a board
//! without a debugger attached the `BKPT` would fault, so the link image uses it only to
//! stop.

const SYS_WRITE0: u32 = 0x04;
const SYS_EXIT_EXTENDED: u32 = 0x20;
/// `ADP_Stopped_ApplicationExit`: a normal program exit, with the code as subcode.
const APPLICATION_EXIT: u32 = 0x2_0026;

fn call(op: u32, arg: usize) -> u32 {
    let ret: u32;
    // SAFETY: the semihosting trap (`BKPT 0xAB`) reads `r0` (operation) and `r1` (argument,
    // a pointer to memory that lives across the call), and writes `r0`.
    unsafe {
        core::arch::asm!("bkpt #0xab", inout("r0") op => ret, in("r1") arg, options(nostack));
    }
    ret
}

/// Writes `text` (which must end with a NUL byte; text without one is not written).
pub fn write0(text: &[u8]) {
    if text.last() == Some(&0) {
        call(SYS_WRITE0, text.as_ptr() as usize);
    }
}

/// Ends the program; QEMU exits with `code`.
pub fn exit(code: u32) -> ! {
    let block = [APPLICATION_EXIT, code];
    call(SYS_EXIT_EXTENDED, block.as_ptr() as usize);
    // Not under a debugger: nothing to return to.
    loop {
        core::hint::spin_loop();
    }
}

/// A line of text built without `core::fmt` (whose formatting code keeps panic paths).
pub struct Line {
    buf: [u8; 96],
    len: usize,
}

impl Line {
    /// An empty line.
    pub const fn new() -> Self {
        Line {
            buf: [0; 96],
            len: 0,
        }
    }

    /// Appends text (cut at the buffer's end).
    pub fn str(&mut self, s: &str) -> &mut Self {
        for &b in s.as_bytes() {
            if let Some(slot) = self.buf.get_mut(self.len) {
                if self.len + 2 < 96 {
                    *slot = b;
                    self.len += 1;
                }
            }
        }
        self
    }

    /// Appends `v` in decimal.
    pub fn num(&mut self, v: u64) -> &mut Self {
        let mut digits = [0u8; 20];
        let (mut v, mut n) = (v, 0);
        loop {
            if let Some(d) = digits.get_mut(n) {
                *d = b'0' + (v % 10) as u8;
            }
            n += 1;
            v /= 10;
            if v == 0 || n == digits.len() {
                break;
            }
        }
        for i in (0..n).rev() {
            let d = digits.get(i).copied().unwrap_or(b'?');
            if let Some(slot) = self.buf.get_mut(self.len) {
                if self.len + 2 < 96 {
                    *slot = d;
                    self.len += 1;
                }
            }
        }
        self
    }

    /// Writes the line (with a newline) to the host console and clears it.
    pub fn emit(&mut self) {
        let n = self.len.min(94);
        if let Some(s) = self.buf.get_mut(n..n + 2) {
            s.copy_from_slice(b"\n\0");
        }
        if let Some(text) = self.buf.get(..n + 2) {
            write0(text);
        }
        self.len = 0;
    }
}

impl Default for Line {
    fn default() -> Self {
        Self::new()
    }
}
