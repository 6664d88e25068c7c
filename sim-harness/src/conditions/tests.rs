//! Statistics and determinism of the sensor model, dynamics draws and profile names.

use super::*;
use crate::layout::DESIRED_GOAL;
use crate::layout::{GRIP_POS, GRIP_VELP, GRIPPER_STATE, OBJECT_POS, OBS_LEN};

fn truth(t: usize) -> [f64; OBS_LEN] {
    std::array::from_fn(|i| 0.01 * i as f64 + 0.001 * t as f64)
}

const GOAL: [f64; 3] = [1.3, 0.7, 0.45];

fn run(profile: &Profile, seed: u64, steps: usize) -> Vec<[f32; 28]> {
    let mut sensor = Sensor::new(profile, std::f64::consts::FRAC_PI_2);
    sensor.begin_episode(seed);
    (0..steps)
        .map(|t| sensor.observe(&truth(t), &GOAL))
        .collect()
}

#[test]
fn ideal_is_the_true_policy_input_bit_for_bit() {
    for (t, seen) in run(&Profile::ideal(), 3, 5).iter().enumerate() {
        assert_eq!(*seen, crate::layout::policy_input(&truth(t), &GOAL));
    }
}

#[test]
fn the_same_seed_gives_the_same_observations_and_another_seed_does_not() {
    let p = Profile::realistic();
    assert_eq!(run(&p, 11, 20), run(&p, 11, 20));
    assert_ne!(run(&p, 11, 20), run(&p, 12, 20));
}

#[test]
fn delay_delivers_the_observation_of_k_steps_before() {
    let mut p = Profile::ideal();
    p.delay_steps = 2;
    let seen = run(&p, 1, 6);
    let exact = |t| crate::layout::policy_input(&truth(t), &GOAL);
    assert_eq!(seen[0], exact(0));
    assert_eq!(seen[1], exact(0), "nothing newer has arrived yet");
    for (t, input) in seen.iter().enumerate().skip(2) {
        assert_eq!(*input, exact(t - 2), "step {t}");
    }
}

/// Sample standard deviation of `f(input)` over many episodes of one step each.
fn spread(profile: &Profile, f: impl Fn(&[f32; 28]) -> f64) -> (f64, f64) {
    let xs: Vec<f64> = (0..4000).map(|s| f(&run(profile, s, 1)[0])).collect();
    let mean = xs.iter().sum::<f64>() / xs.len() as f64;
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (xs.len() - 1) as f64;
    (mean, var.sqrt())
}

#[test]
fn noise_has_the_physical_size_of_each_quantity() {
    let p = Profile::realistic();
    let t0 = truth(0);
    // Object position: per-step σ 5 mm and per-episode bias σ 3 mm add up to √34 mm.
    let (mean, sd) = spread(&p, |x| {
        f64::from(x[OBJECT_POS.start]) - t0[OBJECT_POS.start]
    });
    assert!(mean.abs() < 0.0005, "{mean}");
    let expected = (0.005f64.powi(2) + 0.003f64.powi(2)).sqrt();
    assert!((sd - expected).abs() < 0.0003, "object {sd} vs {expected}");
    let (_, sd) = spread(&p, |x| f64::from(x[GRIP_POS.start]) - t0[GRIP_POS.start]);
    assert!((sd - 0.001).abs() < 0.0001, "gripper {sd}");
    let (_, sd) = spread(&p, |x| {
        f64::from(x[GRIPPER_STATE.start]) - t0[GRIPPER_STATE.start]
    });
    assert!((sd - 0.0005).abs() < 0.00005, "fingers {sd}");
    let harsh = Profile::harsh();
    let (_, sd) = spread(&harsh, |x| {
        f64::from(x[GRIP_POS.start]) - t0[GRIP_POS.start]
    });
    assert!((sd - 0.002).abs() < 0.0002, "harsh gripper {sd}");
}

