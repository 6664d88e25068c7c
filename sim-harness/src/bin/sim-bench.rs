//! `sim-bench`: what the Rust layer costs over raw MuJoCo, and how many episodes per second
//! the simulator delivers.
//!
//! ```text
//! cargo run --release -p sim-harness --bin sim-bench [-- --out FILE] [--episodes N] [--seconds S]
//! ```
//!
//! 1. Overhead, on the same states. `rotated`/`cube` episodes of seeded random actions. Three
//!    environments run in lockstep (same seed, same actions), so each control step is timed
//!    three times from the same state. A twin, `raw`, receives the MuJoCo state from before
//!    the step (`mj_copyState`, full integration state) plus the controls and mocap target
//!    the step set, and runs the raw `20 × mj_step` (`FetchEnv::raw_mj_steps(20)`), also
//!    three times: the same work the control step does inside, from the same state, landing
//!    on the same observation bit for bit (checked). Only `FetchEnv::step` and
//!    `raw_mj_steps(20)` are timed, alternately (env, raw, env, raw, …), and the fastest of
//!    the three runs of each counts, which discards preemption by other processes. The ratio
//!    raw time / environment time is formed per control step; the report gives its median and
//!    quartiles, and the ratio of the total times.
//! 2. Throughput. Episodes of uniform random actions (seeded ChaCha per thread) with one
//!    environment per thread, on 1 thread and on `available_parallelism()` threads, alternated
//!    over several rounds; the report gives the median episodes per second.
//!
//! The figures are printed as a table and, with `--out FILE`, written as JSON (atomically).

use std::process::ExitCode;
use std::thread;
use std::time::{Duration, Instant};

use mujoco_rs::wrappers::mj_data::MjtState;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use sim_harness::scene::N_SUBSTEPS;
use sim_harness::{FetchEnv, Object, Observation, RewardKind, Scene, SimError, Task};

const TASK: Task = Task::Rotated;
const OBJECT: Object = Object::Cube;
const ROUNDS: usize = 4;
/// Timed runs of every control step (environment and raw alike); the fastest counts.
const REPEATS: usize = 3;

const USAGE: &str = "usage: sim-bench [--out FILE] [--episodes N] [--seconds S]
  --out FILE    also write the figures as JSON to FILE
  --episodes N  episodes for the overhead measurement (default 60)
  --seconds S   length of each throughput measurement (default 2.5)";

struct Args {
    out: Option<std::path::PathBuf>,
    episodes: usize,
    seconds: f64,
}

fn parse_args() -> Result<Args, String> {
    let mut args = Args {
        out: None,
        episodes: 60,
        seconds: 2.5,
    };
    let mut it = std::env::args().skip(1);
    while let Some(arg) = it.next() {
        let mut value = |name: &str| it.next().ok_or_else(|| format!("{name} needs a value"));
        match arg.as_str() {
            "--out" => args.out = Some(value("--out")?.into()),
            "--episodes" => {
                args.episodes = value("--episodes")?
                    .parse()
                    .ok()
                    .filter(|&n| n > 0)
                    .ok_or("--episodes takes a positive integer")?;
            }
            "--seconds" => {
                args.seconds = value("--seconds")?
                    .parse()
                    .ok()
                    .filter(|s: &f64| s.is_finite() && *s > 0.0)
                    .ok_or("--seconds takes a positive number")?;
            }
            "-h" | "--help" => return Err(String::new()),
            other => return Err(format!("unknown argument `{other}`")),
        }
    }
    Ok(args)
}

#[derive(Serialize)]
struct Report {
    task: &'static str,
    object: &'static str,
    substeps_per_control_step: usize,
    /// `/proc/loadavg` (1, 5, 15 min) when the run started, where available: figures from a
    /// machine busy with other work are lower, and the all-threads figure most of all.
    load_average: Option<[f64; 3]>,
    overhead: Overhead,
    throughput: Throughput,
}

