//! Closed-loop parity: is the exported (int8) policy the float policy, in MuJoCo?
//!
//! Both models run the same episode seeds. The reference always runs in-process through
//! policy-core's f32 path (its kernels share nothing with the int8 ones); the candidate runs
//! through any controller, so the same report checks a link or a board. Besides success
//! rates, the candidate is replayed open-loop on the reference's own observations: the
//! share of steps where its arbiter picks the same behaviour, and its action error there,
//! separate the model's error from the compounding of a closed loop.
//!
//! Both run under the same [`Conditions`] (profile and perturbation, recorded in the
//! report): the open-loop replay feeds the candidate what the reference's sensor reported,
//! and with the same episode seeds both see the same sensor draws, so the gripper
//! divergence measured on those inputs is the true trajectories' (shifted by the delay).

use policy_core::{Policy, Precision};
use serde::Serialize;

use crate::conditions::{Perturbation, Profile};
use crate::error::{BlobRole, RunError};
use crate::layout::{GRIP_POS, POLICY_ACTION_LEN};
use crate::link::{ControllerSpec, LinkOptions, LinkStats};
use crate::linked::{Faults, Run, RunConfig, Trace, in_chunks, link_threads, run_linked};
use crate::rollout::Conditions;

/// Gripper distance, metres, at which two closed-loop trajectories count as diverged.
pub const DIVERGENCE_M: f64 = 0.01;

/// Pass/fail limits (the CLI's `--max-delta-pp` and `--min-agreement`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Thresholds {
    pub max_delta_pp: f64,
    pub min_agreement: f64,
}

impl Default for Thresholds {
    fn default() -> Self {
        Thresholds {
            max_delta_pp: 1.0,
            min_agreement: 0.995,
        }
    }
}

/// Max, mean and 99th percentile of absolute errors.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct ErrStats {
    pub max: f64,
    pub mean: f64,
    pub p99: f64,
}

impl ErrStats {
    fn of(v: &mut [f32]) -> ErrStats {
        if v.is_empty() {
            return ErrStats::default();
        }
        v.sort_unstable_by(f32::total_cmp);
        let n = v.len();
        let rank = ((0.99 * n as f64).ceil() as usize).clamp(1, n);
        ErrStats {
            max: f64::from(v[n - 1]),
            mean: v.iter().map(|&x| f64::from(x)).sum::<f64>() / n as f64,
            p99: f64::from(v[rank - 1]),
        }
    }
}

/// Steps until the gripper trajectories parted by more than [`DIVERGENCE_M`].
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Divergence {
    pub threshold_m: f64,
    /// Episodes whose trajectories parted at some step.
    pub episodes_diverged: usize,
    /// First diverging step, over the episodes that diverged.
    pub first_step_min: Option<usize>,
    pub first_step_median: Option<usize>,
    pub first_step_mean: Option<f64>,
    /// Episodes whose candidate actions equal the reference's bit for bit.
    pub identical_episodes: usize,
}

/// Round-trip latency of a link, microseconds.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Latency {
    pub p50_us: Option<u32>,
    pub p99_us: Option<u32>,
}

/// `parity.json`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ParityReport {
    pub episodes: usize,
    pub seed: u64,
    pub controller: String,
    /// The condition profile both models ran under.
    pub profile: Profile,
    pub perturbation: Perturbation,
    pub reference_success: f64,
    pub candidate_success: f64,
    pub success_delta_pp: f64,
    /// Whether the models have an arbiter (else agreement is trivially 1).
    pub arbiter: bool,
    pub behaviour_agreement: f64,
    pub open_loop_steps: usize,
    pub action_abs_err: ErrStats,
    /// Per action component: dx, dy, dz, dyaw, gripper.
    pub action_abs_err_per_component: [ErrStats; POLICY_ACTION_LEN],
    pub divergence: Divergence,
    /// Episodes ended by a simulator fault, reference plus candidate.
    pub sim_faults: usize,
    /// Candidate link round trip (closed and open loop), when frames are used.
    pub latency: Option<Latency>,
    /// Candidate link counts (closed and open loop); any fault here means the link, not
    /// the model, is in question.
    pub link: LinkStats,
    pub thresholds: Thresholds,
    pub passed: bool,
    pub failures: Vec<String>,
}

/// What to compare.
pub struct ParityConfig<'a> {
    pub scene: &'a crate::Scene,
    pub task: crate::Task,
    pub candidate: &'a [u8],
    pub reference: &'a [u8],
    pub controller: &'a ControllerSpec,
    pub link: LinkOptions,
    /// What both models see and how the world behaves ([`Conditions::ideal`] for the
    /// plain simulator).
    pub conditions: &'a Conditions,
    pub threads: usize,
    pub thresholds: Thresholds,
}