#[test]
fn the_bias_stays_for_the_episode_and_changes_between_episodes() {
    let mut p = Profile::realistic();
    p.sensor = SensorNoise {
        object_bias_m: 0.003,
        ..SensorNoise::EXACT
    };
    p.sensor.grip_pos_m = 1e-12; // noisy path, negligible noise
    p.delay_steps = 0;
    let a = run(&p, 5, 10);
    let offset = |x: &[f32; 28], t: usize| f64::from(x[OBJECT_POS.start]) - truth(t)[3];
    let first = offset(&a[0], 0);
    assert!(first.abs() > 1e-6, "a bias was drawn");
    for (t, x) in a.iter().enumerate() {
        assert!((offset(x, t) - first).abs() < 1e-6, "step {t}");
    }
    assert!((offset(&run(&p, 6, 1)[0], 0) - first).abs() > 1e-6);
}

#[test]
fn velocities_are_finite_differences_of_what_was_measured() {
    let mut p = Profile::realistic();
    p.delay_steps = 0;
    let seen = run(&p, 9, 3);
    for k in 0..3 {
        let d = f64::from(seen[2][GRIP_POS.start + k]) - f64::from(seen[1][GRIP_POS.start + k]);
        let v = f64::from(seen[2][GRIP_VELP.start + k]);
        assert!((d - v).abs() < 1e-6, "axis {k}: {d} vs {v}");
    }
    assert_eq!(seen[0][GRIP_VELP.start], 0.0, "no motion seen at the reset");
}

#[test]
fn the_goal_is_never_corrupted() {
    for x in run(&Profile::harsh(), 2, 5) {
        assert_eq!(x[DESIRED_GOAL], GOAL.map(|g| g as f32));
    }
}

#[test]
fn dynamics_stay_in_their_range_and_are_seeded() {
    let p = Profile::realistic();
    let draws: Vec<Dynamics> = (0..2000).map(|s| p.draw_dynamics(s)).collect();
    for d in &draws {
        assert!((0.7..=1.3).contains(&d.object_mass), "{d:?}");
        assert!((0.7..=1.3).contains(&d.table_friction), "{d:?}");
    }
    let lo = draws.iter().map(|d| d.object_mass).fold(f64::MAX, f64::min);
    let hi = draws.iter().map(|d| d.object_mass).fold(f64::MIN, f64::max);
    assert!(lo < 0.72 && hi > 1.28, "the range is used: {lo}..{hi}");
    assert_eq!(p.draw_dynamics(4), p.draw_dynamics(4));
    assert_eq!(Profile::ideal().draw_dynamics(4), Dynamics::NOMINAL);
}

#[test]
fn names_round_trip_and_unknown_names_are_refused() {
    for name in PROFILE_NAMES {
        assert_eq!(Profile::named(name).map(|p| p.name), Ok(name.to_string()));
    }
    assert_eq!(Profile::named("noisy"), Err(UnknownProfile("noisy".into())));
    assert!(Profile::ideal().is_ideal());
    assert!(!Profile::realistic().is_ideal());
}

#[test]
fn sweep_profiles_change_only_what_they_name() {
    let base = Profile::realistic();
    let noisy = base.with_noise_scale(2.0);
    assert_eq!(noisy.sensor, Profile::harsh().sensor);
    assert_eq!((noisy.delay_steps, noisy.dynamics), (1, base.dynamics));
    assert_eq!(noisy.name, "realistic+noise2x");
    assert_eq!(base.with_noise_scale(1.0), base, "unchanged keeps its name");
    assert!(Profile::ideal().with_noise_scale(0.0).is_ideal());
    let late = Profile::ideal().with_delay(3);
    assert_eq!((late.name.as_str(), late.delay_steps), ("ideal+delay3", 3));
    assert!(late.sensor.is_exact() && !late.is_ideal());
    let truth = Profile::harsh().true_state();
    assert!(truth.sensor.is_exact() && truth.delay_steps == 0);
    assert_eq!(truth.dynamics, Profile::harsh().dynamics, "the same world");
    assert!(truth.same_conditions(&Profile {
        name: "other".into(),
        ..truth.clone()
    }));
}
