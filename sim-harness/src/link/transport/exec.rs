//! A child process speaking the protocol on its stdin and stdout (`exec:<command>`).

use std::io::Read;
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::thread::JoinHandle;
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
    let mut parts = command.split_whitespace();
    let program = parts.next().ok_or_else(|| LinkError::Spawn {
        command: command.to_string(),
        source: std::io::Error::other("empty command"),
    })?;
    let mut cmd = Command::new(program);
    cmd.args(parts);
    let child = Captured::spawn(&mut cmd, command)?;
    let (stdin, stdout, log) = (child.stdin, child.stdout, child.log);
    let mut process = child.process;
    let on_close = Box::new(move || {
        reap(&mut process);
        log.join().unwrap_or_default()
    });
    Ok(StreamTransport::new(Box::new(stdin), stdout, on_close))
}

/// A child process with its stdin and stdout piped to the link and its stderr collected
/// by a thread (the link's log when it closes).
pub(crate) struct Captured {
    pub process: Child,
    pub stdin: ChildStdin,
    pub stdout: ChildStdout,
    pub log: JoinHandle<String>,
}

impl Captured {
    /// Spawns `cmd` with piped stdio; `describe` names it in errors.
    ///
    /// # Errors
    /// [`LinkError::Spawn`].
    pub(crate) fn spawn(cmd: &mut Command, describe: &str) -> Result<Captured, LinkError> {
        let spawn_err = |source| LinkError::Spawn {
            command: describe.to_string(),
            source,
        };
        let mut process = cmd
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(spawn_err)?;
        let missing = || spawn_err(std::io::Error::other("stdio not captured"));
        let stdin = process.stdin.take().ok_or_else(missing)?;
        let stdout = process.stdout.take().ok_or_else(missing)?;
        let mut stderr = process.stderr.take().ok_or_else(missing)?;
        let log = std::thread::spawn(move || {
            let mut s = String::new();
            let _ = stderr.read_to_string(&mut s);
            s
        });
        Ok(Captured {
            process,
            stdin,
            stdout,
            log,
        })
    }
}

/// Waits for a child whose stdin is closed (firmware-host prints its counters and exits),
/// killing it after [`EXIT_GRACE`].
fn reap(child: &mut Child) {
    let t0 = Instant::now();
    while matches!(child.try_wait(), Ok(None)) && t0.elapsed() < EXIT_GRACE {
        std::thread::sleep(Duration::from_millis(5));
    }
    if matches!(child.try_wait(), Ok(None)) {
        let _ = child.kill();
    }
    let _ = child.wait();
}
