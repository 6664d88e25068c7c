//! A serial device or pty (`serial:<path>`), opened through the `serialport` crate.

use std::path::Path;
use std::time::Duration;

use serialport::SerialPort as _;

use super::StreamTransport;
use crate::link::LinkError;

/// Line speed set on open (8N1, no flow control). USB CDC-ACM devices and ptys ignore it.
pub const BAUD: u32 = 115_200;
/// How long the reader waits per read before checking whether the link closed.
const READ_POLL: Duration = Duration::from_millis(10);
/// How long a write may wait for room in the device's output buffer.
const WRITE_TIMEOUT: Duration = Duration::from_secs(1);

/// Opens a tty or pty read+write in raw mode (no echo, no line editing, 8-bit clean),
/// exclusively and without becoming the controlling tty. Closing releases the exclusive
/// lock, so the next link may open the same device.
///
/// # Errors
/// [`LinkError::Open`].
pub fn open(path: &Path) -> Result<StreamTransport, LinkError> {
    let open_err = |source: serialport::Error| LinkError::Open {
        path: path.to_path_buf(),
        source: source.into(),
    };
    let writer = serialport::new(path.to_string_lossy(), BAUD)
        .timeout(WRITE_TIMEOUT)
        .open_native()
        .map_err(open_err)?;
    let mut reader = writer.try_clone_native().map_err(open_err)?;
    reader.set_timeout(READ_POLL).map_err(open_err)?;
    let mut lock = writer.try_clone_native().map_err(open_err)?;
    let on_close = Box::new(move || {
        // Best effort: the device may already be gone.
        let _ = lock.set_exclusive(false);
        String::new()
    });
    Ok(StreamTransport::new(Box::new(writer), reader, on_close))
}
