//! The real `firmware-host` binary: hostile stdin, exit codes, and the harness's `exec:`
//! controller driving it for a few MuJoCo episodes (bit-identical to in-process runs).

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;
use std::sync::atomic::{AtomicUsize, Ordering};

use firmware::frame::{self, MAX_FRAME, NackReason, Payload};
use policy_core::{ModelKind, Precision};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sim_harness::link::{ControllerSpec, LinkOptions};
use sim_harness::linked::{self, Faults, RunConfig};
use sim_harness::parity::{self, ParityConfig, Thresholds};
use sim_harness::rollout::Conditions;
use sim_harness::seeds::harness_episode_seeds;
use sim_harness::{Object, Scene, Task};

const HOST: &str = env!("CARGO_BIN_EXE_firmware-host");

fn scene() -> &'static Scene {
    static S: OnceLock<Scene> = OnceLock::new();
    S.get_or_init(|| Scene::load(Object::Cube).expect("run `cargo xtask setup` first"))
}

/// A random-weight blob written to a temp dir that lives for the test binary.
///
/// Each call writes its own file: tests run in parallel, and rewriting a shared path
/// would truncate it under a `firmware-host` that another test has just started.
fn blob_file(kind: ModelKind, precision: Precision) -> (PathBuf, Vec<u8>) {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    static CALLS: AtomicUsize = AtomicUsize::new(0);
    let dir = DIR.get_or_init(|| tempfile::tempdir().unwrap());
    let blob = export::encode(&export::Checkpoint::random(kind, 21), precision).unwrap();
    let call = CALLS.fetch_add(1, Ordering::Relaxed);
    let path = dir
        .path()
        .join(format!("{}-{}-{call}.blob", kind.name(), precision.name()));
    std::fs::write(&path, &blob).unwrap();
    (path, blob)
}

fn exec(path: &Path) -> ControllerSpec {
    ControllerSpec::Exec(format!("{HOST} {}", path.display()))
}

#[test]
fn hostile_stdin_never_crashes_firmware_host() {
    let (path, _) = blob_file(ModelKind::Deployed, Precision::Int8);
    let mut child = Command::new(HOST)
        .arg(&path)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let mut input: Vec<u8> = (0..200_000).map(|_| rng.random()).collect();
    input.extend(vec![0x41; 100_000]); // oversized
    input.push(0);
    let mut buf = [0u8; MAX_FRAME];
    input.extend(frame::encode_versioned(7, 1, &Payload::Hello, &mut buf).unwrap()); // wrong version
    input.extend(frame::encode(2, &Payload::Hello, &mut buf).unwrap());
    let mut stdin = child.stdin.take().unwrap();
    let writer = std::thread::spawn(move || {
        stdin.write_all(&input).unwrap();
    });
    let mut out = Vec::new();
    let mut stdout = child.stdout.take().unwrap();
    let reader = std::thread::spawn(move || {
        stdout.read_to_end(&mut out).unwrap();
        out
    });
    writer.join().unwrap(); // dropping stdin ends the input
    let out = reader.join().unwrap();
    let status = child.wait().unwrap();
    let mut err = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    assert!(status.success(), "exit {status:?}: {err}");
    assert!(err.contains("counters"), "{err}");
    let replies: Vec<_> = out
        .split(|&b| b == 0)
        .filter(|f| !f.is_empty())
        .map(frame::decode)
        .collect();
    assert!(
        replies.iter().all(Result::is_ok),
        "replies are valid frames"
    );
    let payloads: Vec<_> = replies.into_iter().map(|r| r.unwrap()).collect();
    assert!(
        payloads
            .iter()
            .any(|f| f.seq == 1 && f.payload == Payload::Nack(NackReason::WrongVersion))
    );
    assert!(
        payloads
            .iter()
            .any(|f| f.seq == 2 && matches!(f.payload, Payload::HelloAck(_)))
    );
}

#[test]
fn firmware_host_refuses_bad_blobs_and_usage() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.blob");
    std::fs::write(&bad, b"not a blob").unwrap();
    for args in [
        vec![bad.clone()],
        vec![],
        vec![dir.path().join("missing.blob")],
    ] {
        let out = Command::new(HOST)
            .args(&args)
            .stdin(Stdio::null())
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{args:?}");
    }
}

fn run(controller: &ControllerSpec, blob: &[u8], faults: Faults, seeds: &[u64]) -> linked::Run {
    run_in(
        controller,
        blob,
        faults,
        &Conditions::ideal(Object::Cube),
        seeds,
    )
}

fn run_in(
    controller: &ControllerSpec,
    blob: &[u8],
    faults: Faults,
    conditions: &Conditions,
    seeds: &[u64],
) -> linked::Run {
    let cfg = RunConfig {
        scene: scene(),
        task: Task::Rotated,
        blob,
        controller,
        link: LinkOptions::default(),
        conditions,
        faults,
        fault_seed: 5,
        threads: 2,
    };
    linked::run_linked(&cfg, seeds).unwrap()
}

