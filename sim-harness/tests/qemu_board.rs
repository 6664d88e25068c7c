//! The board image on an emulated Cortex-M4 (`qemu:mps2-an386`): handshake, closed-loop
//! parity, and ARM int8 actions bit-identical to the host int8 path on the same
//! observations. Needs QEMU and the image (`cargo xtask embedded` builds it), so it is
//! `#[ignore]`d in plain `cargo test`; `cargo xtask test` builds the image and runs it
//! with `--ignored`.

use std::path::PathBuf;

use policy_core::{Policy, PolicyState};
use sim_harness::link::{ControllerSpec, LinkError, LinkOptions};
use sim_harness::linked::{self, Faults, RunConfig};
use sim_harness::parity::{self, ParityConfig, Thresholds};
use sim_harness::seeds::harness_episode_seeds;
use sim_harness::{Object, Task};

use sim_harness::rollout::Conditions;

mod common;

const BOARD: &str = "mps2-an386";

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn blob(name: &str) -> Vec<u8> {
    let path = root().join("policy-core/tests/data").join(name);
    std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn qemu_on(board: &str) -> ControllerSpec {
    let image = root().join(format!("target/embedded/{board}.elf"));
    format!("qemu:{board}:{}", image.display()).parse().unwrap()
}

fn qemu() -> ControllerSpec {
    qemu_on(BOARD)
}

#[test]
#[ignore = "needs qemu-system-arm and the board image (cargo xtask embedded)"]
fn handshake_reports_the_blob_in_flash_and_refuses_another() {
    let int8 = blob("deployed-int8.blob");
    let opts = LinkOptions::default();
    // One source, two cores: the Cortex-M4F and the Cortex-M7 image.
    for board in ["mps2-an386", "mps2-an500"] {
        let mut link = qemu_on(board).connect(&int8, &opts).expect("handshake");
        link.begin_episode(0).expect("reset");
        let counters = link.firmware_counters().expect("stats");
        assert_eq!(counters.resets, 1, "{board}");
        let log = link.close();
        assert!(!log.contains("ended by itself"), "{board}: {log}");
    }
    // The image holds the int8 blob: a harness expecting the f32 one must refuse it.
    let f32 = blob("deployed-f32.blob");
    match qemu().connect(&f32, &opts) {
        Err(LinkError::BlobMismatch { .. }) => {}
        Err(e) => panic!("expected a blob mismatch, got {e}"),
        Ok(_) => panic!("expected a blob mismatch, got a link"),
    }
}

#[test]
#[ignore = "needs qemu-system-arm and the board image (cargo xtask embedded)"]
fn closed_loop_over_the_emulated_uart_is_bit_exact_and_at_parity() {
    let (int8, f32) = (blob("deployed-int8.blob"), blob("deployed-f32.blob"));
    let scene = common::scene(Object::Cube);
    let seeds = harness_episode_seeds(7, 20);
    let controller = qemu();
    let run = linked::run_linked(
        &RunConfig {
            scene,
            task: Task::Rotated,
            blob: &int8,
            controller: &controller,
            link: LinkOptions::default(),
            conditions: &Conditions::ideal(Object::Cube),
            faults: Faults::default(),
            fault_seed: 0,
            threads: 2,
        },
        &seeds,
    )
    .expect("closed loop over qemu");
    assert_eq!(
        run.link.steps, run.link.ok,
        "every step answered: {:?}",
        run.link
    );
    // The same observations through the host's int8 path: identical bits.
    let host = Policy::from_blob(&int8).unwrap();
    let mut steps = 0;
    for ep in &run.episodes {
        let mut state = PolicyState::new();
        for (input, action) in ep.trace.inputs.iter().zip(&ep.trace.actions) {
            let want = host.step(&mut state, input).unwrap().action;
            assert_eq!(want.map(f32::to_bits), action.map(f32::to_bits));
            steps += 1;
        }
    }
    assert_eq!(steps, 20 * 50);

    let report = parity::run(
        &ParityConfig {
            scene,
            task: Task::Rotated,
            candidate: &int8,
            reference: &f32,
            controller: &controller,
            link: LinkOptions::default(),
            conditions: &Conditions::ideal(Object::Cube),
            threads: 2,
            // 20 episodes: success may differ by one episode either way (the 1,000-episode
            // run of `cargo xtask demo` holds the 1 pp goal).
            thresholds: Thresholds {
                max_delta_pp: 5.0,
                min_agreement: 0.995,
            },
        },
        7,
        &seeds,
    )
    .expect("parity over qemu");
    assert!(report.passed, "{:?}", report.failures);
    assert!(report.latency.is_some_and(|l| l.p99_us.is_some()));
}

#[test]
#[ignore = "needs qemu-system-arm and the board image (cargo xtask embedded)"]
fn an_emulator_that_stops_is_a_reported_fault_with_its_reason() {
    // The measurement image never answers on the UART: it measures, then stops QEMU
    // through semihosting. The link must fail with that reason, not hang.
    let image = root().join(format!("target/embedded/{BOARD}-bench.elf"));
    let spec: ControllerSpec = format!("qemu:{BOARD}:{}", image.display()).parse().unwrap();
    let t0 = std::time::Instant::now();
    match spec.connect(&blob("deployed-int8.blob"), &LinkOptions::default()) {
        Err(LinkError::Down { log }) => {
            assert!(log.contains("ended by itself with code 0"), "{log}")
        }
        Err(e) => panic!("expected the link to go down, got {e}"),
        Ok(_) => panic!("expected the link to go down, got a link"),
    }
    assert!(t0.elapsed() < std::time::Duration::from_secs(30));
    let missing: ControllerSpec = format!("qemu:{BOARD}:/nonexistent.elf").parse().unwrap();
    assert!(matches!(
        missing.connect(&blob("deployed-int8.blob"), &LinkOptions::default()),
        Err(LinkError::Open { .. })
    ));
}
