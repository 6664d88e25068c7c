//! The fault sweep on a tiny budget: rows per level, every corruption detected, outputs
//! well formed, and the whole sweep reproducible from its seeds.

use policy_core::{ModelKind, Precision};
use sim_harness::faults::{self, FaultKind};
use sim_harness::link::{ControllerSpec, LinkOptions};
use sim_harness::linked::{Faults, RunConfig};
use sim_harness::seeds::harness_episode_seeds;
use sim_harness::{Object, Task};

mod common;

/// The columns of `faults.csv`, in order (scripts and the README read them by name).
const CSV_HEADER: &str = "fault,level,episodes,success_rate,sim_faults,steps,ok,firmware_safe,\
harness_safe,dropped_tx,dropped_rx,corrupted_tx,corrupted_rx,undetected_tx,undetected_rx,\
detection_rate,rx_rejected,firmware_rejected,firmware_gaps,stale_rx,nacks,timeouts,\
latency_p50_us,latency_p99_us";

#[test]
fn tiny_sweep_counts_every_fault_and_is_reproducible() {
    let blob = export::encode(
        &export::Checkpoint::random(ModelKind::Deployed, 51),
        Precision::Int8,
    )
    .unwrap();
    let cfg = RunConfig {
        scene: common::scene(Object::Cube),
        task: Task::Rotated,
        blob: &blob,
        controller: &ControllerSpec::Loopback,
        link: LinkOptions::default(),
        faults: Faults::default(),
        fault_seed: 7,
        threads: 2,
    };
    let seeds = harness_episode_seeds(7, 3);
    let levels: Vec<(FaultKind, Vec<f64>)> = FaultKind::ALL
        .iter()
        .map(|&k| {
            (
                k,
                if k == FaultKind::Latency {
                    vec![0.0, 2.0]
                } else {
                    vec![0.0, 0.2]
                },
            )
        })
        .collect();
    let rows = faults::sweep(&cfg, &seeds, &levels).unwrap();
    assert_eq!(rows.len(), 8);
    let get = |name: &str, level: f64| {
        rows.iter()
            .find(|r| r.fault == name && r.level == level)
            .unwrap()
    };
    let base = get("drop_prob", 0.0);
    assert_eq!((base.link.ok, base.link.harness_safe), (150, 0));
    let drop = get("drop_prob", 0.2);
    assert!(
        drop.link.dropped_tx > 0 && drop.link.dropped_rx > 0 && drop.firmware_gaps > 0,
        "{drop:?}"
    );
    assert_eq!(
        drop.link.harness_safe,
        drop.link.dropped_tx + drop.link.dropped_rx
    );
    let corrupt = get("corrupt_prob", 0.2);
    assert!(
        corrupt.link.corrupted_tx > 0 && corrupt.link.corrupted_rx > 0,
        "{corrupt:?}"
    );
    assert_eq!(corrupt.detection_rate, 1.0);
    assert!(corrupt.firmware_rejected >= corrupt.link.corrupted_tx);
    assert_eq!(corrupt.link.rx_rejected, corrupt.link.corrupted_rx);
    let noise = get("noise_sigma", 0.2);
    assert_eq!(noise.link.harness_safe, 0);
    // Same seeds, same sweep (latency aside).
    let again = faults::sweep(&cfg, &seeds, &levels).unwrap();
    let strip = |r: &faults::SweepRow| {
        (
            r.fault,
            r.level.to_bits(),
            r.success_rate.to_bits(),
            r.link.harness_safe,
            r.link.firmware_safe,
        )
    };
    assert_eq!(
        rows.iter().map(strip).collect::<Vec<_>>(),
        again.iter().map(strip).collect::<Vec<_>>()
    );
    let csv = faults::report::to_csv(&rows).unwrap();
    assert_eq!(csv.lines().count(), 9);
    let header = csv.lines().next().unwrap();
    assert_eq!(
        header, CSV_HEADER,
        "the columns of faults.csv are its interface"
    );
    let cols = CSV_HEADER.split(',').count();
    assert!(csv.lines().all(|l| l.split(',').count() == cols));
    // Floats as Rust prints them: the fault-free row reads `noise_sigma,0,3,...`.
    assert!(
        csv.lines().nth(1).unwrap().starts_with("noise_sigma,0,3,"),
        "{csv}"
    );
    let empty = faults::report::to_csv(&[]).unwrap();
    assert_eq!(empty, format!("{CSV_HEADER}\n"));
    let svg = faults::plot::to_svg(&rows).unwrap();
    assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
    // One panel per kind, one curve per panel, one point per row.
    assert_eq!(svg.matches("success vs ").count(), 4);
    assert_eq!(
        svg.matches("stroke=\"#1F77B4\" stroke-width=\"2\"").count(),
        4
    );
    assert_eq!(svg.matches("<circle").count(), rows.len());
}

#[test]
fn the_faults_cli_writes_its_outputs() {
    let dir = tempfile::tempdir().unwrap();
    let blob_path = dir.path().join("p.blob");
    let blob = export::encode(
        &export::Checkpoint::random(ModelKind::EndToEnd, 52),
        Precision::Int8,
    )
    .unwrap();
    std::fs::write(&blob_path, blob).unwrap();
    let out = dir.path().join("sweep");
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_sim-harness"))
        .args([
            "faults",
            "--episodes",
            "2",
            "--seed",
            "3",
            "--noise",
            "0,0.01",
            "--drop",
            "0.1",
            "--corrupt",
            "0.1",
            "--latency",
            "1",
        ])
        .arg("--blob")
        .arg(&blob_path)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        status.status.success(),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );
    for f in ["faults.csv", "faults.json", "faults.svg"] {
        assert!(out.join(f).is_file(), "{f}");
    }
    let csv = std::fs::read_to_string(out.join("faults.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 5);
}

#[test]
fn the_parity_cli_exits_non_zero_when_a_threshold_is_missed() {
    let dir = tempfile::tempdir().unwrap();
    let ck = export::Checkpoint::random(ModelKind::Deployed, 53);
    let (c, r) = (dir.path().join("i8.blob"), dir.path().join("f32.blob"));
    std::fs::write(&c, export::encode(&ck, Precision::Int8).unwrap()).unwrap();
    std::fs::write(&r, export::encode(&ck, Precision::F32).unwrap()).unwrap();
    let run = |extra: &[&str]| {
        let out = dir.path().join("parity.json");
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_sim-harness"))
            .args([
                "parity",
                "--episodes",
                "2",
                "--seed",
                "1",
                "--controller",
                "loopback",
            ])
            .arg("--blob")
            .arg(&c)
            .arg("--reference")
            .arg(&r)
            .arg("--out")
            .arg(&out)
            .args(extra)
            .output()
            .unwrap();
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
        (o.status.code(), json)
    };
    let (code, json) = run(&["--min-agreement", "0", "--max-delta-pp", "100"]);
    assert_eq!(code, Some(0));
    assert_eq!(json["episodes"], 2);
    let (code, json) = run(&["--min-agreement", "1.5"]);
    assert_eq!(code, Some(2));
    assert_eq!(json["passed"], false);
}
