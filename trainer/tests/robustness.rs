//! The robustness report: the on-completion schedule holds its behaviour until the
//! completion predicate fires, the expert on the observation differs from the expert on the
//! true state exactly when the sensor corrupts, and reports do not depend on the thread
//! count.

use policy_core::Policy;
use policy_core::arch::Behaviour;
use sim_harness::conditions::{Perturbation, Profile};
use sim_harness::estimator::{Estimated, for_profile};
use sim_harness::layout::{DESIRED_GOAL, GRIP_POS, GRIPPER_STATE, OBJECT_POS, OBJECT_REL_POS};
use sim_harness::rollout::{Conditions, Controller, PolicyController, Sequencing, run_episodes_in};
use sim_harness::seeds::harness_episode_seeds;
use sim_harness::{Object, Task};
use trainer::expert::{Expert, ExpertConfig, Input};
use trainer::robustness::{self, BlobUnderTest, OnCompletion, RobustnessConfig, Subject};

const BLOB: &[u8] = include_bytes!("../../policy-core/tests/data/deployed-int8.blob");
const REST: f64 = 0.425;

/// A policy input from gripper, block, finger and goal positions.
fn input(grip: [f32; 3], object: [f32; 3], finger: f32, goal: [f32; 3]) -> Input {
    let mut x = [0.0f32; 28];
    for k in 0..3 {
        x[GRIP_POS.start + k] = grip[k];
        x[OBJECT_POS.start + k] = object[k];
        x[OBJECT_REL_POS.start + k] = object[k] - grip[k];
        x[DESIRED_GOAL.start + k] = goal[k];
    }
    x[GRIPPER_STATE.start] = finger;
    x[GRIPPER_STATE.start + 1] = finger;
    x
}

/// Gripper far from the block, fingers open, block on the table away from the goal: no
/// behaviour's completion predicate holds. `t` moves the gripper around.
fn nothing_done(t: usize) -> Input {
    let d = 0.03 * (t % 7) as f32;
    input(
        [1.15 + d, 0.55 + 0.5 * d, 0.55 + 0.3 * d],
        [1.45, 0.8, REST as f32],
        0.05,
        [1.2, 0.6, 0.6],
    )
}

/// Policy inputs drawn over the workspace (gripper, block, fingers, goal, yaw).
fn random_inputs(n: usize) -> Vec<Input> {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let mut v = |lo: f32, hi: f32| rng.random_range(lo..hi);
    (0..n)
        .map(|_| {
            let grip = [v(1.1, 1.5), v(0.5, 1.0), v(0.43, 0.7)];
            let object = [v(1.1, 1.5), v(0.5, 1.0), v(0.42, 0.6)];
            let goal = [v(1.1, 1.5), v(0.5, 1.0), v(0.42, 0.7)];
            let mut x = input(grip, object, v(0.0, 0.05), goal);
            x[sim_harness::layout::OBJECT_YAW] = v(-0.7, 0.7);
            x
        })
        .collect()
}

/// The block held between closed fingers, lifted, at the goal: every predicate holds.
fn all_done() -> Input {
    let object = [1.3, 0.75, 0.48];
    input([1.3, 0.75, 0.5], object, 0.02, object)
}

/// A deployed blob whose arbiter's choice depends on its input: random weights (the test
/// data's random arbiter picks retract everywhere), with a hand-set actor that compares one
/// LSTM unit (whose sign varies with the input) against zero: approach when it is
/// positive, grasp when it is negative.
fn sensitive_arbiter() -> Vec<u8> {
    let random = export::Checkpoint::random(policy_core::ModelKind::Deployed, 7);
    let mut tensors: std::collections::BTreeMap<String, export::Tensor> = random
        .tensors()
        .map(|(n, t)| (n.to_string(), t.clone()))
        .collect();
    let hidden = policy_core::arch::LSTM_HIDDEN;
    let actor = tensors.get_mut("arbiter.actor.weight").unwrap();
    actor.data.iter_mut().for_each(|v| *v = 0.0);
    actor.data[1] = 1000.0;
    actor.data[hidden + 1] = -1000.0;
    let bias = tensors.get_mut("arbiter.actor.bias").unwrap();
    bias.data.iter_mut().for_each(|v| *v = 0.0);
    let checkpoint = export::Checkpoint::new(random.meta().clone(), tensors).unwrap();
    export::encode(&checkpoint, policy_core::Precision::F32).unwrap()
}

