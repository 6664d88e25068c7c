//! The trainer's learning machinery on small budgets, against the real simulator.

use policy_core::Policy;
use policy_core::arch::{Head, ModelKind, Part};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sim_harness::conditions::{Perturbation, Profile};
use sim_harness::{Object, Scene, Task};
use trainer::a3c::{self, A3cConfig, A3cHooks, A3cSetup};
use trainer::bc::{BcConfig, BcHooks, BcSetup, BcTrainer, PIPELINE, Strategy};
use trainer::evaluate::{Evaluation, Sequencing};
use trainer::expert::{Expert, ExpertConfig};
use trainer::model::{self, Model};
use trainer::stopping::{Judged, StoppingRule, Verdict};

fn scene_and_expert() -> (Scene, Expert) {
    let scene = Scene::load(Object::Cube).expect("provisioned scene (run `cargo xtask setup`)");
    let expert = Expert::new(
        Object::Cube,
        scene.initial().height_offset,
        ExpertConfig::default(),
    );
    (scene, expert)
}

fn small_bc() -> BcConfig {
    BcConfig {
        stage_budget: 40,
        window: 10,
        threshold: 0.9,
        warmup_episodes: 5,
        ..BcConfig::default()
    }
}

/// A behaviour-cloning trainer on the rotated task after its warm-up.
fn bc_trainer(
    scene: &Scene,
    expert: Expert,
    strategy: Strategy,
    config: BcConfig,
    seed: u64,
) -> BcTrainer {
    BcTrainer::new(BcSetup {
        scene,
        task: Task::Rotated,
        strategy,
        config,
        expert,
        seed,
        profile: Profile::ideal(),
        perturbation: Perturbation::None,
        ideal_share: 0.0,
    })
    .expect("bc")
}

fn random_model(seed: u64) -> Model {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mean: Vec<f32> = (0..28).map(|_| rng.random_range(-0.5..0.5)).collect();
    let std: Vec<f32> = (0..28).map(|_| rng.random_range(0.1..2.0)).collect();
    Model::new(&mut rng, &mean, &std).expect("model")
}

/// The choreographer for `budget` episodes on two threads, continuing the training
/// sequence of `seed` after `first_episode`.
fn choreographer(
    scene: &Scene,
    expert: &Expert,
    model: &Model,
    budget: usize,
    seed: u64,
    first_episode: usize,
) -> a3c::ChoreoResult {
    knocked_choreographer(
        scene,
        expert,
        model,
        (budget, seed, first_episode),
        (0.0, 2),
    )
}

/// [`choreographer`] with a share `knock_share` of its episodes knocked, on `threads`.
fn knocked_choreographer(
    scene: &Scene,
    expert: &Expert,
    model: &Model,
    (budget, seed, first_episode): (usize, u64, usize),
    (knock_share, threads): (f64, usize),
) -> a3c::ChoreoResult {
    let config = A3cConfig {
        budget,
        knock_share,
        ..A3cConfig::default()
    };
    let setup = A3cSetup {
        scene,
        task: Task::Rotated,
        expert,
        config: &config,
        seed,
        first_episode,
        threads,
        profile: Profile::ideal(),
        ideal_share: 0.0,
    };
    a3c::train(&setup, model, &A3cHooks::none(), None).expect("a3c")
}

fn vec_of(t: &candle_core::Tensor) -> Vec<f32> {
    t.flatten_all()
        .and_then(|t| t.to_vec1::<f32>())
        .expect("tensor values")
}

