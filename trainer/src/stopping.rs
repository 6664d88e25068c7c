//! The statistics of an honest stopping rule: stop a stage only when a deterministic
//! evaluation shows, at a stated confidence, that its success rate meets the threshold.
//!
//! The bound is the one-sided **Clopper–Pearson** ("exact") lower confidence bound. It is
//! chosen over Wilson's because its coverage is guaranteed at every true rate: Wilson's
//! interval is shorter but its coverage falls below the nominal level for rates near 1,
//! which is exactly where a 99 % threshold lives (for 100 successes out of 100, Wilson's
//! one-sided 95 % bound is 97.4 %, Clopper–Pearson's 97.05 %). A rule that is to say
//! "the target is met" should err on the side of training longer.
//!
//! The guarantee holds per evaluation. A training loop that checks after every periodic
//! evaluation gets many chances to pass by luck; [`StoppingRule::for_looks`] spreads the
//! error over the planned number of checks (Bonferroni). When the looks reuse the same
//! episodes and their number is not known in advance, a pass is instead confirmed on fresh
//! episodes, the `k`-th confirmation spending half of what the previous one left
//! ([`StoppingRule::confirmation`]): the chance that any confirmation passes a policy
//! below the threshold stays under 1 − `confidence`, however many are needed.
//!
//! One evaluation is itself **sequential** when a rule allows failures
//! ([`StoppingRule::max_failures`]): it looks after the smallest number of episodes that
//! can pass with no failure, then with one, … up to the allowed number, and stops at the
//! first look that passes or as soon as the failures exceed the allowance. Every look
//! uses one per-look confidence, the largest whose plan, computed exactly over all its
//! looks ([`plan_error`]), passes a policy at the threshold at most 1 − `confidence` of
//! the time. Allowing a few failures costs a clean policy a slightly longer first look
//! (381 episodes instead of 299 for 99 % at 95 % with three allowed) and buys power: a
//! policy that truly succeeds 99.8 % of the time passes one evaluation 92 % of the time
//! instead of 55 %, so a good stage stops at its first evaluation instead of its third.

/// Invalid inputs to the bound or the rule.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum StoppingError {
    #[error("threshold {0} is not a rate strictly between 0 and 1")]
    Threshold(f64),
    #[error("confidence {0} is not strictly between 0 and 1")]
    Confidence(f64),
    #[error("{successes} successes out of {episodes} episodes")]
    Count { successes: usize, episodes: usize },
    #[error("the number of looks must be at least 1")]
    NoLooks,
    #[error(
        "no evaluation of up to {limit} episodes with {failures} failures supports {threshold}"
    )]
    Unreachable {
        threshold: f64,
        failures: usize,
        limit: usize,
    },
}

/// ln P(X ≥ successes) for X ~ Binomial(episodes, p), 0 < p < 1: the log of the sum over
/// j = 0..=failures of C(n, j) (1 − p)^j p^(n − j), summed in log space so that large n
/// cannot underflow.
fn ln_upper_tail(successes: usize, episodes: usize, p: f64) -> f64 {
    let n = episodes as f64;
    let (ln_p, ln_q) = (p.ln(), (1.0 - p).ln());
    let mut ln_choose = 0.0;
    let mut terms = Vec::with_capacity(episodes - successes + 1);
    for j in 0..=(episodes - successes) {
        let jf = j as f64;
        terms.push(ln_choose + jf * ln_q + (n - jf) * ln_p);
        ln_choose += (n - jf).ln() - (jf + 1.0).ln();
    }
    let max = terms.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    max + terms.iter().map(|t| (t - max).exp()).sum::<f64>().ln()
}