#[test]
fn on_completion_holds_its_behaviour_until_its_completion_predicate_fires() {
    let blob = sensitive_arbiter();
    let policy = Policy::from_blob(&blob).unwrap();
    let expert = Expert::new(Object::Cube, REST, ExpertConfig::default());
    for b in Behaviour::ALL {
        assert!(!expert.done(b, &nothing_done(3)) && expert.done(b, &all_done()));
    }
    let mut every_step = PolicyController::new(policy, Sequencing::Arbiter);
    let mut on_completion = OnCompletion::new(policy, expert);
    on_completion.reset();
    let first = on_completion.act(&nothing_done(0));
    let b0 = on_completion.active().expect("a first decision");
    assert_eq!(first, every_step.step(&nothing_done(0)).action);
    // States all over the workspace in which the running behaviour has not completed.
    let inputs: Vec<Input> = random_inputs(400)
        .into_iter()
        .filter(|x| !expert.done(b0, x))
        .collect();
    assert!(inputs.len() > 100);
    let mut switched = 0;
    for (t, x) in inputs.iter().enumerate() {
        let x = *x;
        let a = on_completion.act(&x);
        let head = policy.head_action(b0.head(), &x, None).unwrap().action;
        assert_eq!(a, head, "step {t}: the running behaviour acts");
        assert_eq!(
            (on_completion.active(), on_completion.decisions),
            (Some(b0), 1)
        );
        switched += usize::from(every_step.step(&x).behaviour != Some(b0));
    }
    assert!(
        switched > 0,
        "the every-step arbiter would have switched (else the test is void)"
    );
    // The predicate fires: a decision on each step it holds, the LSTM having stepped only
    // at decisions.
    let mut state = policy_core::PolicyState::new();
    policy.step(&mut state, &nothing_done(0)).unwrap();
    let want = policy.step(&mut state, &all_done()).unwrap();
    assert_eq!(on_completion.act(&all_done()), want.action);
    assert_eq!(on_completion.decisions, 2);
    assert_eq!(on_completion.active(), want.behaviour);
    on_completion.act(&all_done());
    assert_eq!(on_completion.decisions, 3);
    on_completion.reset();
    assert_eq!((on_completion.active(), on_completion.decisions), (None, 0));
}

fn config(episodes: usize, threads: usize) -> RobustnessConfig {
    let blob = BlobUnderTest {
        label: "test-int8".into(),
        path: "deployed-int8.blob".into(),
        bytes: BLOB.to_vec(),
    };
    RobustnessConfig {
        episodes,
        seed: 3,
        threads,
        ..RobustnessConfig::new(Task::Rotated, Object::Cube, vec![blob])
    }
}

#[test]
fn the_expert_on_the_observation_differs_from_the_true_state_only_under_noise() {
    let c = config(6, 2);
    let cell = |subject, profile: &Profile| {
        robustness::measure(&c, subject, profile, Perturbation::None).unwrap()
    };
    for profile in [Profile::ideal(), Profile::realistic()] {
        let truth = cell(Subject::ExpertTrueState, &profile);
        let observed = cell(Subject::ExpertObserved, &profile);
        assert_eq!(truth.len(), 6);
        if profile.is_ideal() {
            assert_eq!(truth, observed);
        } else {
            assert_ne!(truth, observed);
        }
    }
}

/// A deployed blob behind the estimator is the shipped policy wrapped in the estimator
/// configured for the profile's sensor, episode for episode (that the wrapped policy sees
/// the estimate, not the sensor, is tested in sim-harness's `conditions` tests).
#[test]
fn a_blob_behind_the_estimator_is_the_policy_behind_the_profiles_estimator() {
    let c = config(6, 1);
    let profile = Profile::realistic();
    let cell = |subject| robustness::measure(&c, subject, &profile, Perturbation::None).unwrap();
    let behind = cell(Subject::BlobEstimated { blob: 0 });
    let policy = Policy::from_blob(BLOB).unwrap();
    let scene = sim_harness::Scene::load(Object::Cube).unwrap();
    let estimator = for_profile(&profile, Object::Cube.yaw_period(), true);
    let direct = run_episodes_in(
        &scene,
        Task::Rotated,
        &harness_episode_seeds(c.seed, c.episodes),
        1,
        || {
            Estimated::new(
                estimator,
                PolicyController::new(policy, Sequencing::Arbiter),
            )
        },
        &Conditions::new(profile.clone(), Perturbation::None, Object::Cube),
    )
    .unwrap();
    assert_eq!(behind.len(), 6);
    assert_eq!(behind, direct);
}

