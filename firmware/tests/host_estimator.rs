//! `firmware-host --estimator NAME`: the named estimator in front of the policy (the
//! replies are `Firmware::with_estimator`'s byte for byte), and a clear refusal of a name
//! it does not know.

use std::io::Write;
use std::process::{Command, Stdio};

use firmware::Firmware;
use firmware::frame::{self, MAX_FRAME, Payload};
use policy_core::estimator::REALISTIC_CUBE;
use policy_core::{ModelKind, Policy, Precision};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const HOST: &str = env!("CARGO_BIN_EXE_firmware-host");

fn blob_file(dir: &tempfile::TempDir) -> (std::path::PathBuf, Vec<u8>) {
    let blob = export::encode(
        &export::Checkpoint::random(ModelKind::Deployed, 23),
        Precision::Int8,
    )
    .unwrap();
    let path = dir.path().join("deployed-int8.blob");
    std::fs::write(&path, &blob).unwrap();
    (path, blob)
}

/// A reset and 40 observations near a resting block (so that the estimator filters).
fn requests() -> Vec<u8> {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let mut buf = [0u8; MAX_FRAME];
    let mut bytes = frame::encode(1, &Payload::Reset, &mut buf)
        .unwrap()
        .to_vec();
    for seq in 2..42u32 {
        let o: [f32; 28] =
            std::array::from_fn(|i| 0.1 * i as f32 + rng.random_range(-0.004..0.004));
        bytes.extend_from_slice(frame::encode(seq, &Payload::Observation(o), &mut buf).unwrap());
    }
    bytes
}

fn host(args: &[&str], stdin: &[u8]) -> std::process::Output {
    let mut child = Command::new(HOST)
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child.stdin.take().unwrap().write_all(stdin).unwrap();
    child.wait_with_output().unwrap()
}

#[test]
fn firmware_host_runs_the_named_estimator() {
    let dir = tempfile::tempdir().unwrap();
    let (path, blob) = blob_file(&dir);
    let path = path.to_str().unwrap();
    let input = requests();
    let policy = Policy::from_blob(&blob).unwrap();
    let mut want = Vec::new();
    Firmware::with_estimator(policy, REALISTIC_CUBE)
        .feed(&input, &mut |r| want.extend_from_slice(r));
    let mut direct = Vec::new();
    Firmware::new(policy).feed(&input, &mut |r| direct.extend_from_slice(r));
    assert_ne!(want, direct, "the estimator changes the replies");

    for args in [
        vec!["--estimator", "realistic-cube", path],
        vec![path, "--estimator", "realistic-cube"],
    ] {
        let out = host(&args, &input);
        assert!(out.status.success(), "{args:?}: {out:?}");
        assert_eq!(out.stdout, want, "{args:?}");
        assert!(String::from_utf8_lossy(&out.stderr).contains("behind the estimator"));
    }
    let out = host(&[path], &input);
    assert!(out.status.success());
    assert_eq!(out.stdout, direct);
}

#[test]
fn firmware_host_refuses_an_unknown_estimator() {
    let dir = tempfile::tempdir().unwrap();
    let (path, _) = blob_file(&dir);
    let path = path.to_str().unwrap();
    for (args, says) in [
        (
            vec!["--estimator", "harsh-bar", path],
            "unknown estimator `harsh-bar` (known: realistic-cube)",
        ),
        (vec!["--estimator", path], "usage"),
        (vec!["--estimator"], "usage"),
        (vec!["--frobnicate", "x", path], "usage"),
    ] {
        let out = host(&args, &[]);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(says), "{args:?}: {stderr}");
        assert!(out.stdout.is_empty());
    }
}