/// Runs reference and candidate on `seeds` and compares them.
///
/// # Examples
///
/// The shipped int8 blob against its f32 export, over the whole firmware protocol in
/// memory (the `loopback` controller), on a few episodes.
///
/// ```
/// use sim_harness::link::{ControllerSpec, LinkOptions};
/// use sim_harness::parity::{self, ParityConfig, Thresholds};
/// use sim_harness::rollout::Conditions;
/// use sim_harness::seeds::harness_episode_seeds;
/// use sim_harness::{Object, Scene, Task};
///
/// let read = |name| std::fs::read(format!("../models/{name}")).expect("shipped model");
/// let (int8, f32) = (read("cube-default-int8.blob"), read("cube-default-f32.blob"));
/// let scene = Scene::load(Object::Cube).expect("MuJoCo and the Fetch assets");
/// let conditions = Conditions::ideal(Object::Cube);
/// let config = ParityConfig {
///     scene: &scene,
///     task: Task::Rotated,
///     candidate: &int8,
///     reference: &f32,
///     controller: &ControllerSpec::Loopback,
///     link: LinkOptions::default(),
///     conditions: &conditions,
///     threads: 1,
///     thresholds: Thresholds::default(),
/// };
/// let report = parity::run(&config, 3, &harness_episode_seeds(3, 4)).expect("a parity run");
/// assert_eq!(report.episodes, 4);
/// assert!(report.behaviour_agreement > 0.9, "{}", report.behaviour_agreement);
/// assert_eq!(report.link.ok, report.link.steps, "every step answered by the policy");
/// ```
///
/// # Errors
/// [`RunError::ParityBlob`] for a blob policy-core refuses, [`RunError::ReferenceNotF32`],
/// [`RunError::ReferenceCandidateMismatch`] for blobs of different kinds, or a run's error.
pub fn run(cfg: &ParityConfig<'_>, seed: u64, seeds: &[u64]) -> Result<ParityReport, RunError> {
    let reference = Policy::from_blob(cfg.reference).map_err(|source| RunError::ParityBlob {
        role: BlobRole::Reference,
        source,
    })?;
    let candidate = Policy::from_blob(cfg.candidate).map_err(|source| RunError::ParityBlob {
        role: BlobRole::Candidate,
        source,
    })?;
    if reference.precision() != Precision::F32 {
        return Err(RunError::ReferenceNotF32 {
            precision: reference.precision(),
        });
    }
    if reference.kind() != candidate.kind() {
        return Err(RunError::ReferenceCandidateMismatch {
            reference: reference.kind(),
            candidate: candidate.kind(),
        });
    }
    let run_cfg = |blob, controller| RunConfig {
        scene: cfg.scene,
        task: cfg.task,
        blob,
        controller,
        link: cfg.link.clone(),
        conditions: cfg.conditions,
        faults: Faults::default(),
        fault_seed: 0,
        threads: cfg.threads,
    };
    let r = run_linked(&run_cfg(cfg.reference, &ControllerSpec::Inproc), seeds)?;
    let c = run_linked(&run_cfg(cfg.candidate, cfg.controller), seeds)?;
    let open = open_loop(cfg, &r)?;
    let mut link = c.link.clone();
    link.merge(&open.link);
    Ok(compare(
        cfg,
        seed,
        &r,
        &c,
        &open.episodes,
        link,
        reference.kind() == policy_core::ModelKind::Deployed,
    ))
}

struct OpenLoop {
    episodes: Vec<Trace>,
    link: LinkStats,
}

/// The candidate fed the reference's observations (no simulator).
fn open_loop(cfg: &ParityConfig<'_>, reference: &Run) -> Result<OpenLoop, RunError> {
    let eps = &reference.episodes;
    let parts = in_chunks(eps, link_threads(cfg.controller, cfg.threads), |part| {
        let mut link = cfg.controller.connect(cfg.candidate, &cfg.link)?;
        let mut out = Vec::with_capacity(part.len());
        for ep in part {
            link.begin_episode(0)?;
            let mut t = Trace::default();
            for input in &ep.trace.inputs {
                let reply = link.step(input);
                t.inputs.push(*input);
                match reply.action {
                    Some(a) => t.actions.push(a),
                    None => {
                        t.harness_safe += 1;
                        t.actions.push([f32::NAN; POLICY_ACTION_LEN]);
                    }
                }
                t.behaviours.push(reply.behaviour);
            }
            out.push(t);
        }
        let stats = link.stats().clone();
        link.close();
        Ok((out, stats))
    })?;
    let mut open = OpenLoop {
        episodes: Vec::with_capacity(eps.len()),
        link: LinkStats::default(),
    };
    for (traces, stats) in parts {
        open.episodes.extend(traces);
        open.link.merge(&stats);
    }
    Ok(open)
}

fn grip(input: &[f32]) -> [f64; 3] {
    let g = input.get(GRIP_POS).unwrap_or(&[0.0; 3]);
    std::array::from_fn(|k| f64::from(g.get(k).copied().unwrap_or(0.0)))
}