/// One-sided Clopper–Pearson lower bound at `confidence` for `successes` out of
/// `episodes`: the rate p at which seeing `successes` or more has probability
/// 1 − `confidence`. No episodes give 0.
///
/// # Errors
/// [`StoppingError`] when `confidence` is not in (0, 1) or `successes > episodes`.
pub fn clopper_pearson_lower(
    successes: usize,
    episodes: usize,
    confidence: f64,
) -> Result<f64, StoppingError> {
    if !(confidence > 0.0 && confidence < 1.0) {
        return Err(StoppingError::Confidence(confidence));
    }
    if successes > episodes {
        return Err(StoppingError::Count {
            successes,
            episodes,
        });
    }
    let alpha = 1.0 - confidence;
    if successes == 0 {
        return Ok(0.0);
    }
    if successes == episodes {
        // P(X = n) = p^n = alpha.
        return Ok(alpha.powf(1.0 / episodes as f64));
    }
    // P(X ≥ successes) rises with p: bisect for the p where it equals alpha.
    let ln_alpha = alpha.ln();
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        if ln_upper_tail(successes, episodes, mid) < ln_alpha {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Ok(lo)
}

/// The evaluations no rule needs to look beyond (a threshold this close to 1 is refused).
const EPISODE_LIMIT: usize = 1 << 32;

/// The smallest evaluation with exactly `failures` failures whose Clopper–Pearson lower
/// bound at `confidence` reaches `threshold` (with no failures: 299 episodes for 99 % at
/// 95 % confidence).
///
/// # Errors
/// [`StoppingError`] for a threshold or confidence outside (0, 1), or a threshold so close
/// to 1 that no evaluation of up to 2³² episodes supports it.
pub fn min_episodes(
    threshold: f64,
    failures: usize,
    confidence: f64,
) -> Result<usize, StoppingError> {
    if !(threshold > 0.0 && threshold < 1.0) {
        return Err(StoppingError::Threshold(threshold));
    }
    let supports = |n: usize| -> Result<bool, StoppingError> {
        Ok(clopper_pearson_lower(n - failures, n, confidence)? >= threshold)
    };
    if failures == 0 {
        // Closed form (alpha^(1/n) ≥ t ⇔ n ≥ ln alpha / ln t), checked against the bound
        // itself in case rounding put the boundary one off.
        let guess = ((1.0 - confidence).ln() / threshold.ln()).ceil().max(1.0) as usize;
        let mut n = guess.saturating_sub(1).max(1);
        while !supports(n)? {
            n += 1;
        }
        return Ok(n);
    }
    // The bound rises with n at fixed failures: double, then bisect.
    let (mut lo, mut hi) = (failures + 1, failures + 2);
    while !supports(hi)? {
        if hi >= EPISODE_LIMIT {
            return Err(StoppingError::Unreachable {
                threshold,
                failures,
                limit: EPISODE_LIMIT,
            });
        }
        lo = hi;
        hi *= 2;
    }
    while lo < hi {
        let mid = lo + (hi - lo) / 2;
        if supports(mid)? {
            hi = mid;
        } else {
            lo = mid + 1;
        }
    }
    Ok(lo)
}

/// "Stop when the evidence shows the success rate is at least `threshold`, at
/// `confidence`."
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StoppingRule {
    pub threshold: f64,
    /// Confidence of one evaluation, all its looks together (after any correction for
    /// repeated evaluations).
    pub confidence: f64,
    /// The most failures a passing evaluation may have: it looks once for each number of
    /// failures from 0 to this ([`StoppingRule::looks`]).
    pub max_failures: usize,
}

/// The chance that a sequential evaluation with `looks` passes a policy whose true success
/// rate is exactly `threshold`: it passes at look `k` (after `looks[k]` episodes) when it
/// has seen at most `k` failures. Computed exactly over the failure counts; the pass
/// probability only rises with the true rate, so this is the plan's largest error on any
/// policy below the threshold.
pub fn plan_error(threshold: f64, looks: &[usize]) -> f64 {
    let most = looks.len();
    let q = 1.0 - threshold;
    // Probability of each failure count 0..most not yet passed (index `most`: given up).
    let mut open = vec![0.0; most];
    open[0] = 1.0;
    let (mut passed, mut seen) = (0.0, 0usize);
    for (k, &n) in looks.iter().enumerate() {
        let m = n.saturating_sub(seen);
        seen = seen.max(n);
        // Binomial(m, q) probabilities of 0..most new failures, by recurrence.
        let mut pmf = vec![0.0; most];
        pmf[0] = threshold.powi(i32::try_from(m).unwrap_or(i32::MAX));
        for j in 1..most {
            let ratio = (m as f64 - (j - 1) as f64).max(0.0) / j as f64 * q / threshold;
            pmf[j] = pmf[j - 1] * ratio;
        }
        let mut next = vec![0.0; most];
        for (f, p) in open.iter().enumerate() {
            for (j, pj) in pmf.iter().enumerate().take(most - f) {
                next[f + j] += p * pj;
            }
        }
        passed += next[..=k].iter().sum::<f64>();
        next[..=k].iter_mut().for_each(|p| *p = 0.0);
        open = next;
    }
    passed
}

/// A deterministic evaluation and its lower bound: what justified a stop, or what the
/// shipped weights were judged on.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Evidence {
    pub successes: usize,
    pub episodes: usize,
    pub lower_bound: f64,
}

