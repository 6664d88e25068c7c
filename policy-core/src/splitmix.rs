//! SplitMix64 (Steele, Lea and Flood 2014): the workspace's one pseudo-random sequence
//! whose values are fixed forever. Nothing on the inference path uses it.
//!
//! `rand`'s generators may change their float conversions between releases; what this
//! sequence feeds must not change: the seeded weights of `export`'s golden checkpoints
//! (FORMAT.md, "Golden vectors"), the seeded inputs of policy-core's and policy-core-ffi's
//! tests (the same seed gives the same inputs in both), and, through [`mix`], sim-harness's
//! episode seeds. It lives here, in the crate every other one depends on, so that each of
//! them draws from this one copy.

/// What the state advances by at each draw: 2⁶⁴ divided by the golden ratio, made odd.
pub const GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// SplitMix64's output function: a bijection of 64 bits under which neighbouring inputs
/// give unrelated outputs. [`SplitMix64::next_u64`] applies it to its state; sim-harness
/// hashes a run seed and an episode index with it.
pub const fn mix(z: u64) -> u64 {
    let z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    let z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// SplitMix64 state.
#[derive(Clone, Debug)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    /// A generator seeded with `seed`.
    pub const fn new(seed: u64) -> Self {
        SplitMix64(seed)
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(GAMMA);
        mix(self.0)
    }

    /// Uniform in `[0, 1)` on a grid of 2⁻²⁴ (the top 24 bits; exact in f32).
    pub fn unit(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 * (1.0 / (1u32 << 24) as f32)
    }

    /// Uniform in `[lo, hi)`.
    pub fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.unit()
    }

    /// An index in `0..n` (the remainder of the next 64 bits); 0 when `n` is 0.
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n.max(1) as u64) as usize
    }
}

#[cfg(test)]
mod tests {
    use super::SplitMix64;

    #[test]
    fn matches_reference_sequence() {
        // First outputs for seed 0 from the reference C implementation.
        let mut r = SplitMix64::new(0);
        assert_eq!(r.next_u64(), 0xE220_A839_7B1D_CDAF);
        assert_eq!(r.next_u64(), 0x6E78_9E6A_A1B9_65F4);
        assert_eq!(r.next_u64(), 0x06C4_5D18_8009_454F);
    }

    #[test]
    fn uniform_stays_in_range() {
        let mut r = SplitMix64::new(7);
        for _ in 0..10_000 {
            let u = r.uniform(-0.5, 0.25);
            assert!((-0.5..0.25).contains(&u));
        }
    }

    #[test]
    fn below_stays_in_range_and_zero_gives_zero() {
        let mut r = SplitMix64::new(3);
        for n in 0..200 {
            assert!(r.below(n) < n.max(1));
        }
    }
}
