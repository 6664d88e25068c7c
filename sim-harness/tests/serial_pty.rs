//! `serial:` transport over a pseudo-terminal (made by Python's `pty` module, skipped when
//! python3 is missing): the port is put in raw mode, so frame bytes cross unchanged, and a
//! closed link releases the device for the next one.

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use firmware::frame::{self, MAX_FRAME, Payload};
use sim_harness::link::transport::serial;
use sim_harness::link::{Recv, Transport};

/// Echoes every byte written to the pty back to it until its stdin closes. The slave end
/// is left as the kernel made it (cooked, echoing), so only the harness can make it raw.
const ECHO: &str = "import os, pty, select, sys\n\
    m, s = pty.openpty()\n\
    print(os.ttyname(s), flush=True)\n\
    while True:\n\
    \x20   r, _, _ = select.select([m, sys.stdin], [], [])\n\
    \x20   if sys.stdin in r:\n\
    \x20       break\n\
    \x20   os.write(m, os.read(m, 4096))\n";

fn echo_pty() -> Option<(Child, PathBuf)> {
    let mut py = Command::new("python3")
        .args(["-c", ECHO])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .ok()?;
    let mut line = String::new();
    BufReader::new(py.stdout.take()?)
        .read_line(&mut line)
        .ok()?;
    Some((py, PathBuf::from(line.trim())))
}

#[test]
fn frames_cross_a_pty_unchanged_and_closing_releases_it() {
    let Some((mut py, tty)) = echo_pty() else {
        eprintln!("python3 not found; skipping the pty test");
        return;
    };
    // seq 300 puts 0x0a in the frame: a cooked tty would turn it into 0d 0a and echo it.
    let mut buf = [0u8; MAX_FRAME];
    let sent = frame::encode(300, &Payload::GetStats, &mut buf)
        .unwrap()
        .to_vec();
    assert!(sent.contains(&0x0a));
    for round in 0..2 {
        let mut port = serial::open(&tty).unwrap_or_else(|e| panic!("open #{round}: {e}"));
        port.send(&sent).unwrap();
        let got = port.recv(Instant::now() + Duration::from_secs(2));
        assert_eq!(
            got,
            Recv::Frame(sent[..sent.len() - 1].to_vec()),
            "round {round}"
        );
        // Nothing else comes back: no echo of our own bytes by the line discipline.
        let more = port.recv(Instant::now() + Duration::from_millis(100));
        assert_eq!(more, Recv::Timeout, "round {round}");
        port.close();
    }
    drop(py.stdin.take());
    let _ = py.wait();
}

#[test]
fn a_missing_device_is_an_open_error_naming_it() {
    let err = serial::open(std::path::Path::new("/dev/subsume-no-such-tty"))
        .err()
        .unwrap();
    assert!(
        err.to_string().contains("/dev/subsume-no-such-tty"),
        "{err}"
    );
}