#[test]
fn candle_forward_matches_policy_core_f32_within_1e5() {
    let model = random_model(3);
    let meta = export::Meta::untrained("rotated", "cube", model::OBS_CLIP);
    let checkpoint = model
        .checkpoint(ModelKind::Deployed, meta)
        .expect("checkpoint");
    let blob = export::encode(&checkpoint, export::Precision::F32).expect("blob");
    let policy = Policy::from_blob(&blob).expect("decode");
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let mut state = policy_core::PolicyState::new();
    let (mut h, mut c) = Model::zero_state().expect("state");
    let mut worst = 0.0f32;
    for _ in 0..200 {
        let x: [f32; 28] = std::array::from_fn(|_| rng.random_range(-2.0..2.0));
        let xt = model::input_tensor(&x).expect("input");
        let f = model.features(&xt).expect("features");
        let pf = policy.features(&x).expect("policy features");
        for (a, b) in vec_of(&f).iter().zip(pf) {
            worst = worst.max((a - b).abs());
        }
        for head in [Head::Approach, Head::Grasp, Head::Retract] {
            let (mean, log_std) = model.head(head, &f).expect("head");
            let out = policy.head_action(head, &x, None).expect("policy head");
            for (a, b) in vec_of(&mean).iter().zip(out.mean) {
                worst = worst.max((a - b).abs());
            }
            for (a, b) in vec_of(&log_std).iter().zip(out.log_std) {
                worst = worst.max((a - b).abs());
            }
        }
        // Through the LSTM: the arbiter's probabilities after each step.
        let (h2, c2) = model.lstm_step(&f, &h, &c).expect("lstm");
        let (logits, _) = model.actor_critic(&h2).expect("actor");
        let probs = vec_of(&candle_nn::ops::softmax(&logits, 1).expect("softmax"));
        let out = policy.step(&mut state, &x).expect("step");
        for (a, b) in probs.iter().zip(out.probabilities) {
            worst = worst.max((a - b).abs());
        }
        h = h2;
        c = c2;
    }
    assert!(worst < 1e-5, "largest difference {worst}");
}

#[test]
fn behaviour_cloning_learns_approach_and_freezing_keeps_features_bit_identical() {
    let (scene, expert) = scene_and_expert();
    let mut bc = bc_trainer(&scene, expert, Strategy::SeparateFreeze, small_bc(), 5);
    bc.train_stage(Head::Approach, &BcHooks::none())
        .expect("approach");
    let log = &bc.log;
    let first: f32 = log.iter().take(3).map(|l| l.loss).sum::<f32>() / 3.0;
    let last: f32 = log.iter().rev().take(3).map(|l| l.loss).sum::<f32>() / 3.0;
    assert!(
        last < 0.5 * first,
        "BC loss did not fall: {first} -> {last}"
    );
    let approach = &bc.stages[0];
    assert!(
        approach.rolling_success >= 0.9,
        "approach reached only {}",
        approach.rolling_success
    );
    let before = bc.model.snapshot(Part::Features).expect("snapshot");
    let head_before = bc
        .model
        .snapshot(Part::Head(Head::Grasp))
        .expect("snapshot");
    bc.train_stage(Head::Grasp, &BcHooks::none())
        .expect("grasp");
    assert_eq!(
        before,
        bc.model.snapshot(Part::Features).expect("snapshot"),
        "frozen features changed"
    );
    assert_ne!(
        head_before,
        bc.model
            .snapshot(Part::Head(Head::Grasp))
            .expect("snapshot"),
        "grasp head did not train"
    );
}

#[test]
fn without_freezing_later_stages_update_the_features() {
    let (scene, expert) = scene_and_expert();
    let config = BcConfig {
        stage_budget: 8,
        ..small_bc()
    };
    let mut bc = bc_trainer(&scene, expert, Strategy::Separate, config, 5);
    bc.train_stage(Head::Approach, &BcHooks::none())
        .expect("approach");
    let before = bc.model.snapshot(Part::Features).expect("snapshot");
    bc.train_stage(Head::Grasp, &BcHooks::none())
        .expect("grasp");
    assert_ne!(before, bc.model.snapshot(Part::Features).expect("snapshot"));
}

#[test]
fn the_choreographer_learns_the_same_arbiter_on_one_two_and_four_threads() {
    // Rounds of `envs` episodes against the same weights, updates in episode order, one
    // generator per episode: the threads decide only how many episodes run at once.
    let (scene, expert) = scene_and_expert();
    let train = |threads| {
        let model = random_model(4);
        let result = knocked_choreographer(&scene, &expert, &model, (6, 2, 30), (0.0, threads));
        let losses: Vec<u32> = result.log.iter().map(|l| l.loss.to_bits()).collect();
        (model.snapshot(Part::Arbiter).expect("snapshot"), losses)
    };
    let one = train(1);
    assert_eq!(one, train(2), "two threads learnt another arbiter");
    assert_eq!(one, train(4), "four threads learnt another arbiter");
    assert_ne!(
        one.0,
        random_model(4).snapshot(Part::Arbiter).expect("snapshot"),
        "the arbiter did not train"
    );
}

#[test]
fn same_seed_with_one_thread_gives_identical_weights() {
    let (scene, expert) = scene_and_expert();
    let run = || {
        let config = BcConfig {
            stage_budget: 6,
            ..small_bc()
        };
        let mut bc = bc_trainer(&scene, expert, Strategy::SeparateFreeze, config, 11);
        bc.train(&BcHooks::none(), None).expect("train");
        choreographer(&scene, &expert, &bc.model, 4, 11, bc.episodes_used);
        [Part::Features, Part::Head(Head::Retract), Part::Arbiter]
            .map(|p| bc.model.snapshot(p).expect("snapshot"))
    };
    assert_eq!(run(), run());
}

