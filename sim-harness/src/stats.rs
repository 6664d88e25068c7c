//! Interval estimates for success rates, shared by the harness and the trainer.

/// Wilson score 95 % interval for `successes` out of `n` trials.
pub fn wilson95(successes: usize, n: usize) -> [f64; 2] {
    if n == 0 {
        return [0.0, 1.0];
    }
    let z = 1.959_963_984_540_054_f64;
    let n = n as f64;
    let p = successes as f64 / n;
    let denom = 1.0 + z * z / n;
    let centre = (p + z * z / (2.0 * n)) / denom;
    let half = z * ((p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt()) / denom;
    [(centre - half).max(0.0), (centre + half).min(1.0)]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_matches_known_values() {
        // 95 of 100: the textbook Wilson interval is [0.8883, 0.9785].
        let [lo, hi] = wilson95(95, 100);
        assert!(
            (lo - 0.8883).abs() < 1e-3 && (hi - 0.9785).abs() < 1e-3,
            "{lo} {hi}"
        );
        let [lo, hi] = wilson95(100, 100);
        assert!(hi == 1.0 && (lo - 0.9630).abs() < 1e-3, "{lo}");
        assert_eq!(wilson95(0, 0), [0.0, 1.0]);
    }
}