#[derive(Serialize)]
struct Overhead {
    episodes: usize,
    control_steps: usize,
    /// Each step is timed this many times (environment and raw); the fastest run counts.
    repeats_per_step: usize,
    /// `FetchEnv::step` calls per second (from the median step time).
    env_steps_per_sec: f64,
    /// `raw_mj_steps(20)` calls per second from the same states (median step time).
    raw_steps_per_sec: f64,
    /// Raw time / environment time: median over steps of the paired ratio (goal ≥ 0.95).
    ratio_raw_over_env: f64,
    /// Quartiles of the paired per-step ratio.
    ratio_q1: f64,
    ratio_q3: f64,
    /// Total raw time / total environment time.
    ratio_of_totals: f64,
    /// Median of the paired difference env − raw per control step, microseconds.
    overhead_us_per_step: f64,
    /// The raw steps reproduced every environment step bit for bit.
    identical_trajectories: bool,
}

#[derive(Serialize)]
struct Throughput {
    threads: usize,
    rounds: usize,
    seconds_per_measurement: f64,
    /// Median episodes per second, one thread.
    episodes_per_sec_1_thread: f64,
    /// Median episodes per second, one environment per thread on all threads.
    episodes_per_sec_all_threads: f64,
    /// Control steps per second on all threads.
    steps_per_sec_all_threads: f64,
    scaling: f64,
}