#[test]
fn the_choreographer_trains_every_episode_in_order_and_only_the_arbiter_changes() {
    let (scene, expert) = scene_and_expert();
    let model = random_model(4);
    let features = model.snapshot(Part::Features).expect("snapshot");
    let head = model.snapshot(Part::Head(Head::Grasp)).expect("snapshot");
    let arbiter = model.snapshot(Part::Arbiter).expect("snapshot");
    let result = choreographer(&scene, &expert, &model, 8, 2, 30);
    // Two environments a round: each slot ran every other episode.
    assert_eq!(result.updates_per_env, vec![4, 4]);
    assert_eq!(result.episodes, 8);
    // Episodes continue the run's numbering after `first_episode`, each logged once.
    let numbers: Vec<usize> = result.log.iter().map(|l| l.episode).collect();
    assert_eq!(numbers, (31..=38).collect::<Vec<_>>());
    for l in &result.log {
        assert_eq!(l.worker, (l.episode - 31) % 2);
        assert!(l.decisions > 0, "episode {} made no decision", l.episode);
        assert!((0.0..=1.0).contains(&l.admissible_share));
        assert!((0.0..=1.0).contains(&l.greedy_share));
        assert!(
            l.loss.is_finite() && l.loss != 0.0,
            "episode {}: loss {}",
            l.episode,
            l.loss
        );
    }
    assert_eq!(features, model.snapshot(Part::Features).expect("snapshot"));
    assert_eq!(
        head,
        model.snapshot(Part::Head(Head::Grasp)).expect("snapshot")
    );
    assert_ne!(arbiter, model.snapshot(Part::Arbiter).expect("snapshot"));
}

#[test]
fn a_knocked_choreographer_trains_on_the_longer_knocked_episodes() {
    // A knocked episode lasts KNOCK_EPISODE_STEPS, so the arbiter meets the states after
    // the knock; one decision per step.
    let (scene, expert) = scene_and_expert();
    let knocked = knocked_choreographer(&scene, &expert, &random_model(4), (3, 2, 30), (1.0, 2));
    let plain = knocked_choreographer(&scene, &expert, &random_model(4), (3, 2, 30), (0.0, 2));
    for (l, p) in knocked.log.iter().zip(&plain.log) {
        assert_eq!(l.decisions, sim_harness::conditions::KNOCK_EPISODE_STEPS);
        assert_eq!(p.decisions, sim_harness::env::MAX_EPISODE_STEPS);
    }
    assert_eq!(knocked.log.len(), 3);
}

/// A heads check as the run builds it: the model's behaviours sequenced by the expert,
/// `episodes` deterministic evaluation episodes, judged by `rule`; counts its calls.
fn heads_check<'a>(
    scene: &'a Scene,
    expert: Expert,
    rule: StoppingRule,
    episodes: usize,
    calls: &'a std::sync::atomic::AtomicUsize,
) -> impl Fn(&Model) -> trainer::error::Result<Verdict> + Sync + 'a {
    move |model: &Model| {
        calls.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        let checkpoint = model.checkpoint(
            ModelKind::Behaviours,
            export::Meta::untrained("rotated", "cube", model::OBS_CLIP),
        )?;
        let blob = export::encode(&checkpoint, export::Precision::F32)?;
        let report = Evaluation {
            scene,
            task: Task::Rotated,
            sequencing: Sequencing::Expert(expert),
            seed: 3,
            episodes,
            offset: 10_000,
            threads: 1,
            profile: Profile::ideal(),
            perturbation: sim_harness::conditions::Perturbation::None,
        }
        .report(&blob)?;
        Ok(rule.judge(report.successes(), report.episodes)?)
    }
}

