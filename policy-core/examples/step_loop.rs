//! Runs N control steps on a blob: the workload for instruction counts under callgrind.
//!
//! ```sh
//! cargo build --release -p policy-core --example step_loop
//! valgrind --tool=callgrind --callgrind-out-file=/dev/null \
//!     target/release/examples/step_loop policy-core/tests/data/deployed-int8.blob 0
//! valgrind … step_loop policy-core/tests/data/deployed-int8.blob 2000
//! # instructions per step = (I(2000) − I(0)) / 2000; `benches/callgrind.sh` does this.
//! ```

use std::hint::black_box;

use policy_core::arch::MACS_PER_STEP;
use policy_core::{OBS_DIM, Policy, PolicyState};

fn main() {
    let mut args = std::env::args().skip(1);
    let (Some(path), Some(n)) = (args.next(), args.next()) else {
        eprintln!("usage: step_loop <blob> <steps>");
        std::process::exit(2);
    };
    let n: usize = n.parse().expect("steps is a number");
    let blob = std::fs::read(&path).expect("readable blob");
    let policy = Policy::from_blob(&blob).expect("valid blob");
    // 64 fixed observations, cycled; computed before any step runs.
    let obs: Vec<[f32; OBS_DIM]> = (0..64)
        .map(|k| std::array::from_fn(|i| (((k * 31 + i * 7) % 97) as f32 / 48.5 - 1.0) * 0.8))
        .collect();
    let mut state = PolicyState::new();
    let mut sum = 0.0f32;
    for t in 0..n {
        if t.is_multiple_of(50) {
            state.reset();
        }
        let out = policy.step(black_box(&mut state), black_box(&obs[t % obs.len()]));
        sum += out.map_or(0.0, |o| o.action[0]);
    }
    println!("{path}: {n} steps, {MACS_PER_STEP} MACs/step, checksum {sum}");
}