/// Why a rule did not stop.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum Refusal {
    #[error(
        "{episodes} episodes cannot support {threshold} at {confidence} confidence even \
         with no failure: at least {needed} are needed"
    )]
    TooFewEpisodes {
        episodes: usize,
        needed: usize,
        threshold: f64,
        confidence: f64,
    },
    #[error(
        "{successes}/{episodes}: lower bound {lower_bound:.4} is below {threshold}; with \
         {failures} failures, {needed} episodes would be needed"
    )]
    BelowThreshold {
        successes: usize,
        episodes: usize,
        failures: usize,
        lower_bound: f64,
        threshold: f64,
        needed: usize,
    },
    #[error(transparent)]
    Invalid(#[from] StoppingError),
}

/// An evaluation judged by a rule: its evidence and whether the rule stops on it.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Verdict {
    pub evidence: Evidence,
    pub stops: bool,
}

impl Verdict {
    /// This verdict as it counts when a pass must also clear a second rule (a gate), and
    /// the gate's verdict when it ran: a pass is kept only if `gate`, run only on a pass,
    /// stops too; a refusal by the gate keeps this evidence but does not stop.
    ///
    /// # Errors
    /// Whatever `gate` fails with.
    pub fn gated_by<E>(
        self,
        gate: impl FnOnce() -> Result<Verdict, E>,
    ) -> Result<(Verdict, Option<Verdict>), E> {
        match self.stops {
            true => {
                let gate = gate()?;
                let verdict = Verdict {
                    stops: gate.stops,
                    ..self
                };
                Ok((verdict, Some(gate)))
            }
            false => Ok((self, None)),
        }
    }
}

/// A periodic evaluation under a rule whose passes are confirmed: the verdict on the
/// stopping episodes, and the confirmation's when the screen passed and one ran.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Judged {
    pub screen: Verdict,
    pub confirmation: Option<Verdict>,
    /// The knock gate's verdict on the knocked stopping episodes, when the screen passed
    /// and one ran ([`crate::a3c::A3cConfig::knock_gate`]).
    pub gate: Option<Verdict>,
}

impl Judged {
    /// A verdict that needs no confirmation.
    pub fn unconfirmed(screen: Verdict) -> Judged {
        Judged {
            screen,
            confirmation: None,
            gate: None,
        }
    }

    /// The verdict that counts: the confirmation's when one ran.
    pub fn verdict(&self) -> Verdict {
        self.confirmation.unwrap_or(self.screen)
    }
}

impl Evidence {
    /// The evidence's success rate.
    pub fn rate(&self) -> f64 {
        self.successes as f64 / self.episodes.max(1) as f64
    }

    /// Whether `rate` (measured on other episodes) lies in this evidence's two-sided 95 %
    /// Wilson interval: the test that a fresh evaluation agrees with what a stage stopped
    /// on.
    pub fn admits(&self, rate: f64) -> bool {
        // The interval's ends are rounded (an all-success evaluation's upper end can come
        // out a hair under 1): compare with a tolerance far below any rate's resolution.
        const ROUNDING: f64 = 1e-9;
        let [lo, hi] = crate::stats::wilson95(self.successes, self.episodes);
        (lo - ROUNDING..=hi + ROUNDING).contains(&rate)
    }
}

