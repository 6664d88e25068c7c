//! `--controller qemu:<board>[:<image>]`: the firmware's board image (`firmware/boards/mps2`)
//! running on an emulated Cortex-M board, its UART as the link.
//!
//! QEMU's UART is wired to a `stdio` character device on pipes: no monitor, no multiplexer
//! (so no escape byte: frames contain `0x01`, QEMU's `Ctrl-A`), `signal=off` so no byte is
//! read as an interrupt. QEMU's own messages and the image's semihosting output arrive on
//! its stderr, which becomes the link's log. The emulator is stopped with `SIGTERM` when
//! the link closes, and is asked by the kernel to stop when the harness dies
//! (`PR_SET_PDEATHSIG`); Ctrl-C reaches it through the terminal's process group. A crashed
//! emulator, or an image that stops (a HardFault, an invalid blob: semihosting exit codes),
//! closes the stream and is reported with its reason; a hung one misses deadlines.

use std::io::Read;
use std::path::PathBuf;
use std::process::{Child, Command};
use std::sync::mpsc::{self, RecvTimeoutError};
use std::time::{Duration, Instant};

use crate::link::transport::exec::Captured;
use crate::link::{LinkError, StreamTransport, Transport as _};

mod boards {
    include!("../../firmware/boards/mps2/boards.rs");
}
/// The emulated boards, one table for the harness and `xtask`
/// (`firmware/boards/mps2/boards.rs`); `qemu:<board>` takes those with the link UART.
pub use boards::{BOARDS, Board};

/// Which board, which image.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct QemuSpec {
    pub board: Board,
    /// The link image (ELF); default `target/embedded/<board>.elf`, where
    /// `cargo xtask embedded` puts it.
    pub image: PathBuf,
}

impl QemuSpec {
    /// Parses `<board>[:<image>]`.
    pub fn parse(s: &str) -> Option<QemuSpec> {
        let (name, image) = match s.split_once(':') {
            Some((name, image)) if !image.is_empty() => (name, PathBuf::from(image)),
            Some(_) => return None,
            None => (s, PathBuf::from(format!("target/embedded/{s}.elf"))),
        };
        let board = *BOARDS.iter().find(|b| b.link && b.name == name)?;
        Some(QemuSpec { board, image })
    }
}

/// What the board image's semihosting exit codes mean (`subsume_board::Fatal`).
fn exit_reason(code: i32) -> &'static str {
    match code {
        0 => "the image exited",
        1 => "QEMU failed (or the image stopped without a code)",
        2 => "the blob in flash is invalid or of a precision not built in",
        3 => "HardFault",
        4 => "unexpected exception",
        5 => "panic",
        _ => "unknown exit code",
    }
}

/// How long the image may take to boot (`from_blob`) and send its ready byte.
const BOOT_TIMEOUT: Duration = Duration::from_secs(10);

/// Reports the first byte read (the image's ready byte) on a channel.
struct FirstByte<R> {
    inner: R,
    ready: Option<mpsc::Sender<()>>,
}

impl<R: Read> Read for FirstByte<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        if n > 0
            && let Some(tx) = self.ready.take()
        {
            let _ = tx.send(());
        }
        Ok(n)
    }
}