/// The open-loop comparison: steps compared, steps with the same behaviour, and the
/// absolute action errors per component.
struct OpenLoopErrors {
    steps: usize,
    agree: usize,
    errs: [Vec<f32>; POLICY_ACTION_LEN],
}

fn open_loop_errors(r: &Run, open: &[Trace]) -> OpenLoopErrors {
    let mut o = OpenLoopErrors {
        steps: 0,
        agree: 0,
        errs: Default::default(),
    };
    for (re, ot) in r.episodes.iter().zip(open) {
        let pairs = re
            .trace
            .actions
            .iter()
            .zip(&ot.actions)
            .zip(re.trace.behaviours.iter().zip(&ot.behaviours));
        for ((ra, ca), (rb, cb)) in pairs {
            if ca.iter().any(|x| x.is_nan()) {
                continue; // a link fault, counted in `link`
            }
            o.steps += 1;
            o.agree += usize::from(rb == cb);
            for (e, (x, y)) in o.errs.iter_mut().zip(ra.iter().zip(ca)) {
                e.push((x - y).abs());
            }
        }
    }
    o
}

/// Where the closed-loop gripper trajectories of reference and candidate part.
fn divergence(r: &Run, c: &Run) -> Divergence {
    let mut firsts = Vec::new();
    let mut identical = 0;
    for (re, ce) in r.episodes.iter().zip(&c.episodes) {
        let bits = |t: &Trace| {
            t.actions
                .iter()
                .flatten()
                .map(|x| x.to_bits())
                .collect::<Vec<_>>()
        };
        identical += usize::from(bits(&re.trace) == bits(&ce.trace));
        let first = re
            .trace
            .inputs
            .iter()
            .zip(&ce.trace.inputs)
            .position(|(a, b)| {
                let (a, b) = (grip(a), grip(b));
                a.iter()
                    .zip(&b)
                    .map(|(x, y)| (x - y) * (x - y))
                    .sum::<f64>()
                    .sqrt()
                    > DIVERGENCE_M
            });
        firsts.extend(first);
    }
    firsts.sort_unstable();
    Divergence {
        threshold_m: DIVERGENCE_M,
        episodes_diverged: firsts.len(),
        first_step_min: firsts.first().copied(),
        first_step_median: firsts.get(firsts.len() / 2).copied(),
        first_step_mean: (!firsts.is_empty())
            .then(|| firsts.iter().sum::<usize>() as f64 / firsts.len() as f64),
        identical_episodes: identical,
    }
}

/// The thresholds `t` missed, in words.
fn failures(t: &Thresholds, success_delta_pp: f64, behaviour_agreement: f64) -> Vec<String> {
    let mut failures = Vec::new();
    if success_delta_pp.abs() > t.max_delta_pp {
        failures.push(format!(
            "|success delta| {:.3} pp > {} pp",
            success_delta_pp.abs(),
            t.max_delta_pp
        ));
    }
    if behaviour_agreement < t.min_agreement {
        failures.push(format!(
            "behaviour agreement {behaviour_agreement:.5} < {}",
            t.min_agreement
        ));
    }
    failures
}

fn compare(
    cfg: &ParityConfig<'_>,
    seed: u64,
    r: &Run,
    c: &Run,
    open: &[Trace],
    link: LinkStats,
    arbiter: bool,
) -> ParityReport {
    let mut o = open_loop_errors(r, open);
    let mut all: Vec<f32> = o.errs.iter().flatten().copied().collect();
    let per: [ErrStats; POLICY_ACTION_LEN] = std::array::from_fn(|k| ErrStats::of(&mut o.errs[k]));
    let reference_success = r.success_rate();
    let candidate_success = c.success_rate();
    let success_delta_pp = 100.0 * (candidate_success - reference_success);
    let behaviour_agreement = if o.steps == 0 {
        0.0
    } else {
        o.agree as f64 / o.steps as f64
    };
    let failures = failures(&cfg.thresholds, success_delta_pp, behaviour_agreement);
    let latency = cfg.controller.is_framed().then(|| Latency {
        p50_us: link.latency_us(0.5),
        p99_us: link.latency_us(0.99),
    });
    ParityReport {
        episodes: r.episodes.len(),
        seed,
        controller: cfg.controller.to_string(),
        profile: cfg.conditions.profile.clone(),
        perturbation: cfg.conditions.perturbation,
        reference_success,
        candidate_success,
        success_delta_pp,
        arbiter,
        behaviour_agreement,
        open_loop_steps: o.steps,
        action_abs_err: ErrStats::of(&mut all),
        action_abs_err_per_component: per,
        divergence: divergence(r, c),
        sim_faults: r.sim_faults() + c.sim_faults(),
        latency,
        link,
        thresholds: cfg.thresholds,
        passed: failures.is_empty(),
        failures,
    }
}
