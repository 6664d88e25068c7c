//! The fault sweep on a tiny budget: rows per level, every corruption detected, outputs
//! well formed, and the whole sweep reproducible from its seeds.

use policy_core::{ModelKind, Precision};
use sim_harness::faults::{self, FaultKind};
use sim_harness::link::{ControllerSpec, LinkOptions};
use sim_harness::linked::{Faults, RunConfig};
use sim_harness::seeds::harness_episode_seeds;
use sim_harness::{Object, Task};

use sim_harness::rollout::Conditions;

mod common;

/// The columns of `faults.csv`, in order (scripts and the README read them by name).
const CSV_HEADER: &str = "fault,level,profile,perturbation,episodes,success_rate,sim_faults,steps,ok,firmware_safe,\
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
        conditions: &Conditions::ideal(Object::Cube),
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
    let noise = get("noise_scale", 0.2);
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
    // Floats as Rust prints them: the fault-free row reads `noise_scale,0,ideal,none,3,...`.
    assert!(
        csv.lines()
            .nth(1)
            .unwrap()
            .starts_with("noise_scale,0,ideal,none,3,"),
        "{csv}"
    );
    // Each level's profile is the base with the level applied: one noise model.
    assert_eq!(noise.profile.name, "ideal+noise0.2x");
    assert_eq!(
        noise.profile.sensor,
        sim_harness::conditions::Profile::realistic()
            .sensor
            .scaled(0.2)
    );
    let delay = get("delay_steps", 2.0);
    assert_eq!(
        (delay.profile.name.as_str(), delay.profile.delay_steps),
        ("ideal+delay2", 2)
    );
    assert!(delay.profile.sensor.is_exact());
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
            "0,1",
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

/// `--profile realistic --perturb knock`: every row of faults.json and the parity report
/// record the conditions they ran under.
#[test]
fn faults_and_parity_record_their_profile() {
    let dir = tempfile::tempdir().unwrap();
    let ck = export::Checkpoint::random(ModelKind::Deployed, 54);
    let (c, r) = (dir.path().join("i8.blob"), dir.path().join("f32.blob"));
    std::fs::write(&c, export::encode(&ck, Precision::Int8).unwrap()).unwrap();
    std::fs::write(&r, export::encode(&ck, Precision::F32).unwrap()).unwrap();
    let harness = |args: &[&str]| {
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_sim-harness"))
            .args(args)
            .args([
                "--profile",
                "realistic",
                "--perturb",
                "knock",
                "--threads",
                "1",
            ])
            .args(["--episodes", "1", "--seed", "2"])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    let out = dir.path().join("sweep");
    let (blob, out_s) = (c.to_str().unwrap(), out.to_str().unwrap());
    harness(&[
        "faults",
        "--blob",
        blob,
        "--out",
        out_s,
        "--noise",
        "1,2",
        "--drop",
        "0.1",
        "--corrupt",
        "0",
        "--latency",
        "0",
    ]);
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("faults.json")).unwrap()).unwrap();
    let names: Vec<(&str, &str, u64)> = json
        .as_array()
        .unwrap()
        .iter()
        .map(|row| {
            (
                row["profile"]["name"].as_str().unwrap(),
                row["perturbation"].as_str().unwrap(),
                row["profile"]["delay_steps"].as_u64().unwrap(),
            )
        })
        .collect();
    assert_eq!(
        names,
        [
            ("realistic", "knock", 1),
            ("realistic+noise2x", "knock", 1),
            ("realistic", "knock", 1),
            ("realistic", "knock", 1),
            ("realistic+delay0", "knock", 0),
        ]
    );
    let csv = std::fs::read_to_string(out.join("faults.csv")).unwrap();
    assert!(
        csv.lines()
            .nth(1)
            .unwrap()
            .starts_with("noise_scale,1,realistic,knock,1,")
    );
    let parity_json = dir.path().join("parity.json");
    harness(&[
        "parity",
        "--blob",
        blob,
        "--reference",
        r.to_str().unwrap(),
        "--out",
        parity_json.to_str().unwrap(),
        "--min-agreement",
        "0",
        "--max-delta-pp",
        "100",
    ]);
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&parity_json).unwrap()).unwrap();
    assert_eq!(report["profile"]["name"], "realistic");
    assert_eq!(report["profile"]["delay_steps"], 1);
    assert_eq!(report["perturbation"], "knock");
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
