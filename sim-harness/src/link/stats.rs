//! What happened on a link: [`LinkStats`], its merge and the figures reports derive from it.

/// Counts of everything that happened on a link; all faults and recoveries are here.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct LinkStats {
    /// Control steps requested.
    pub steps: u64,
    /// Steps answered with the policy's action.
    pub ok: u64,
    /// Steps answered with the firmware's safe action.
    pub firmware_safe: u64,
    /// Steps that ended without an action (the harness applied its safe action).
    pub harness_safe: u64,
    /// Observation frames dropped by injection.
    pub dropped_tx: u64,
    /// Reply frames dropped by injection.
    pub dropped_rx: u64,
    /// Observation frames corrupted by injection.
    pub corrupted_tx: u64,
    /// Reply frames corrupted by injection.
    pub corrupted_rx: u64,
    /// Corrupted observations the firmware nevertheless answered (must stay 0).
    pub undetected_tx: u64,
    /// Corrupted replies that passed validation (must stay 0).
    pub undetected_rx: u64,
    /// Received frames that failed validation.
    pub rx_rejected: u64,
    /// Received runs longer than a frame.
    pub rx_oversized: u64,
    /// Valid replies with an old sequence number, discarded.
    pub stale_rx: u64,
    /// NACKs received.
    pub nacks: u64,
    /// Deadlines missed while waiting.
    pub timeouts: u64,
    /// Steps attempted after the peer went away.
    pub down: u64,
    /// Round-trip times of answered steps, microseconds.
    #[serde(skip)]
    pub latencies_us: Vec<u32>,
}

impl LinkStats {
    /// Adds `other`'s counts to these (links of several threads, closed and open loop).
    pub fn merge(&mut self, other: &LinkStats) {
        // Destructured so that a new counter cannot be forgotten here.
        let LinkStats {
            steps,
            ok,
            firmware_safe,
            harness_safe,
            dropped_tx,
            dropped_rx,
            corrupted_tx,
            corrupted_rx,
            undetected_tx,
            undetected_rx,
            rx_rejected,
            rx_oversized,
            stale_rx,
            nacks,
            timeouts,
            down,
            latencies_us,
        } = other;
        self.steps += steps;
        self.ok += ok;
        self.firmware_safe += firmware_safe;
        self.harness_safe += harness_safe;
        self.dropped_tx += dropped_tx;
        self.dropped_rx += dropped_rx;
        self.corrupted_tx += corrupted_tx;
        self.corrupted_rx += corrupted_rx;
        self.undetected_tx += undetected_tx;
        self.undetected_rx += undetected_rx;
        self.rx_rejected += rx_rejected;
        self.rx_oversized += rx_oversized;
        self.stale_rx += stale_rx;
        self.nacks += nacks;
        self.timeouts += timeouts;
        self.down += down;
        self.latencies_us.extend_from_slice(latencies_us);
    }

    /// Share of injected corruptions that were detected (1 when none were injected).
    pub fn detection_rate(&self) -> f64 {
        let injected = self.corrupted_tx + self.corrupted_rx;
        if injected == 0 {
            return 1.0;
        }
        1.0 - (self.undetected_tx + self.undetected_rx) as f64 / injected as f64
    }

    /// Latency percentile `q` in `[0, 1]`, microseconds (nearest rank); `None` without data.
    pub fn latency_us(&self, q: f64) -> Option<u32> {
        let mut v = self.latencies_us.clone();
        v.sort_unstable();
        let rank = ((q.clamp(0.0, 1.0) * v.len() as f64).ceil() as usize).clamp(1, v.len().max(1));
        v.get(rank - 1).copied()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn merge_adds_every_counter_and_keeps_all_latencies() {
        // Every field distinct, so a counter added to the wrong field shows.
        let a = LinkStats {
            steps: 1,
            ok: 2,
            firmware_safe: 3,
            harness_safe: 4,
            dropped_tx: 5,
            dropped_rx: 6,
            corrupted_tx: 7,
            corrupted_rx: 8,
            undetected_tx: 9,
            undetected_rx: 10,
            rx_rejected: 11,
            rx_oversized: 12,
            stale_rx: 13,
            nacks: 14,
            timeouts: 15,
            down: 16,
            latencies_us: vec![5, 1],
        };
        let mut m = a.clone();
        m.merge(&a);
        let twice = serde_json::to_value(&m).unwrap();
        let once = serde_json::to_value(&a).unwrap();
        for (k, v) in once.as_object().unwrap() {
            assert_eq!(twice[k], 2 * v.as_u64().unwrap(), "{k}");
        }
        assert_eq!(m.latencies_us, [5, 1, 5, 1]);
    }

    #[test]
    fn latency_percentiles_are_nearest_rank() {
        let s = LinkStats {
            latencies_us: (1..=100).rev().collect(),
            ..LinkStats::default()
        };
        assert_eq!(s.latency_us(0.5), Some(50));
        assert_eq!(s.latency_us(0.99), Some(99));
        assert_eq!(s.latency_us(0.0), Some(1));
        assert_eq!(s.latency_us(1.0), Some(100));
        assert_eq!(LinkStats::default().latency_us(0.5), None);
    }

    #[test]
    fn detection_rate_counts_both_directions() {
        let s = LinkStats {
            corrupted_tx: 3,
            corrupted_rx: 1,
            undetected_rx: 1,
            ..LinkStats::default()
        };
        assert_eq!(s.detection_rate(), 0.75);
        assert_eq!(LinkStats::default().detection_rate(), 1.0);
    }
}
