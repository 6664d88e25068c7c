//! The tests' seeded inputs: policy-core's [`SplitMix64`] with the f64 draws the tests
//! use (a 53-bit uniform, a Box–Muller normal). policy-core-ffi's tests include this file
//! (`#[path]`), so that a seed gives the same inputs on both sides of the C ABI.

use policy_core::splitmix::SplitMix64;

/// SplitMix64 with f64 draws, so test inputs are the same on every run and platform.
pub struct Rng(SplitMix64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(SplitMix64::new(seed))
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }
    pub fn below(&mut self, n: usize) -> usize {
        self.0.below(n)
    }
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    pub fn normal(&mut self) -> f64 {
        let (u1, u2) = (1.0 - self.unit(), self.unit());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// The input of `tests/step_semantics.rs` (and of policy-core-ffi's tests, which hold the
/// C ABI to the same semantics): 28 values `0.4·N(0,1)`.
pub fn obs(seed: u64) -> [f32; 28] {
    let mut r = Rng::new(seed);
    std::array::from_fn(|_| (r.normal() * 0.4) as f32)
}
