//! The bar scene: derived from the upstream files, the object geom is the bar, and the bar
//! fits between the open fingers only across its short side.

mod common;

use std::f64::consts::FRAC_PI_2;

use mujoco_rs::prelude::*;
use sim_harness::env::MAX_YAW_STEP;
use sim_harness::{InitialConditions, Object, Scene, Task};

fn object_geom_size(scene: &Scene) -> [f64; 3] {
    let model = scene.model();
    let id = model
        .name_to_id(MjtObjBase::mjOBJ_GEOM, "object0")
        .expect("object0 geom");
    model.geom_size()[id]
}

#[test]
fn the_bar_scene_differs_from_the_cube_scene_only_in_the_object() {
    let (cube, bar) = (common::scene(Object::Cube), common::scene(Object::Bar));
    assert_eq!(bar.object(), Object::Bar);
    assert_eq!(
        object_geom_size(cube),
        [0.025, 0.025, 0.025],
        "the upstream 5 cm block"
    );
    assert_eq!(
        object_geom_size(bar),
        [0.06, 0.025, 0.025],
        "a 12 × 5 × 5 cm bar"
    );
    assert_eq!(object_geom_size(bar), Object::Bar.half_size());
    assert_eq!(object_geom_size(cube), Object::Cube.half_size());
    let (mc, mb) = (cube.model(), bar.model());
    assert_eq!(mc.geom_size().len(), mb.geom_size().len(), "same geoms");
    let object = mb.name_to_id(MjtObjBase::mjOBJ_GEOM, "object0").unwrap();
    for (i, (a, b)) in mc.geom_size().iter().zip(mb.geom_size()).enumerate() {
        if i != object {
            assert_eq!(a, b, "geom {i} is unchanged");
        }
    }
    assert_eq!(mc.body_mass().len(), mb.body_mass().len(), "same bodies");
    // The upstream XML is read, not edited.
    let upstream = sim_harness::scene::assets_dir()
        .unwrap()
        .join("fetch/pick_and_place.xml");
    let xml = std::fs::read_to_string(upstream).unwrap();
    assert!(xml.contains(r#"<geom size="0.025 0.025 0.025" type="box" condim="3" name="object0""#));
}

#[test]
fn the_bar_resets_on_the_table() {
    let bar = common::scene(Object::Bar);
    let h = bar.initial().height_offset;
    assert!(
        (h - 0.4249).abs() < 1e-3,
        "bar centre 2.5 cm above the table top: {h}"
    );
    assert!(
        (h - common::scene(Object::Cube).initial().height_offset).abs() < 1e-4,
        "same height as the cube"
    );
    let mut env = common::env(Task::Rotated, Object::Bar);
    assert_eq!(env.object(), Object::Bar);
    for seed in 0..5 {
        let r = env.reset_seeded(seed);
        let o = r.observation;
        assert!(o.iter().all(|v| v.is_finite()));
        assert!((o[5] - h).abs() < 1e-6, "seed {seed}: bar z {}", o[5]);
        // A few idle steps: the bar stays put on the table.
        for _ in 0..5 {
            env.step(&[0.0; 5]).unwrap();
        }
        let o2 = env.observe().observation;
        assert!(
            (o2[5] - h).abs() < 1e-4,
            "seed {seed}: bar settles at {}",
            o2[5]
        );
        assert!((o2[3] - o[3]).abs() < 1e-4 && (o2[4] - o[4]).abs() < 1e-4);
    }
}

struct GraspResult {
    /// Grip site height above the object centre at the end of the descent.
    clearance: f64,
    /// Object height above its resting height at the end.
    lift: f64,
}

/// A scripted top-down grasp over the object (placed under the gripper): open the fingers
/// and turn by `turn` radians, descend, close, lift.
fn grasp(object: Object, object_yaw: f64, turn: f64) -> GraspResult {
    let mut env = common::env(Task::Rotated, object);
    let scene = common::scene(object);
    let g = scene.initial().gripper_xpos;
    let c = InitialConditions {
        object_xy: [g[0], g[1]],
        object_yaw,
        goal: [1.3, 0.75, 0.6],
    };
    let mut o = env.reset_to(&c).unwrap().observation;
    let turn_steps = (turn.abs() / MAX_YAW_STEP).ceil();
    let rate = if turn == 0.0 {
        0.0
    } else {
        turn / (turn_steps * MAX_YAW_STEP)
    };
    let mut clearance = f64::NAN;
    for k in 1..=50 {
        let rel = [o[6], o[7], o[8]];
        let a = match k {
            1..=12 => [
                10.0 * rel[0],
                10.0 * rel[1],
                0.0,
                if (k as f64) <= turn_steps { rate } else { 0.0 },
                1.0,
            ],
            13..=27 => [10.0 * rel[0], 10.0 * rel[1], 10.0 * rel[2], 0.0, 1.0],
            28..=34 => [0.0, 0.0, 0.0, 0.0, -1.0],
            _ => [0.0, 0.0, 1.0, 0.0, -1.0],
        };
        o = env.step(&a).unwrap().observation.observation;
        if k == 27 {
            clearance = o[2] - o[5];
        }
    }
    GraspResult {
        clearance,
        lift: o[5] - scene.initial().height_offset,
    }
}

#[test]
fn the_bar_fits_between_the_fingers_only_across_its_short_side() {
    // Aligned (long axis across the finger axis): the fingers pass and the bar is lifted.
    for yaw in [0.0, 0.3] {
        let r = grasp(Object::Bar, yaw, 0.0);
        assert!(
            r.clearance.abs() < 0.01,
            "yaw {yaw}: the grip reaches the bar centre ({})",
            r.clearance
        );
        assert!(r.lift > 0.3, "yaw {yaw}: the bar is lifted ({})", r.lift);
    }
    // Crosswise: the open fingers land on the bar; it is not grasped.
    let r = grasp(Object::Bar, FRAC_PI_2, 0.0);
    assert!(
        r.clearance > 0.02,
        "the fingers are stopped by the bar ({})",
        r.clearance
    );
    assert!(
        r.lift.abs() < 0.01,
        "the crosswise bar stays on the table ({})",
        r.lift
    );
    // Turning the gripper to the bar's yaw (either way) makes it graspable again.
    for turn in [FRAC_PI_2, -FRAC_PI_2] {
        let r = grasp(Object::Bar, FRAC_PI_2, turn);
        assert!(r.clearance.abs() < 0.01, "turn {turn}: {}", r.clearance);
        assert!(r.lift > 0.3, "turn {turn}: the bar is lifted ({})", r.lift);
    }
    // The cube fits at any yaw.
    let r = grasp(Object::Cube, FRAC_PI_2, 0.0);
    assert!(
        r.clearance.abs() < 0.01 && r.lift > 0.3,
        "cube: {} {}",
        r.clearance,
        r.lift
    );
}