impl StoppingRule {
    /// # Errors
    /// [`StoppingError`] for a threshold or confidence outside (0, 1).
    pub fn new(threshold: f64, confidence: f64) -> Result<StoppingRule, StoppingError> {
        if !(threshold > 0.0 && threshold < 1.0) {
            return Err(StoppingError::Threshold(threshold));
        }
        if !(confidence > 0.0 && confidence < 1.0) {
            return Err(StoppingError::Confidence(confidence));
        }
        Ok(StoppingRule {
            threshold,
            confidence,
            max_failures: 0,
        })
    }

    /// A sequential rule: one evaluation may pass with up to `max_failures` failures,
    /// looking once for each count ([`StoppingRule::looks`]).
    ///
    /// # Errors
    /// As [`StoppingRule::new`].
    pub fn sequential(
        threshold: f64,
        confidence: f64,
        max_failures: usize,
    ) -> Result<StoppingRule, StoppingError> {
        Ok(StoppingRule {
            max_failures,
            ..StoppingRule::new(threshold, confidence)?
        })
    }

    /// The confidence of each look: the largest (at most `confidence`) whose plan errs at
    /// most 1 − `confidence` over all looks ([`plan_error`]). With no failure allowed
    /// there is one look, at `confidence`.
    ///
    /// # Errors
    /// [`StoppingError::Unreachable`] for a threshold too close to 1.
    pub fn look_confidence(&self) -> Result<f64, StoppingError> {
        let alpha = 1.0 - self.confidence;
        let errs = |a: f64| -> Result<bool, StoppingError> {
            Ok(plan_error(self.threshold, &self.looks_at(1.0 - a)?) > alpha)
        };
        if !errs(alpha)? {
            return Ok(self.confidence);
        }
        // Bonferroni over the looks never errs more: bisect between it and `alpha`.
        let (mut lo, mut hi) = (alpha / (self.max_failures + 1) as f64, alpha);
        for _ in 0..40 {
            let mid = 0.5 * (lo + hi);
            match errs(mid)? {
                true => hi = mid,
                false => lo = mid,
            }
        }
        Ok(1.0 - lo)
    }

    /// After how many episodes an evaluation looks: the smallest evaluation that passes
    /// with 0, 1, … `max_failures` failures, at [`StoppingRule::look_confidence`].
    ///
    /// # Errors
    /// As [`StoppingRule::look_confidence`].
    pub fn looks(&self) -> Result<Vec<usize>, StoppingError> {
        self.looks_at(self.look_confidence()?)
    }

    fn looks_at(&self, confidence: f64) -> Result<Vec<usize>, StoppingError> {
        (0..=self.max_failures)
            .map(|failures| min_episodes(self.threshold, failures, confidence))
            .collect()
    }

    /// A rule to be checked up to `looks` times in one training run, with the overall
    /// chance of stopping on a rate below `threshold` kept at 1 − `confidence`
    /// (Bonferroni: each check at 1 − (1 − confidence) / looks).
    ///
    /// # Errors
    /// [`StoppingError`] as for [`StoppingRule::new`], or `looks == 0`.
    pub fn for_looks(
        threshold: f64,
        confidence: f64,
        looks: usize,
    ) -> Result<StoppingRule, StoppingError> {
        if looks == 0 {
            return Err(StoppingError::NoLooks);
        }
        StoppingRule::new(threshold, confidence)?;
        StoppingRule::new(threshold, 1.0 - (1.0 - confidence) / looks as f64)
    }

    /// The rule of confirmation `k` (from 0) of a pass of this rule: the same threshold,
    /// at the error 2^-(k+1) of this rule's, so that all confirmations of a run together
    /// err at most as often as one check of this rule.
    ///
    /// # Errors
    /// [`StoppingError::Confidence`] when `k` is so large that the confidence rounds to 1.
    pub fn confirmation(&self, k: usize) -> Result<StoppingRule, StoppingError> {
        let halvings = i32::try_from(k + 1).unwrap_or(i32::MAX);
        let alpha = (1.0 - self.confidence) * 0.5f64.powi(halvings);
        StoppingRule::sequential(self.threshold, 1.0 - alpha, self.max_failures)
    }

