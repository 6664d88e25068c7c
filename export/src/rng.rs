//! The fixed generator of golden checkpoints: policy-core's [`SplitMix64`], whose output
//! is fixed forever, and the normal draw export's synthetic calibration makes with it.
//!
//! `rand`'s generators may change their float conversions between releases; the golden
//! blobs must not, so seeded weights come from SplitMix64 with its fixed 24-bit float
//! conversion ([`SplitMix64::unit`]).

pub use policy_core::splitmix::SplitMix64;

/// A standard normal draw from a [`SplitMix64`]. Here rather than in policy-core, whose
/// source holds no f64: Box–Muller in f64 through std's `ln`, `sqrt` and `cos`.
pub trait Normal {
    /// Standard normal (Box–Muller on two of the generator's 24-bit uniforms).
    fn normal(&mut self) -> f32;
}

impl Normal for SplitMix64 {
    fn normal(&mut self) -> f32 {
        let u1 = 1.0 - self.unit() as f64; // (0, 1]
        let u2 = self.unit() as f64;
        ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
    }
}

#[cfg(test)]
mod tests {
    use super::{Normal, SplitMix64};

    #[test]
    fn normal_draws_are_finite_and_centred() {
        let mut r = SplitMix64::new(11);
        let draws: Vec<f32> = (0..10_000).map(|_| r.normal()).collect();
        assert!(draws.iter().all(|v| v.is_finite()));
        let mean = draws.iter().sum::<f32>() / draws.len() as f32;
        assert!(mean.abs() < 0.05, "{mean}");
    }
}
