//! The cheaper activation quantiser and finiteness test compute exactly what the code they
//! replaced computed, on every input: the host's int8 results (and so every figure measured
//! through policy-core) do not change.
//!
//! The identities behind them are checked on all 2³² f32 bit patterns; the quantiser as a
//! whole is compared with the previous implementation, kept here as the reference, on
//! edge cases and random vectors.

use policy_core::kernels::{ACT_Q_MAX, QuantAct, all_finite, quantise};

/// Every f32, by bit pattern.
fn every_f32() -> impl Iterator<Item = f32> {
    (0..=u32::MAX).map(f32::from_bits)
}

/// The quantiser as it was: `f32` fold with `a > m`, `as i16` on the rounded value.
fn reference<const C: usize>(x: &[f32; C]) -> ([i16; C], f32) {
    let m = x.iter().fold(0.0f32, |m, v| {
        let a = v.abs();
        if a > m { a } else { m }
    });
    if m <= 0.0 || !m.is_finite() {
        return ([0; C], 0.0);
    }
    let inv = ACT_Q_MAX / m;
    let mut q = [0i16; C];
    for (d, &v) in q.iter_mut().zip(x) {
        let t = v * inv;
        *d = (t + 0.5f32.copysign(t)) as i16;
    }
    (q, m / ACT_Q_MAX)
}

fn same<const C: usize>(x: &[f32; C]) {
    let (q, scale) = reference(x);
    let a = QuantAct::new(x);
    assert_eq!(a.q, q, "{x:?}");
    assert_eq!(a.scale.to_bits(), scale.to_bits(), "{x:?}");
}

#[test]
fn saturating_through_i32_is_saturating_to_i16_for_every_f32() {
    let bad = every_f32()
        .filter(|&r| (r as i32).clamp(i16::MIN as i32, i16::MAX as i32) as i16 != r as i16)
        .count();
    assert_eq!(bad, 0);
}

#[test]
fn quantise_matches_the_previous_rounding_for_every_f32() {
    // inv = 1: `t = v` is every f32, so the rounding and the cast see every value.
    let bad = every_f32()
        .filter(|&v| quantise(v, 1.0) != (v + 0.5f32.copysign(v)) as i16)
        .count();
    assert_eq!(bad, 0);
}

#[test]
fn all_finite_is_is_finite_for_every_f32() {
    let bad = every_f32()
        .filter(|v| all_finite(&[*v]) != v.is_finite())
        .count();
    assert_eq!(bad, 0);
    // Every position of the four-wide and the tail part.
    for n in 0..=9 {
        for at in 0..n {
            for odd in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
                let mut x = [1.5f32; 9];
                x[at] = odd;
                assert!(!all_finite(&x[..n]), "n {n} at {at}");
            }
        }
        assert!(all_finite(&[f32::MAX; 9][..n]));
    }
}

/// A small deterministic generator (xorshift), so the test needs no dependency.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u32 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 32) as u32
    }
    /// Mostly ordinary magnitudes, sometimes any bit pattern (NaN, infinities, subnormals).
    fn value(&mut self) -> f32 {
        let r = self.next();
        match r % 8 {
            0 => f32::from_bits(self.next()),
            1 => f32::from_bits(self.next() & 0x807f_ffff), // zero or subnormal
            _ => (self.next() as i32 as f32) * 2f32.powi((r % 64) as i32 - 40),
        }
    }
}

#[test]
fn quantiser_matches_the_previous_one_on_edge_cases_and_random_vectors() {
    let tiny = f32::from_bits(1);
    let edges: [[f32; 4]; 12] = [
        [0.0; 4],
        [-0.0, 0.0, -0.0, 0.0],
        [1.0, -1.0, 0.5, -0.5],
        [f32::NAN, 1.0, -2.0, 0.25],
        [f32::NAN; 4],
        [f32::INFINITY, 1.0, 0.0, 0.0],
        [f32::NEG_INFINITY, f32::NAN, 1.0, 0.0],
        [f32::MAX, -f32::MAX, 1.0, 0.0],
        // max|x| so small that 32767 / max overflows: the saturating path.
        [tiny, -tiny, 0.0, -0.0],
        [1e-36, -1e-37, 0.0, f32::NAN],
        [f32::MIN_POSITIVE, -f32::MIN_POSITIVE / 3.0, 0.0, 1e-45],
        // Values whose scaled value is a rounding tie or just beside one.
        [32767.0, 0.5, 1.5, -2.5],
    ];
    for x in &edges {
        same(x);
    }
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    for _ in 0..20_000 {
        let mut x28 = [0.0f32; 28];
        let mut x32 = [0.0f32; 32];
        let mut x128 = [0.0f32; 128];
        x28.iter_mut().for_each(|v| *v = rng.value());
        x32.iter_mut().for_each(|v| *v = rng.value());
        x128.iter_mut().for_each(|v| *v = rng.value());
        same(&x28);
        same(&x32);
        same(&x128);
        // Ties: values on the half steps of the grid of a chosen maximum.
        let m = rng.value().abs();
        if m.is_finite() && m > 0.0 {
            let step = m / ACT_Q_MAX;
            let mut t = [0.0f32; 32];
            for (k, v) in t.iter_mut().enumerate() {
                let j = (rng.next() % 65535) as f32 - 32767.0;
                *v = (j + 0.5) * step * if k % 2 == 0 { 1.0 } else { -1.0 };
            }
            t[0] = m;
            same(&t);
        }
    }
}

#[test]
fn non_multiple_of_four_widths_take_the_tail() {
    let mut rng = Rng(7);
    for _ in 0..1000 {
        let mut x = [0.0f32; 7];
        x.iter_mut().for_each(|v| *v = rng.value());
        same(&x);
        let mut y = [0.0f32; 3];
        y.iter_mut().for_each(|v| *v = rng.value());
        same(&y);
    }
}
