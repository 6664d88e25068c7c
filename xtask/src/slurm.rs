//! `cargo xtask setup --slurm`: a real single-node Slurm on this machine, for the test of
//! `trainer sweep --backend slurm`. Installs Debian's `slurm-wlm` and `munge` (as root),
//! writes a one-node `slurm.conf` (no cgroups, no accounting database: the sweep falls
//! back to `squeue`), and starts `munged`, `slurmctld` and `slurmd` without systemd.
//! [`stop`] ends them.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

/// Debian packages of the scheduler and its authentication.
const PACKAGES: [&str; 2] = ["slurm-wlm", "munge"];

const CONF: &str = "/etc/slurm/slurm.conf";
const SPOOL: &str = "/var/spool/slurm";

fn first_line(program: &str, args: &[&str]) -> Option<String> {
    let out = Command::new(program).args(args).output().ok()?;
    out.status.success().then(|| {
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .next()
            .unwrap_or("")
            .to_owned()
    })
}

fn run(program: &str, args: &[&str]) -> Result<(), String> {
    crate::run_checked(
        Command::new(program).args(args),
        program,
        &format!("{program} {}", args.join(" ")),
    )
}

/// The single node's configuration: this host, its cores and memory, one partition.
fn conf(host: &str, cpus: usize, memory_mb: u64) -> String {
    format!(
        "# Written by `cargo xtask setup --slurm`: one node, for subsume's tests.\n\
         ClusterName=subsume\n\
         SlurmctldHost={host}\n\
         SlurmUser=root\n\
         SlurmdUser=root\n\
         AuthType=auth/munge\n\
         ProctrackType=proctrack/linuxproc\n\
         TaskPlugin=task/none\n\
         SchedulerType=sched/backfill\n\
         SelectType=select/cons_tres\n\
         SelectTypeParameters=CR_Core_Memory\n\
         ReturnToService=2\n\
         MpiDefault=none\n\
         JobAcctGatherType=jobacct_gather/none\n\
         AccountingStorageType=accounting_storage/none\n\
         SlurmctldPidFile=/run/slurmctld.pid\n\
         SlurmdPidFile=/run/slurmd.pid\n\
         StateSaveLocation={SPOOL}/ctld\n\
         SlurmdSpoolDir={SPOOL}/d\n\
         SlurmctldLogFile={SPOOL}/slurmctld.log\n\
         SlurmdLogFile={SPOOL}/slurmd.log\n\
         NodeName={host} CPUs={cpus} RealMemory={memory_mb} State=UNKNOWN\n\
         PartitionName=debug Nodes=ALL Default=YES MaxTime=INFINITE State=UP\n"
    )
}

/// Installs (if needed), configures and starts the scheduler; returns once the node
/// accepts jobs.
///
/// # Errors
/// Not root, a package that does not install, a daemon that does not start.
pub fn setup() -> Result<(), String> {
    let installed = ["sbatch", "slurmctld", "slurmd", "munged"]
        .iter()
        .all(|p| first_line("sh", &["-c", &format!("command -v {p}")]).is_some());
    let is_root = crate::is_root();
    if !installed {
        if !is_root {
            return Err(format!(
                "Slurm is not installed; run as root: apt-get update && apt-get install -y {}",
                PACKAGES.join(" ")
            ));
        }
        println!(
            "xtask: setup: installing {} (Debian packages) for the test of `trainer sweep \
             --backend slurm`",
            PACKAGES.join(" ")
        );
        run("apt-get", &["update", "-q"])?;
        let mut install = vec!["install", "-y", "--no-install-recommends"];
        install.extend(PACKAGES);
        crate::run_checked(
            Command::new("apt-get")
                .args(&install)
                .env("DEBIAN_FRONTEND", "noninteractive"),
            "apt-get",
            &format!("apt-get {}", install.join(" ")),
        )?;
    }
    if !is_root {
        return Err("starting slurmctld, slurmd and munged needs root".into());
    }
    let host = first_line("hostname", &["-s"]).ok_or("hostname -s printed nothing")?;
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    let memory_mb = first_line(
        "sh",
        &["-c", "awk '/MemTotal/ {print int($2/1024)}' /proc/meminfo"],
    )
    .and_then(|m| m.trim().parse::<u64>().ok())
    .map_or(1024, |m| m.saturating_sub(1024).max(1024));
    for dir in [
        format!("{SPOOL}/ctld"),
        format!("{SPOOL}/d"),
        "/run/munge".into(),
    ] {
        std::fs::create_dir_all(&dir).map_err(|e| format!("cannot create {dir}: {e}"))?;
    }
    std::fs::write(CONF, conf(&host, cpus, memory_mb))
        .map_err(|e| format!("cannot write {CONF}: {e}"))?;
    if !Path::new("/etc/munge/munge.key").exists() {
        run("mungekey", &["--create"])?;
    }
    stop();
    run("munged", &["--force"])?;
    run("slurmctld", &[])?;
    run("slurmd", &[])?;
    wait_for_node(Duration::from_secs(60))?;
    println!("xtask: setup: Slurm on {host} ({cpus} CPUs, {memory_mb} MB) is up");
    Ok(())
}

/// Waits until the node is idle (accepting jobs).
fn wait_for_node(limit: Duration) -> Result<(), String> {
    let start = Instant::now();
    loop {
        let state = first_line("sinfo", &["-h", "-o", "%T"]).unwrap_or_default();
        if state.trim() == "idle" {
            return Ok(());
        }
        if start.elapsed() > limit {
            return Err(format!(
                "the Slurm node is `{}` after {} s (logs in {SPOOL})",
                state.trim(),
                limit.as_secs()
            ));
        }
        std::thread::sleep(Duration::from_millis(500));
    }
}

/// Stops the daemons [`setup`] started (quietly, whether or not they run).
pub fn stop() {
    let quiet = |program: &str, args: &[&str]| {
        let _ = Command::new(program)
            .args(args)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .status();
    };
    quiet("scontrol", &["shutdown"]);
    for daemon in ["slurmd", "slurmctld", "munged"] {
        quiet("pkill", &["-x", daemon]);
    }
    std::thread::sleep(Duration::from_millis(500));
}