    /// Confirmation `k`'s episodes: the most its evaluation can take (its last look), and
    /// where it starts when confirmations take consecutive blocks of episodes from `first`.
    ///
    /// # Errors
    /// As [`StoppingRule::confirmation`], or a threshold too close to 1.
    pub fn confirmation_episodes(
        &self,
        first: usize,
        k: usize,
    ) -> Result<(usize, usize), StoppingError> {
        let mut offset = first;
        for j in 0..k {
            offset += self.confirmation(j)?.block_episodes()?;
        }
        Ok((offset, self.confirmation(k)?.block_episodes()?))
    }

    /// The smallest evaluation that can support the threshold (every episode a success).
    ///
    /// # Errors
    /// [`StoppingError::Unreachable`] for a threshold too close to 1.
    pub fn min_episodes(&self) -> Result<usize, StoppingError> {
        Ok(self.looks()?[0])
    }

    /// The most episodes one evaluation under the rule can take: its last look.
    ///
    /// # Errors
    /// [`StoppingError::Unreachable`] for a threshold too close to 1.
    pub fn block_episodes(&self) -> Result<usize, StoppingError> {
        Ok(self.looks()?.last().copied().unwrap_or(0))
    }

    /// `successes` of `episodes` judged: the evidence (always) and whether it stops.
    ///
    /// # Errors
    /// [`StoppingError`] for `successes > episodes`.
    pub fn judge(&self, successes: usize, episodes: usize) -> Result<Verdict, StoppingError> {
        let (evidence, stops) = match self.check(successes, episodes) {
            Ok(evidence) => (evidence, true),
            Err(Refusal::Invalid(e)) => return Err(e),
            Err(_) => {
                let confidence = self.look_confidence()?;
                let lower_bound = clopper_pearson_lower(successes, episodes, confidence)?;
                let evidence = Evidence {
                    successes,
                    episodes,
                    lower_bound,
                };
                (evidence, false)
            }
        };
        Ok(Verdict { evidence, stops })
    }

