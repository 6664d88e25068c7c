//! Wall-clock cost of a control step (arbiter + one head), f32 and int8, plus the cost of
//! reading f32 weights through `from_le_bytes` instead of from an aligned `&[f32]`.
//!
//! `cargo bench -p policy-core --bench step`

#![allow(clippy::needless_range_loop)] // index loops read closer to the formulas

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use policy_core::kernels::{Le32, dot_f32, matvec_f32};
use policy_core::{Head, OBS_DIM, Policy, PolicyState};

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/");

fn observations() -> Vec<[f32; OBS_DIM]> {
    (0..64)
        .map(|k| std::array::from_fn(|i| (((k * 31 + i * 7) % 97) as f32 / 48.5 - 1.0) * 0.8))
        .collect()
}

fn steps(c: &mut Criterion) {
    let obs = observations();
    for name in ["deployed-f32", "deployed-int8"] {
        let blob = std::fs::read(format!("{DATA}{name}.blob")).unwrap();
        let policy = Policy::from_blob(&blob).unwrap();
        let mut state = PolicyState::new();
        let mut t = 0usize;
        c.bench_function(&format!("step/{name}"), |b| {
            b.iter(|| {
                t = t.wrapping_add(1);
                if t.is_multiple_of(50) {
                    state.reset();
                }
                black_box(policy.step(&mut state, black_box(&obs[t % 64])).ok())
            })
        });
        c.bench_function(&format!("head_action/{name}"), |b| {
            b.iter(|| {
                black_box(
                    policy
                        .head_action(Head::Grasp, black_box(&obs[3]), None)
                        .ok(),
                )
            })
        });
        c.bench_function(&format!("from_blob/{name}"), |b| {
            b.iter(|| black_box(Policy::from_blob(black_box(&blob)).is_ok()))
        });
    }
}

/// The same 16-lane kernel over an aligned, already-decoded `&[f32]`.
fn matvec_aligned<const C: usize>(w: &[f32], b: &[f32], x: &[f32; C], y: &mut [f32]) {
    for ((yr, row), br) in y.iter_mut().zip(w.chunks_exact(C)).zip(b) {
        let (rc, rt) = row.as_chunks::<16>();
        let (xc, xt) = x.as_chunks::<16>();
        let mut acc = [0.0f32; 16];
        for (w, v) in rc.iter().zip(xc) {
            for k in 0..16 {
                acc[k] += w[k] * v[k];
            }
        }
        let tail: f32 = rt.iter().zip(xt).map(|(a, b)| a * b).sum();
        *yr = br + acc.iter().sum::<f32>() + tail;
    }
}

fn zero_copy_cost(c: &mut Criterion) {
    let w: Vec<f32> = (0..128 * 128)
        .map(|i| ((i * 37 % 101) as f32 - 50.0) * 0.01)
        .collect();
    let bias = vec![0.1f32; 128];
    let wle: Vec<Le32> = w.iter().map(|v| v.to_le_bytes()).collect();
    let ble: Vec<Le32> = bias.iter().map(|v| v.to_le_bytes()).collect();
    let x: [f32; 128] = std::array::from_fn(|i| i as f32 * 0.01);
    let mut y = [0.0f32; 128];
    c.bench_function("matvec128/le_bytes (policy-core)", |b| {
        b.iter(|| matvec_f32::<128, false>(black_box(&wle), &ble, black_box(&x), &mut y))
    });
    c.bench_function("matvec128/aligned_f32", |b| {
        b.iter(|| matvec_aligned::<128>(black_box(&w), &bias, black_box(&x), &mut y))
    });
    let _ = dot_f32(&wle[..16], &x[..16]);
}

criterion_group! {
    name = benches;
    config = Criterion::default().warm_up_time(std::time::Duration::from_millis(500)).measurement_time(std::time::Duration::from_secs(2));
    targets = steps, zero_copy_cost
}
criterion_main!(benches);