/// Under `ideal` the estimator keeps the sensor's positions and yaw (to f32 rounding), and
/// the expert reads nothing else, so the expert behind it is the expert on the true state
/// episode for episode; under `realistic` it acts on neither the truth nor
/// the raw observation.
#[test]
fn the_expert_on_the_estimate_is_the_expert_under_ideal_and_its_own_under_noise() {
    let c = config(6, 1);
    let cell = |subject, profile: &Profile| {
        robustness::measure(&c, subject, profile, Perturbation::None).unwrap()
    };
    let ideal = Profile::ideal();
    assert_eq!(
        cell(Subject::ExpertEstimated, &ideal),
        cell(Subject::ExpertTrueState, &ideal)
    );
    let realistic = Profile::realistic();
    let estimated = cell(Subject::ExpertEstimated, &realistic);
    let observed = cell(Subject::ExpertObserved, &realistic);
    assert_eq!(estimated.len(), 6);
    let wins = |r: &[sim_harness::rollout::EpisodeResult]| r.iter().filter(|e| e.success).count();
    assert!(
        wins(&estimated) > wins(&observed),
        "{} vs {}",
        wins(&estimated),
        wins(&observed)
    );
}

#[test]
fn reports_do_not_depend_on_the_thread_count_and_are_written() {
    let small = |threads| RobustnessConfig {
        profiles: vec![Profile::ideal(), Profile::realistic()],
        noise_levels: vec![0.0, 1.0],
        delay_levels: vec![0, 2],
        ..config(3, threads)
    };
    let one = robustness::run(&small(1)).unwrap();
    let two = robustness::run(&small(2)).unwrap();
    assert_eq!(one, two);
    // 2 profiles × 2 perturbations × (3 experts + arbiter + on-completion + arbiter
    // behind the estimator).
    assert_eq!(one.rows.len(), 24);
    // (2 noise + 2 delay levels) × (2 experts + arbiter + arbiter behind the estimator).
    assert_eq!(one.sweeps.len(), 16);
    assert!(
        one.rows
            .iter()
            .any(|r| r.controller == "test-int8, on-completion")
    );
    let dir = tempfile::tempdir().unwrap();
    robustness::report::write(dir.path(), &one).unwrap();
    let md = std::fs::read_to_string(dir.path().join("robustness.md")).unwrap();
    // The conditions table has every controller; the two sweeps all but the true-state
    // expert.
    for (controller, tables) in [
        ("expert, true state", 1),
        ("expert, observation", 3),
        ("expert, estimated observation", 3),
        ("test-int8, arbiter every step", 3),
        ("test-int8, on-completion", 1),
        ("test-int8, arbiter every step, estimated observation", 3),
    ] {
        let lines = md.matches(&format!("| {controller} |")).count();
        assert_eq!(lines, tables, "{controller}: {md}");
    }
    let csv = std::fs::read_to_string(dir.path().join("robustness.csv")).unwrap();
    assert!(csv.starts_with("profile,perturbation,controller,episodes,successes,success_rate"));
    assert_eq!(csv.lines().count(), 1 + 24);
    for svg in ["noise.svg", "latency.svg"] {
        let text = std::fs::read_to_string(dir.path().join(svg)).unwrap();
        assert!(
            text.contains("expert, observation") && text.contains("test-int8"),
            "{svg}"
        );
    }
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("robustness.json")).unwrap())
            .unwrap();
    assert_eq!(json["profiles"][1]["name"], "realistic");
}

/// The command: blobs labelled by their stems (prefixed by their directory when two share
/// one) or `LABEL=PATH`, every file written.
#[test]
fn the_robustness_cli_labels_its_blobs_and_writes_its_files() {
    let dir = tempfile::tempdir().unwrap();
    for sub in ["nominal", "robust"] {
        std::fs::create_dir(dir.path().join(sub)).unwrap();
        std::fs::write(dir.path().join(sub).join("policy-int8.blob"), BLOB).unwrap();
    }
    let out = dir.path().join("report");
    let path = |s: &str| dir.path().join(s).join("policy-int8.blob");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_trainer"))
        .arg("robustness")
        .arg("--blob")
        .arg(path("nominal"))
        .arg("--blob")
        .arg(path("robust"))
        .arg("--blob")
        .arg(format!("mine={}", path("robust").display()))
        .args(["--episodes", "1", "--seed", "4", "--threads", "2", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let md = std::fs::read_to_string(out.join("robustness.md")).unwrap();
    for label in ["nominal/policy-int8", "robust/policy-int8", "mine"] {
        assert!(
            md.contains(&format!("| {label}, on-completion |")),
            "{label}: {md}"
        );
    }
    // Without blobs: the experts' rows only.
    let experts = dir.path().join("experts");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_trainer"))
        .arg("robustness")
        .args(["--episodes", "1", "--seed", "4", "--threads", "1", "--out"])
        .arg(&experts)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv = std::fs::read_to_string(experts.join("robustness.csv")).unwrap();
    // 3 profiles × 2 perturbations × 3 experts.
    assert_eq!(csv.lines().count(), 1 + 18, "{csv}");
    for f in [
        "robustness.csv",
        "sweeps.csv",
        "robustness.json",
        "noise.svg",
        "latency.svg",
    ] {
        assert!(out.join(f).is_file(), "{f}");
    }
}