    /// Stop (with the evidence) or refuse (with the reason) on `successes` of `episodes`
    /// deterministic evaluation episodes, judged at the per-look confidence: an
    /// evaluation that stops at a look ([`StoppingRule::looks`]) passes exactly when it
    /// has at most that look's failures (and a whole block, at most the allowance).
    ///
    /// # Errors
    /// [`Refusal::TooFewEpisodes`] when the evaluation is too small to support the
    /// threshold even without a failure, [`Refusal::BelowThreshold`] when its failures
    /// keep the lower bound under the threshold,
    /// [`Refusal::Invalid`] for `successes > episodes`.
    pub fn check(&self, successes: usize, episodes: usize) -> Result<Evidence, Refusal> {
        let confidence = self.look_confidence()?;
        let lower_bound = clopper_pearson_lower(successes, episodes, confidence)?;
        let needed = min_episodes(self.threshold, 0, confidence)?;
        if episodes < needed {
            return Err(Refusal::TooFewEpisodes {
                episodes,
                needed,
                threshold: self.threshold,
                confidence,
            });
        }
        let failures = episodes - successes;
        if lower_bound < self.threshold {
            return Err(Refusal::BelowThreshold {
                successes,
                episodes,
                failures,
                lower_bound,
                threshold: self.threshold,
                needed: min_episodes(self.threshold, failures, confidence)?,
            });
        }
        Ok(Evidence {
            successes,
            episodes,
            lower_bound,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn verdict(successes: usize, episodes: usize, threshold: f64) -> Verdict {
        StoppingRule::new(threshold, 0.95)
            .and_then(|rule| rule.judge(successes, episodes))
            .expect("a valid rule")
    }

    #[test]
    fn a_gated_pass_stops_only_when_the_gate_passes_and_a_refusal_never_runs_it() {
        let pass = verdict(300, 300, 0.99);
        let refusal = verdict(290, 300, 0.99);
        assert!(pass.stops && !refusal.stops);
        let gate_pass = verdict(296, 300, 0.95);
        let gate_refusal = verdict(280, 300, 0.95);
        assert!(gate_pass.stops && !gate_refusal.stops);

        let (kept, gate) = pass
            .gated_by(|| Ok::<_, StoppingError>(gate_refusal))
            .expect("gate");
        assert!(!kept.stops, "a pass the gate refuses does not stop");
        assert_eq!(kept.evidence, pass.evidence, "but keeps its own evidence");
        assert_eq!(gate, Some(gate_refusal), "and reports the gate's");
        let stops = pass
            .gated_by(|| Ok::<_, StoppingError>(gate_pass))
            .expect("gate");
        assert_eq!(stops, (pass, Some(gate_pass)));
        let mut ran = false;
        let refused = refusal
            .gated_by(|| {
                ran = true;
                Ok::<_, StoppingError>(gate_pass)
            })
            .expect("gate");
        assert_eq!(refused, (refusal, None));
        assert!(!ran, "the gate runs only on a pass");
        let failing = pass.gated_by(|| Err("simulator"));
        assert_eq!(failing, Err("simulator"));
    }

    #[test]
    fn one_look_is_the_one_sided_bound_and_its_plan_errs_as_stated() {
        let rule = StoppingRule::new(0.99, 0.95).expect("rule");
        assert_eq!(rule.look_confidence(), Ok(0.95));
        assert_eq!(rule.looks(), Ok(vec![299]));
        let err = plan_error(0.99, &[299]);
        assert!((err - 0.99f64.powi(299)).abs() < 1e-12, "{err}");
    }

    #[test]
    fn a_sequential_plan_errs_at_most_as_stated_and_passes_a_good_policy_more_often() {
        let one = StoppingRule::new(0.99, 0.95).expect("rule");
        let three = StoppingRule::sequential(0.99, 0.95, 3).expect("rule");
        let looks = three.looks().expect("looks");
        assert_eq!(looks.len(), 4);
        assert!(looks.windows(2).all(|w| w[0] < w[1]), "{looks:?}");
        let confidence = three.look_confidence().expect("confidence");
        assert!(
            confidence > 0.95 && confidence < 1.0 - 0.05 / 4.0,
            "{confidence}"
        );
        let err = plan_error(0.99, &looks);
        assert!(
            err <= 0.05 && err > 0.045,
            "exact, not merely bounded: {err}"
        );
        // Each look passes exactly at its failures and not one more.
        for (k, &n) in looks.iter().enumerate() {
            assert!(three.judge(n - k, n).expect("judge").stops, "look {k}");
            assert!(!three.judge(n - k - 1, n).expect("judge").stops, "look {k}");
            assert!(
                !three.judge(n - 1 - k, n - 1).expect("judge").stops,
                "look {k}"
            );
        }
        let block = three.block_episodes().expect("block");
        assert!(
            !three.judge(block - 4, block).expect("judge").stops,
            "over the allowance"
        );
        // Monte Carlo with a seeded generator: at the threshold the plan passes about as
        // often as computed, and a 99.8 % policy passes far more often than one look lets it.
        let passes = |rule: &StoppingRule, p: f64| -> f64 {
            use rand::{Rng, SeedableRng};
            let looks = rule.looks().expect("looks");
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
            let trials = 4000;
            let passed = (0..trials)
                .filter(|_| {
                    let mut failures = 0;
                    let mut n = 0;
                    looks.iter().enumerate().any(|(k, &look)| {
                        while n < look {
                            failures += usize::from(!rng.random_bool(p));
                            n += 1;
                        }
                        failures <= k
                    })
                })
                .count();
            passed as f64 / trials as f64
        };
        let at_threshold = passes(&three, 0.99);
        assert!(
            (at_threshold - err).abs() < 0.015,
            "{at_threshold} vs {err}"
        );
        let (good_one, good_three) = (passes(&one, 0.998), passes(&three, 0.998));
        assert!(
            good_one < 0.6 && good_three > 0.88,
            "{good_one} {good_three}"
        );
        // Confirmations halve the error and keep the allowance.
        let confirm = three.confirmation(0).expect("confirmation");
        assert_eq!(confirm.max_failures, 3);
        assert!(plan_error(0.99, &confirm.looks().expect("looks")) <= 0.025);
    }
}
