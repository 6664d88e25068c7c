mod common;
use sim_harness::{InitialConditions, Object, Task};

#[test]
fn explore() {
    let mut env = common::env(Task::Rotated, Object::Cube);
    let g = common::scene(Object::Cube).initial().gripper_xpos;
    println!("gripper {g:?} h {}", common::scene(Object::Cube).initial().height_offset);
    let c = InitialConditions { object_xy: [g[0] + 0.12, g[1] + 0.12], object_yaw: 0.3, goal: [1.3, 0.75, 0.6] };
    for rate in [1.0, -1.0, 0.5] {
        env.reset_to(&c).unwrap();
        println!("rate {rate} yaw0 {}", env.gripper_yaw());
        for k in 1..=20 {
            let a = if k <= 12 { [0.0, 0.0, 0.0, rate, 0.0] } else { [0.0; 5] };
            let s = env.step(&a).unwrap();
            println!("{k} cmd {:.4} yaw {:.5} err {:+.5} obs13 {:.5} grip {:?}", env.yaw_command(), env.gripper_yaw(), env.gripper_yaw()-env.yaw_command(), s.observation.observation[13], &s.observation.observation[0..3]);
        }
    }
    let mut env = common::env(Task::GymV4, Object::Cube);
    env.reset_seeded(3);
    let mut m: f64 = 0.0;
    for a in common::random_actions(Task::GymV4, 50, 9) {
        env.step(&a).unwrap();
        m = m.max(env.gripper_yaw().abs());
    }
    println!("gym max yaw {m}");
}