fn main() -> ExitCode {
    let args = match parse_args() {
        Ok(a) => a,
        Err(e) => {
            if !e.is_empty() {
                eprintln!("sim-bench: {e}");
            }
            eprintln!("{USAGE}");
            return if e.is_empty() {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(2)
            };
        }
    };
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("sim-bench: error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn load_average() -> Option<[f64; 3]> {
    let text = std::fs::read_to_string("/proc/loadavg").ok()?;
    let mut it = text.split_whitespace().map(|v| v.parse::<f64>().ok());
    Some([it.next()??, it.next()??, it.next()??])
}

fn run(args: &Args) -> Result<(), SimError> {
    let load_average = load_average();
    let scene = Scene::load(OBJECT)?;
    eprintln!(
        "sim-bench: {} / {}, overhead over {} episodes, then throughput ({ROUNDS} rounds of {} s)",
        TASK.name(),
        OBJECT.name(),
        args.episodes,
        args.seconds
    );
    let overhead = measure_overhead(&scene, args.episodes)?;
    let throughput = measure_throughput(&scene, args.seconds)?;
    let report = Report {
        task: TASK.name(),
        object: OBJECT.name(),
        substeps_per_control_step: N_SUBSTEPS,
        load_average,
        overhead,
        throughput,
    };
    print_table(&report);
    if let Some(path) = &args.out {
        let mut json = serde_json::to_vec_pretty(&report).map_err(|e| SimError::Io {
            path: path.clone(),
            source: std::io::Error::other(e),
        })?;
        json.push(b'\n');
        atomic_file::write(path, &json)?;
        eprintln!("sim-bench: wrote {}", path.display());
    }
    if !report.overhead.identical_trajectories {
        return Err(SimError::Model(
            "raw mj_steps did not reproduce the environment's steps: the comparison is unfair"
                .into(),
        ));
    }
    Ok(())
}

fn obs_bits(o: &Observation) -> Vec<u64> {
    o.observation
        .iter()
        .chain(&o.achieved_goal)
        .map(|v| v.to_bits())
        .collect()
}

/// Times `FetchEnv::step` and `raw_mj_steps(20)` from the same states, step by step.
fn measure_overhead(scene: &Scene, episodes: usize) -> Result<Overhead, SimError> {
    let new = || FetchEnv::new(scene, TASK, RewardKind::Sparse);
    // REPEATS environments in lockstep (same seed, same actions), so every control step is
    // timed REPEATS times from the same state; `snapshot` keeps the state before the step,
    // from which `raw` restarts for each of its REPEATS timed runs.
    let mut envs = (0..REPEATS).map(|_| new()).collect::<Result<Vec<_>, _>>()?;
    let (mut snapshot, mut raw) = (new()?, new()?);
    let full = MjtState::mjSTATE_INTEGRATION as u32;
    let controls = MjtState::mjSTATE_CTRL as u32
        | MjtState::mjSTATE_MOCAP_POS as u32
        | MjtState::mjSTATE_MOCAP_QUAT as u32;
    let mut identical = true;
    // (env seconds, raw seconds) per control step, each the fastest of REPEATS runs.
    let mut pairs: Vec<(f64, f64)> = Vec::with_capacity(episodes * 50);
    // One untimed warm-up episode, then the measured ones.
    for episode in 0..=episodes {
        let seed = 1000 + episode as u64;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for env in &mut envs {
            env.reset_seeded(seed);
        }
        loop {
            let action: Vec<f64> = (0..TASK.action_len())
                .map(|_| rng.random_range(-1.0..1.0))
                .collect();
            snapshot.copy_mj_state_from(&envs[0], full)?;
            // Alternate env, raw, env, raw, ...: each raw run starts from the state before
            // the step, with the controls and mocap target the first env's step set.
            let (mut t_env, mut t_raw) = (f64::INFINITY, f64::INFINITY);
            let mut steps = Vec::with_capacity(REPEATS);
            for j in 0..REPEATS {
                let t0 = Instant::now();
                let step = envs[j].step(&action);
                t_env = t_env.min(t0.elapsed().as_secs_f64());
                steps.push(step?);
                raw.copy_mj_state_from(&snapshot, full)?;
                raw.copy_mj_state_from(&envs[0], controls)?;
                let t0 = Instant::now();
                raw.raw_mj_steps(N_SUBSTEPS);
                t_raw = t_raw.min(t0.elapsed().as_secs_f64());
                identical &= obs_bits(&raw.observe()) == obs_bits(&steps[0].observation)
                    && obs_bits(&steps[j].observation) == obs_bits(&steps[0].observation);
            }
            if episode > 0 {
                pairs.push((t_env, t_raw));
            }
            if steps[0].truncated {
                break;
            }
        }
    }
    let ratios = sorted(pairs.iter().map(|(e, r)| r / e).collect());
    let (total_env, total_raw) = pairs
        .iter()
        .fold((0.0, 0.0), |(a, b), (e, r)| (a + e, b + r));
    Ok(Overhead {
        episodes,
        control_steps: pairs.len(),
        repeats_per_step: REPEATS,
        env_steps_per_sec: 1.0 / quantile(&sorted(pairs.iter().map(|p| p.0).collect()), 0.5),
        raw_steps_per_sec: 1.0 / quantile(&sorted(pairs.iter().map(|p| p.1).collect()), 0.5),
        ratio_raw_over_env: quantile(&ratios, 0.5),
        ratio_q1: quantile(&ratios, 0.25),
        ratio_q3: quantile(&ratios, 0.75),
        ratio_of_totals: total_raw / total_env,
        overhead_us_per_step: quantile(&sorted(pairs.iter().map(|(e, r)| e - r).collect()), 0.5)
            * 1e6,
        identical_trajectories: identical,
    })
}

/// Episodes per second with `threads` threads, each with its own environment, for `seconds`.
fn episodes_per_sec(
    scene: &Scene,
    threads: usize,
    seconds: f64,
    round: usize,
) -> Result<(f64, f64), SimError> {
    let window = Duration::from_secs_f64(seconds);
    let start = Instant::now();
    let counts: Vec<Result<(u64, u64), SimError>> = thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|i| {
                s.spawn(move || -> Result<(u64, u64), SimError> {
                    let mut env = FetchEnv::new(scene, TASK, RewardKind::Sparse)?;
                    let seed = (round * 1000 + i) as u64;
                    let mut rng = ChaCha8Rng::seed_from_u64(seed);
                    env.reset_seeded(seed);
                    let (mut episodes, mut steps) = (0u64, 0u64);
                    while start.elapsed() < window {
                        env.reset();
                        loop {
                            let action: Vec<f64> = (0..TASK.action_len())
                                .map(|_| rng.random_range(-1.0..1.0))
                                .collect();
                            steps += 1;
                            if env.step(&action)?.truncated {
                                break;
                            }
                        }
                        episodes += 1;
                    }
                    Ok((episodes, steps))
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("bench thread panicked"))
            .collect()
    });
    let elapsed = start.elapsed().as_secs_f64();
    let (mut episodes, mut steps) = (0, 0);
    for c in counts {
        let (e, s) = c?;
        episodes += e;
        steps += s;
    }
    Ok((episodes as f64 / elapsed, steps as f64 / elapsed))
}

fn measure_throughput(scene: &Scene, seconds: f64) -> Result<Throughput, SimError> {
    let threads = thread::available_parallelism().map_or(1, |n| n.get());
    let (mut one, mut all, mut all_steps) = (Vec::new(), Vec::new(), Vec::new());
    for round in 0..ROUNDS {
        // Alternate which configuration goes first, so drift in machine load hits both.
        let order = if round % 2 == 0 {
            [1, threads]
        } else {
            [threads, 1]
        };
        for t in order {
            let (eps, steps) = episodes_per_sec(scene, t, seconds, round)?;
            if t == 1 {
                one.push(eps);
            }
            if t == threads {
                all.push(eps);
                all_steps.push(steps);
            }
        }
    }
    let (one, all) = (median(one), median(all));
    Ok(Throughput {
        threads,
        rounds: ROUNDS,
        seconds_per_measurement: seconds,
        episodes_per_sec_1_thread: one,
        episodes_per_sec_all_threads: all,
        steps_per_sec_all_threads: median(all_steps),
        scaling: all / one,
    })
}

fn sorted(mut v: Vec<f64>) -> Vec<f64> {
    v.sort_by(f64::total_cmp);
    v
}

/// The `q` quantile of sorted `v`, linearly interpolated.
fn quantile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let pos = q * (v.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
}

fn median(v: Vec<f64>) -> f64 {
    quantile(&sorted(v), 0.5)
}

fn print_table(r: &Report) {
    let o = &r.overhead;
    let t = &r.throughput;
    println!(
        "sim-bench  task {}  object {}  ({} substeps of mj_step per control step)",
        r.task, r.object, r.substeps_per_control_step
    );
    if let Some([a, b, c]) = r.load_average {
        println!(
            "load average at start: {a:.2} {b:.2} {c:.2} (other work on the machine lowers the figures)"
        );
    }
    println!();
    println!(
        "overhead, same states ({} episodes, {} control steps, fastest of {} runs each)",
        o.episodes, o.control_steps, o.repeats_per_step
    );
    println!(
        "  {:<44} {:>12.1}",
        "FetchEnv::step per second", o.env_steps_per_sec
    );
    println!(
        "  {:<44} {:>12.1}",
        "raw 20 x mj_step per second", o.raw_steps_per_sec
    );
    println!(
        "  {:<44} {:>12.4}   (quartiles {:.4} .. {:.4}; goal >= 0.95)",
        "ratio raw time / env time (median)", o.ratio_raw_over_env, o.ratio_q1, o.ratio_q3
    );
    println!(
        "  {:<44} {:>12.4}",
        "ratio of total times", o.ratio_of_totals
    );
    println!(
        "  {:<44} {:>12.2}",
        "env overhead per step, us (median)", o.overhead_us_per_step
    );
    println!(
        "  {:<44} {:>12}",
        "raw steps reproduce env steps bit for bit", o.identical_trajectories
    );
    println!();
    println!(
        "throughput, random actions ({} rounds of {} s, medians)",
        t.rounds, t.seconds_per_measurement
    );
    println!(
        "  {:<44} {:>12.1}",
        "episodes per second, 1 thread", t.episodes_per_sec_1_thread
    );
    println!(
        "  {:<44} {:>12.1}",
        format!("episodes per second, {} threads", t.threads),
        t.episodes_per_sec_all_threads
    );
    println!(
        "  {:<44} {:>12.0}",
        format!("control steps per second, {} threads", t.threads),
        t.steps_per_sec_all_threads
    );
    println!(
        "  {:<44} {:>12.2}",
        "scaling (all threads / 1 thread)", t.scaling
    );
}
