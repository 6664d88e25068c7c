//! `firmware-host [--estimator NAME] BLOB`: the firmware core behind stdin/stdout, as the
//! harness's `--controller exec:` runs it.
//!
//! `--estimator realistic-cube` puts policy-core's state estimator in front of the policy
//! (`policy_core::estimator::REALISTIC_CUBE`: the `realistic` profile's sensor on the
//! rotated-cube task); without it the policy sees the observations as received.
//!
//! Reads link frames on stdin, writes reply frames on stdout (flushed after every read
//! burst, so each reply leaves as soon as it exists), and prints its counters on stderr
//! when stdin closes. Exit status: 0 after a clean end of input, 2 for a bad blob or usage,
//! 1 for an I/O error.

use std::io::{Read, Write};
use std::process::ExitCode;

use firmware::Firmware;
use firmware::frame::{Counters, Identity};
use policy_core::Policy;
use policy_core::estimator::{Estimator, EstimatorConfig, REALISTIC_CUBE};

/// The estimator configurations `--estimator` accepts, by name.
const ESTIMATORS: [(&str, EstimatorConfig); 1] = [("realistic-cube", REALISTIC_CUBE)];

const USAGE: &str = "usage: firmware-host [--estimator NAME] BLOB   (frames on stdin, replies on \
                     stdout; see sim-harness/PROTOCOL.md)";

/// `(estimator, blob path)` from the arguments, or the message to print.
fn parse(args: &[String]) -> Result<(Option<EstimatorConfig>, &str), String> {
    match args {
        [path] if !path.starts_with("--") => Ok((None, path)),
        [flag, name, path] | [path, flag, name] if flag == "--estimator" => {
            let known = || {
                ESTIMATORS
                    .iter()
                    .map(|(n, _)| *n)
                    .collect::<Vec<_>>()
                    .join(", ")
            };
            ESTIMATORS
                .iter()
                .find(|(n, _)| n == name)
                .map(|(_, c)| (Some(*c), path.as_str()))
                .ok_or_else(|| {
                    format!(
                        "firmware-host: unknown estimator `{name}` (known: {})",
                        known()
                    )
                })
        }
        _ => Err(USAGE.to_string()),
    }
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (estimator, path) = match parse(&args) {
        Ok(parsed) => parsed,
        Err(message) => {
            eprintln!("{message}");
            return ExitCode::from(2);
        }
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
    let mut fw = match estimator {
        None => Host::Direct(Firmware::new(policy)),
        Some(config) => Host::Estimated(Firmware::with_estimator(policy, config)),
    };
    let id = fw.identity();
    eprintln!(
        "firmware-host: protocol v{} kind {} precision {} blob crc {:#010x}{}",
        id.protocol,
        id.kind,
        id.precision,
        id.blob_crc,
        if estimator.is_some() {
            " behind the estimator"
        } else {
            ""
        }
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

/// The firmware, with or without the estimator.
#[allow(
    clippy::large_enum_variant,
    reason = "one value for the whole run; the variants differ by the estimator's state"
)]
enum Host<'a> {
    Direct(Firmware<'a>),
    Estimated(Firmware<'a, Estimator>),
}

impl Host<'_> {
    fn feed(&mut self, bytes: &[u8], emit: &mut dyn FnMut(&[u8])) {
        match self {
            Host::Direct(fw) => fw.feed(bytes, emit),
            Host::Estimated(fw) => fw.feed(bytes, emit),
        }
    }

    fn identity(&self) -> Identity {
        match self {
            Host::Direct(fw) => fw.identity(),
            Host::Estimated(fw) => fw.identity(),
        }
    }

    fn counters(&self) -> Counters {
        match self {
            Host::Direct(fw) => fw.counters(),
            Host::Estimated(fw) => fw.counters(),
        }
    }
}

/// Moves bytes until end of input. A write error (the harness went away) ends the loop.
fn serve(fw: &mut Host<'_>) -> std::io::Result<()> {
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