/// Starts QEMU on `spec`'s image with its UART as the link, and waits for the image's
/// ready byte. Closing the transport stops QEMU (SIGTERM, then SIGKILL after two seconds)
/// and returns how it ended plus its stderr.
///
/// # Errors
/// [`LinkError::Open`] if the image is missing, [`LinkError::Spawn`] if QEMU cannot
/// start, [`LinkError::Down`] if the image stops or stays silent while booting.
pub fn spawn(spec: &QemuSpec) -> Result<StreamTransport, LinkError> {
    if !spec.image.is_file() {
        return Err(LinkError::Open {
            path: spec.image.clone(),
            source: std::io::Error::new(
                std::io::ErrorKind::NotFound,
                "no board image (build it with `cargo xtask embedded`)",
            ),
        });
    }
    let mut cmd = Command::new("qemu-system-arm");
    cmd.args(["-machine", spec.board.machine, "-cpu", spec.board.cpu])
        .args(["-nodefaults", "-display", "none", "-monitor", "none"])
        .args(["-net", "none", "-chardev", "stdio,id=link,signal=off"])
        .args(["-serial", "chardev:link"])
        .args(["-semihosting-config", "enable=on,target=native", "-kernel"])
        .arg(&spec.image);
    use std::os::unix::process::CommandExt;
    // SAFETY: runs in the forked child before exec; prctl is async-signal-safe and
    // touches no memory of the parent.
    unsafe {
        cmd.pre_exec(|| {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            Ok(())
        });
    }
    let child = Captured::spawn(
        &mut cmd,
        &format!("qemu-system-arm -machine {}", spec.board.machine),
    )?;
    let (ready_tx, ready) = mpsc::channel();
    let stdout = FirstByte {
        inner: child.stdout,
        ready: Some(ready_tx),
    };
    let (mut process, log, board) = (child.process, child.log, spec.board.name);
    let on_close = Box::new(move || {
        let how = shut_down(&mut process, board);
        how + &log.join().unwrap_or_default()
    });
    let mut link = StreamTransport::new(Box::new(child.stdin), stdout, on_close);
    match ready.recv_timeout(BOOT_TIMEOUT) {
        Ok(()) => Ok(link),
        Err(RecvTimeoutError::Timeout) => Err(LinkError::Down {
            log: format!(": no ready byte within {BOOT_TIMEOUT:?}\n{}", link.close()),
        }),
        Err(RecvTimeoutError::Disconnected) => Err(LinkError::Down {
            log: format!(" before it was ready\n{}", link.close()),
        }),
    }
}

/// Stops QEMU and says how it ended: an emulator that already exited (its UART stream
/// ended: a HardFault, an invalid blob) is reported with its semihosting exit code; a
/// running one gets SIGTERM, then SIGKILL after two seconds.
fn shut_down(child: &mut Child, board: &str) -> String {
    let wait = |child: &mut Child, limit: Duration| {
        let t0 = Instant::now();
        while matches!(child.try_wait(), Ok(None)) && t0.elapsed() < limit {
            std::thread::sleep(Duration::from_millis(5));
        }
    };
    // A stream that ended means QEMU is exiting on its own: give it a moment.
    wait(child, Duration::from_millis(200));
    let ended_by_itself = matches!(child.try_wait(), Ok(Some(_)));
    if !ended_by_itself {
        if let Ok(pid) = i32::try_from(child.id()) {
            // SAFETY: plain FFI call; `pid` is our own child, not yet reaped.
            unsafe { libc::kill(pid, libc::SIGTERM) };
        }
        wait(child, Duration::from_secs(2));
        if matches!(child.try_wait(), Ok(None)) {
            let _ = child.kill();
        }
    }
    let status = child.wait();
    match (ended_by_itself, status.as_ref().ok().and_then(|s| s.code())) {
        (false, _) => String::new(),
        (true, Some(code)) => format!(
            "qemu:{board} ended by itself with code {code}: {}\n",
            exit_reason(code)
        ),
        (true, None) => format!("qemu:{board} was killed: {status:?}\n"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_name_a_known_board_and_optionally_an_image() {
        let s = QemuSpec::parse("mps2-an386").unwrap();
        assert_eq!((s.board.name, s.board.cpu), ("mps2-an386", "cortex-m4"));
        assert_eq!(s.image, PathBuf::from("target/embedded/mps2-an386.elf"));
        let s = QemuSpec::parse("mps2-an500:/tmp/a:b.elf").unwrap();
        assert_eq!(
            (s.board.cpu, s.image),
            ("cortex-m7", PathBuf::from("/tmp/a:b.elf"))
        );
        assert_eq!(QemuSpec::parse("microbit"), None); // no CMSDK UART
        assert_eq!(QemuSpec::parse("mps2-an386:"), None);
        assert!("qemu:nope".parse::<crate::link::ControllerSpec>().is_err());
    }
}
