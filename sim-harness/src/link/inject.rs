//! Dropped and corrupted frames, decided per step by a seeded generator.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// One step's fault decisions, all drawn up front so the random stream does not depend on
/// what the link did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Draw {
    pub drop_tx: bool,
    pub drop_rx: bool,
    /// Bytes to flip in the observation ([`corrupt`]), if it is corrupted.
    pub corrupt_tx: Option<[u32; 4]>,
    /// Bytes to flip in the reply, if it is corrupted.
    pub corrupt_rx: Option<[u32; 4]>,
}

/// The fault generator of a framed link, reseeded at every episode.
pub struct Injector {
    rng: ChaCha8Rng,
    drop_prob: f64,
    corrupt_prob: f64,
}

impl Injector {
    pub fn new(drop_prob: f64, corrupt_prob: f64) -> Self {
        Injector {
            rng: ChaCha8Rng::seed_from_u64(0),
            drop_prob,
            corrupt_prob,
        }
    }

    /// Restarts the stream for an episode's fault seed.
    pub fn reseed(&mut self, fault_seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(fault_seed);
    }

    /// The next step's decisions.
    pub fn draw(&mut self) -> Draw {
        // Every coin is tossed every step, so each fault kind has its own stream position.
        let (pd, pc) = (self.drop_prob, self.corrupt_prob);
        let mut coin = |p: f64| self.rng.random::<f64>() < p;
        let (drop_tx, drop_rx) = (coin(pd), coin(pd));
        let (ctx, crx) = (coin(pc), coin(pc));
        let mut bytes = || -> [u32; 4] { std::array::from_fn(|_| self.rng.random()) };
        let (rtx, rrx) = (bytes(), bytes());
        Draw {
            drop_tx,
            drop_rx,
            corrupt_tx: ctx.then_some(rtx),
            corrupt_rx: crx.then_some(rrx),
        }
    }
}

/// Flips 1–3 bytes of `bytes` (terminator excluded) as `r` says: `r[0]` picks the count,
/// the others a position and a non-zero XOR mask each.
pub fn corrupt(bytes: &mut [u8], r: [u32; 4]) {
    let len = bytes.len().saturating_sub(1).max(1); // keep a trailing terminator intact
    let count = 1 + (r[0] % 3) as usize;
    for k in 0..count {
        let x = r[1 + k % 3].rotate_left(11 * k as u32);
        let pos = (x as usize >> 8) % len;
        let mask = (x as u8).max(1);
        if let Some(b) = bytes.get_mut(pos) {
            *b ^= mask;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn corruption_flips_at_most_three_bytes_and_never_the_terminator() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let clean: Vec<u8> = (1..=40).chain([0]).collect();
        let mut changed = 0;
        for _ in 0..1000 {
            let mut bytes = clean.clone();
            corrupt(&mut bytes, std::array::from_fn(|_| rng.random()));
            assert_eq!(bytes.last(), Some(&0));
            // Two flips may hit one byte (and, rarely, cancel), so at most three differ.
            let flipped = bytes.iter().zip(&clean).filter(|(a, b)| a != b).count();
            assert!(flipped <= 3, "{flipped} bytes flipped");
            changed += usize::from(flipped > 0);
        }
        assert!(changed >= 990, "only {changed} of 1000 frames changed");
    }

    #[test]
    fn draws_follow_the_probabilities_and_the_seed() {
        let mut never = Injector::new(0.0, 0.0);
        let mut always = Injector::new(1.0, 1.0);
        let mut half = Injector::new(0.5, 0.5);
        half.reseed(11);
        let (mut drops, n) = (0, 4000);
        for _ in 0..n {
            let d = never.draw();
            assert!(!d.drop_tx && !d.drop_rx && d.corrupt_tx.is_none() && d.corrupt_rx.is_none());
            let d = always.draw();
            assert!(d.drop_tx && d.drop_rx && d.corrupt_tx.is_some() && d.corrupt_rx.is_some());
            drops += usize::from(half.draw().drop_tx);
        }
        assert!((1800..2200).contains(&drops), "{drops} of {n}");
        let mut again = Injector::new(0.5, 0.5);
        half.reseed(11);
        again.reseed(11);
        assert!((0..50).all(|_| half.draw() == again.draw()));
    }
}
