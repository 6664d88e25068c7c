//! `firmware-host BLOB`: the firmware core behind stdin/stdout, as the harness's
//! `--controller exec:` runs it.
//!
//! Reads link frames on stdin, writes reply frames on stdout (flushed after every read
//! burst, so each reply leaves as soon as it exists), and prints its counters on stderr
//! when stdin closes. Exit status: 0 after a clean end of input, 2 for a bad blob or usage,
//! 1 for an I/O error.

use std::io::{Read, Write};
use std::process::ExitCode;

use firmware::Firmware;
use policy_core::Policy;

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [path] = args.as_slice() else {
        eprintln!(
            "usage: firmware-host BLOB   (frames on stdin, replies on stdout; see sim-harness/PROTOCOL.md)"
        );
        return ExitCode::from(2);
    };
    let blob = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) => {
            eprintln!("firmware-host: {path}: {e}");
            return ExitCode::from(2);
        }
    };
    let policy = match Policy::from_blob(&blob) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("firmware-host: {path}: {e}");
            return ExitCode::from(2);
        }
    };
    let mut fw = Firmware::new(policy);
    let id = fw.identity();
    eprintln!(
        "firmware-host: protocol v{} kind {} precision {} blob crc {:#010x}",
        id.protocol, id.kind, id.precision, id.blob_crc
    );
    let status = serve(&mut fw);
    let c = fw.counters();
    eprintln!("firmware-host: counters {c:?}");
    match status {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("firmware-host: i/o error: {e}");
            ExitCode::from(1)
        }
    }
}

/// Moves bytes until end of input. A write error (the harness went away) ends the loop.
fn serve(fw: &mut Firmware<'_>) -> std::io::Result<()> {
    let mut stdin = std::io::stdin().lock();
    let mut stdout = std::io::stdout().lock();
    let mut buf = [0u8; 4096];
    loop {
        let n = match stdin.read(&mut buf) {
            Ok(0) => return Ok(()),
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(e),
        };
        let mut result = Ok(());
        fw.feed(buf.get(..n).unwrap_or(&[]), &mut |reply| {
            if result.is_ok() {
                result = stdout.write_all(reply);
            }
        });
        result?;
        stdout.flush()?;
    }
}