#[test]
fn heads_short_of_the_evidence_are_trained_on_and_not_passed_on_as_proven() {
    // Heads cloned on a handful of episodes, judged against 99 % on 300 episodes: the real
    // evaluation cannot clear it, so the pipeline stage keeps gathering DAgger data until
    // its budget is spent and records the shortfall.
    let (scene, expert) = scene_and_expert();
    let config = BcConfig {
        stage_budget: 6,
        pipeline_budget: 8,
        pipeline_window: 1,
        ..small_bc()
    };
    let mut bc = bc_trainer(&scene, expert, Strategy::SeparateFreeze, config, 3);
    let rule = bc.config.heads_rule().expect("rule");
    let calls = std::sync::atomic::AtomicUsize::new(0);
    let check = heads_check(&scene, expert, rule, 300, &calls);
    let before = bc
        .model
        .snapshot(Part::Head(Head::Grasp))
        .expect("snapshot");
    bc.train(&BcHooks::none(), Some(&check)).expect("train");
    let pipeline = bc.stages.last().expect("stages");
    assert_eq!(pipeline.head, PIPELINE);
    assert_eq!(pipeline.episodes, 8, "the budget is spent");
    assert!(!pipeline.saturated, "a refused stage is not saturated");
    let verdict = bc.heads_evidence.expect("the stage asked for evidence");
    assert!(!verdict.stops);
    assert!(verdict.evidence.lower_bound < 0.99);
    // Only windows of successes are judged: fewer checks than episodes unless all passed.
    let successes = bc
        .log
        .iter()
        .filter(|l| l.stage == PIPELINE && l.stage_success);
    assert_eq!(
        calls.load(std::sync::atomic::Ordering::SeqCst),
        successes.count()
    );
    // Every head trained in the stage (features frozen), not just retract.
    assert_ne!(
        before,
        bc.model
            .snapshot(Part::Head(Head::Grasp))
            .expect("snapshot")
    );
}

#[test]
fn the_pipeline_stage_stops_on_evidence_that_clears_its_rule() {
    // A lenient rule (50 % at 60 % confidence on 20 episodes) that decent heads clear: the
    // stage stops at its first judged window and keeps the verdict it stopped on.
    let (scene, expert) = scene_and_expert();
    let config = BcConfig {
        pipeline_budget: 60,
        pipeline_window: 3,
        heads_threshold: 0.5,
        heads_confidence: 0.6,
        ..small_bc()
    };
    let mut bc = bc_trainer(&scene, expert, Strategy::SeparateFreeze, config, 3);
    let rule = bc.config.heads_rule().expect("rule");
    let calls = std::sync::atomic::AtomicUsize::new(0);
    let check = heads_check(&scene, expert, rule, 20, &calls);
    bc.train(&BcHooks::none(), Some(&check)).expect("train");
    let pipeline = bc.stages.last().expect("stages");
    assert_eq!(pipeline.head, PIPELINE);
    let verdict = bc.heads_evidence.expect("judged");
    assert!(verdict.stops, "{verdict:?}");
    assert!(pipeline.saturated);
    assert!(pipeline.episodes < 60, "stopped before the budget");
    assert_eq!(calls.load(std::sync::atomic::Ordering::SeqCst), 1);
}

#[test]
fn a_pass_stops_the_choreographer_only_once_a_fresh_confirmation_holds_it() {
    // Every periodic evaluation passes on the stopping episodes; the first confirmation
    // fails, the second holds. The run must spend exactly two confirmations, stop on the
    // second, ship it as its evidence and log the screens' success.
    let (scene, expert) = scene_and_expert();
    let model = random_model(6);
    let rule = StoppingRule::new(0.99, 0.95).expect("rule");
    let seen = std::sync::Mutex::new(Vec::new());
    let eval = |_: &Model, spent: usize| -> trainer::error::Result<Judged> {
        seen.lock().expect("lock").push(spent);
        let (_, n) = rule.confirmation_episodes(10_300, spent)?;
        let held = if spent == 0 { n / 2 } else { n };
        Ok(Judged {
            screen: rule.judge(300, 300)?,
            confirmation: Some(rule.confirmation(spent)?.judge(held, n)?),
            gate: None,
        })
    };
    let config = A3cConfig {
        budget: 12,
        ..A3cConfig::default()
    };
    let setup = A3cSetup {
        scene: &scene,
        task: Task::Rotated,
        expert: &expert,
        config: &config,
        seed: 5,
        first_episode: 0,
        threads: 1,
        profile: Profile::ideal(),
        ideal_share: 0.0,
    };
    let result = a3c::train(&setup, &model, &A3cHooks::eval(2, &eval), None).expect("a3c");
    assert_eq!(*seen.lock().expect("lock"), vec![0, 1]);
    assert_eq!(result.confirmations, 2);
    assert_eq!(result.episodes, 4, "stopped after the second evaluation");
    let shipped = result.evidence.expect("evidence");
    assert!(shipped.stops);
    assert_eq!(shipped.evidence.episodes, 437);
    assert_eq!(result.evaluations, vec![(2, 1.0), (4, 1.0)]);
}
