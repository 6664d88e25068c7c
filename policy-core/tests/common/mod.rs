//! Shared test helpers: golden files, a fixed RNG, and an independent reference model.
#![allow(dead_code)]

pub mod reference;
pub mod rng;

pub use rng::Rng;

use std::path::PathBuf;

pub fn data(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(name)
}

pub fn read(name: &str) -> Vec<u8> {
    std::fs::read(data(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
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
