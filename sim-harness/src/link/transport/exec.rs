//! A child process speaking the protocol on its stdin and stdout (`exec:<command>`).

use std::io::Read;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use super::StreamTransport;
use crate::link::LinkError;

/// How long a child may take to exit after its stdin closes before it is killed.
const EXIT_GRACE: Duration = Duration::from_secs(2);

/// Spawns `command` (whitespace-separated, no shell) with piped stdio; closing the
/// transport closes the child's stdin, waits for it and returns its stderr.
///
/// # Errors
/// [`LinkError::Spawn`].
pub fn spawn(command: &str) -> Result<StreamTransport, LinkError> {
    let spawn_err = |source| LinkError::Spawn {
        command: command.to_string(),
        source,
    };
    let mut parts = command.split_whitespace();
    let program = parts
        .next()
        .ok_or_else(|| spawn_err(std::io::Error::other("empty command")))?;
    let mut child = Command::new(program)
        .args(parts)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(spawn_err)?;
    let missing = || spawn_err(std::io::Error::other("stdio not captured"));
    let stdin = child.stdin.take().ok_or_else(missing)?;
    let stdout = child.stdout.take().ok_or_else(missing)?;
    let mut stderr = child.stderr.take().ok_or_else(missing)?;
    let log = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = stderr.read_to_string(&mut s);
        s
    });
    let on_close = Box::new(move || {
        reap(child);
        log.join().unwrap_or_default()
    });
    Ok(StreamTransport::new(Box::new(stdin), stdout, on_close))
}

/// Waits for a child whose stdin is closed (firmware-host prints its counters and exits),
/// killing it after [`EXIT_GRACE`].
fn reap(mut child: Child) {
    let t0 = Instant::now();
    while matches!(child.try_wait(), Ok(None)) && t0.elapsed() < EXIT_GRACE {
        std::thread::sleep(Duration::from_millis(5));
    }
    if matches!(child.try_wait(), Ok(None)) {
        let _ = child.kill();
    }
    let _ = child.wait();
}