#[test]
fn exec_controller_matches_inproc_bit_for_bit() {
    let seeds = harness_episode_seeds(1, 4);
    for kind in [ModelKind::Deployed, ModelKind::EndToEnd] {
        let (path, blob) = blob_file(kind, Precision::Int8);
        let inproc = run(&ControllerSpec::Inproc, &blob, Faults::default(), &seeds);
        let linked = run(&exec(&path), &blob, Faults::default(), &seeds);
        assert_eq!(
            inproc.episodes, linked.episodes,
            "{kind:?}: episodes differ"
        );
        let l = &linked.link;
        assert_eq!(
            (l.steps, l.ok, l.harness_safe, l.timeouts),
            (200, 200, 0, 0),
            "{l:?}"
        );
        assert_eq!(l.latencies_us.len(), 200);
        let fw = linked.firmware.expect("firmware counters");
        assert_eq!((fw.steps, fw.rejected(), fw.gaps), (200, 0, 0));
        assert!(
            linked.logs.iter().all(|log| log.contains("counters")),
            "{:?}",
            linked.logs
        );
    }
}

#[test]
fn exec_controller_detects_every_corruption_and_survives_drops() {
    let (path, blob) = blob_file(ModelKind::Deployed, Precision::Int8);
    let seeds = harness_episode_seeds(2, 3);
    let faults = Faults {
        drop_prob: 0.1,
        corrupt_prob: 0.2,
    };
    // Under the realistic profile (sensor noise, one step of delay, dynamics).
    let realistic = Conditions::new(
        sim_harness::conditions::Profile::realistic(),
        sim_harness::conditions::Perturbation::None,
        Object::Cube,
    );
    let loopback = run_in(&ControllerSpec::Loopback, &blob, faults, &realistic, &seeds);
    let linked = run_in(&exec(&path), &blob, faults, &realistic, &seeds);
    let l = &linked.link;
    assert!(
        l.corrupted_tx + l.corrupted_rx > 20 && l.dropped_tx + l.dropped_rx > 10,
        "{l:?}"
    );
    assert_eq!((l.undetected_tx, l.undetected_rx), (0, 0));
    assert_eq!(l.detection_rate(), 1.0);
    let fw = linked.firmware.unwrap();
    assert!(
        u64::from(fw.rejected()) >= l.corrupted_tx,
        "{fw:?} vs {l:?}"
    );
    assert!(fw.gaps > 0);
    // The same faults over the in-process firmware give the same episodes.
    assert_eq!(loopback.episodes, linked.episodes);
}

#[test]
fn parity_over_exec_equals_parity_in_process() {
    let (i8_path, candidate) = blob_file(ModelKind::Deployed, Precision::Int8);
    let (_, reference) = blob_file(ModelKind::Deployed, Precision::F32);
    let seeds = harness_episode_seeds(3, 4);
    let report = |controller: &ControllerSpec| {
        let cfg = ParityConfig {
            scene: scene(),
            task: Task::Rotated,
            candidate: &candidate,
            reference: &reference,
            controller,
            link: LinkOptions::default(),
            conditions: &Conditions::ideal(Object::Cube),
            threads: 2,
            thresholds: Thresholds::default(),
        };
        parity::run(&cfg, 3, &seeds).unwrap()
    };
    let a = report(&ControllerSpec::Inproc);
    let b = report(&exec(&i8_path));
    assert!(b.latency.is_some_and(|l| l.p50_us.is_some()));
    assert_eq!(b.link.harness_safe, 0);
    let strip = |mut r: parity::ParityReport| {
        r.controller.clear();
        r.latency = None;
        r.link = Default::default();
        r
    };
    assert_eq!(strip(a), strip(b));
}

#[test]
fn exec_refuses_a_firmware_running_another_blob() {
    let (other, _) = blob_file(ModelKind::EndToEnd, Precision::Int8);
    let (_, blob) = blob_file(ModelKind::Deployed, Precision::Int8);
    let err = exec(&other)
        .connect(&blob, &LinkOptions::default())
        .err()
        .expect("mismatch refused");
    assert!(err.to_string().contains("blob crc"), "{err}");
}

/// `serial:` against `firmware-host` behind a pseudo-terminal (made by Python's `pty`
/// module, skipped when python3 is missing): the same episodes as in process.
#[test]
fn serial_controller_over_a_pty_matches_inproc() {
    // Prints the pty's path, serves until its stdin closes, then stops firmware-host.
    const SCRIPT: &str = "import os, pty, subprocess, sys\n\
        m, s = pty.openpty()\n\
        fw = subprocess.Popen([sys.argv[1], sys.argv[2]], stdin=m, stdout=m, stderr=subprocess.DEVNULL)\n\
        print(os.ttyname(s), flush=True)\n\
        sys.stdin.read()\n\
        fw.kill()\n\
        fw.wait()\n";
    let (path, blob) = blob_file(ModelKind::Deployed, Precision::Int8);
    let Ok(mut py) = Command::new("python3")
        .args(["-c", SCRIPT, HOST])
        .arg(&path)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
    else {
        eprintln!("python3 not found; skipping the pty test");
        return;
    };
    let mut line = String::new();
    let mut out = std::io::BufReader::new(py.stdout.take().unwrap());
    std::io::BufRead::read_line(&mut out, &mut line).unwrap();
    let tty = PathBuf::from(line.trim());
    let seeds = harness_episode_seeds(6, 2);
    let inproc = run(&ControllerSpec::Inproc, &blob, Faults::default(), &seeds);
    let serial = run(
        &ControllerSpec::Serial(tty),
        &blob,
        Faults::default(),
        &seeds,
    );
    drop(py.stdin.take()); // python stops firmware-host and exits
    let _ = py.wait();
    assert_eq!(inproc.episodes, serial.episodes);
    assert_eq!((serial.link.ok, serial.link.harness_safe), (100, 0));
}
