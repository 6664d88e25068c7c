//! Shared test helpers: golden files, a fixed RNG, and an independent reference model.
#![allow(dead_code)]

pub mod reference;

use std::path::PathBuf;

pub fn data(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(name)
}

pub fn read(name: &str) -> Vec<u8> {
    std::fs::read(data(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// SplitMix64, so test inputs are the same on every run and platform.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(seed)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n.max(1) as u64) as usize
    }
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    pub fn normal(&mut self) -> f64 {
        let (u1, u2) = (1.0 - self.unit(), self.unit());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// Observations around the normaliser: `mean + 2·std·N(0,1)`, so a few exceed the clip.
pub fn observations(r: &reference::Reference, n: usize, seed: u64) -> Vec<[f32; 28]> {
    let mut rng = Rng::new(seed);
    (0..n)
        .map(|_| {
            let mut o = [0.0f32; 28];
            for (i, v) in o.iter_mut().enumerate() {
                *v = (r.mean[i] + 2.0 * r.std[i] * rng.normal()) as f32;
            }
            o
        })
        .collect()
}
