//! The stopping rule's statistics against values computed independently.
//!
//! Reference values come from mpmath (40 digits), the one-sided Clopper–Pearson lower bound
//! being the (1 − c) quantile of Beta(x, n − x + 1), e.g. for 99 of 100 at 95 %:
//! `python3 -c "import mpmath as m; print(m.findroot(lambda p:
//! m.betainc(99,2,0,p,regularized=True)-0.05, 0.95))"` → 0.953440188546461.
//! Minimum episode counts: the smallest n (bisection over n) whose bound with k failures,
//! computed the same way, reaches the threshold.

use trainer::stopping::{
    Refusal, StoppingError, StoppingRule, clopper_pearson_lower, min_episodes,
};

#[test]
fn lower_bounds_match_the_beta_quantiles() {
    for (x, n, c, expected) in [
        (99, 100, 0.95, 0.953_440_188_546),
        (100, 100, 0.95, 0.970_486_950_393),
        (990, 1000, 0.95, 0.983_096_824_879),
        (1000, 1000, 0.95, 0.997_008_750_455),
        (96, 100, 0.95, 0.910_803_749_841),
        (5, 10, 0.9, 0.267_318_098_687),
        (299, 299, 0.95, 0.990_030_853_207),
        (298, 298, 0.95, 0.989_997_567_562),
        (471, 472, 0.95, 0.989_989_211_791),
        (472, 473, 0.95, 0.990_010_292_526),
    ] {
        let got = clopper_pearson_lower(x, n, c).expect("valid");
        assert!(
            (got - expected).abs() < 1e-9,
            "{x}/{n} at {c}: {got} against {expected}"
        );
    }
    assert_eq!(clopper_pearson_lower(0, 50, 0.95), Ok(0.0));
}

#[test]
fn minimum_evaluations_match_the_reference() {
    for (threshold, failures, confidence, expected) in [
        (0.99, 0, 0.95, 299),
        (0.99, 1, 0.95, 473),
        (0.99, 5, 0.95, 1049),
        (0.99, 10, 0.95, 1693),
        (0.995, 0, 0.95, 598),
        (0.97, 3, 0.99, 332),
        (0.99, 0, 0.99, 459),
        (0.99, 0, 0.995, 528),
    ] {
        assert_eq!(
            min_episodes(threshold, failures, confidence),
            Ok(expected),
            "{threshold} with {failures} failures at {confidence}"
        );
    }
}

#[test]
fn the_rule_refuses_evaluations_too_small_for_its_threshold() {
    let rule = StoppingRule::new(0.99, 0.95).expect("valid rule");
    // The choreographer's old rule stopped on this: 99/100 cannot support 99 %.
    for (successes, episodes) in [(99, 100), (100, 100), (298, 298)] {
        match rule.check(successes, episodes) {
            Err(Refusal::TooFewEpisodes { needed, .. }) => assert_eq!(needed, 299),
            other => panic!("{successes}/{episodes}: {other:?}"),
        }
    }
    let evidence = rule.check(299, 299).expect("299/299 supports 99 %");
    assert!(evidence.lower_bound >= 0.99 && evidence.lower_bound < 0.9901);
    // Enough episodes, but one failure too many for them.
    match rule.check(471, 472) {
        Err(Refusal::BelowThreshold {
            failures,
            needed,
            lower_bound,
            ..
        }) => {
            assert_eq!((failures, needed), (1, 473));
            assert!(lower_bound < 0.99);
        }
        other => panic!("471/472: {other:?}"),
    }
    assert!(rule.check(472, 473).is_ok());
    // 99.0 % measured on 1,000 episodes is not evidence of 99 %.
    match rule.check(990, 1000) {
        Err(Refusal::BelowThreshold { needed, .. }) => assert_eq!(needed, 1693),
        other => panic!("990/1000: {other:?}"),
    }
}

#[test]
fn repeated_looks_raise_the_bar() {
    let once = StoppingRule::new(0.99, 0.95).expect("valid");
    let ten = StoppingRule::for_looks(0.99, 0.95, 10).expect("valid");
    assert!((ten.confidence - 0.995).abs() < 1e-12);
    assert_eq!(once.min_episodes(), Ok(299));
    assert_eq!(ten.min_episodes(), Ok(528));
    assert!(once.check(300, 300).is_ok());
    assert!(matches!(
        ten.check(300, 300),
        Err(Refusal::TooFewEpisodes { needed: 528, .. })
    ));
}

#[test]
fn invalid_inputs_are_refused_with_their_reason() {
    assert_eq!(
        StoppingRule::new(1.0, 0.95),
        Err(StoppingError::Threshold(1.0))
    );
    assert_eq!(
        StoppingRule::new(0.99, 0.0),
        Err(StoppingError::Confidence(0.0))
    );
    assert_eq!(
        StoppingRule::for_looks(0.99, 0.95, 0),
        Err(StoppingError::NoLooks)
    );
    let rule = StoppingRule::new(0.99, 0.95).expect("valid");
    assert!(matches!(
        rule.check(11, 10),
        Err(Refusal::Invalid(StoppingError::Count { .. }))
    ));
}

/// ln C(n, x) + x ln p + (n − x) ln(1 − p).
fn ln_binomial_pmf(n: usize, x: usize, p: f64) -> f64 {
    let ln_choose: f64 = (0..x)
        .map(|i| ((n - i) as f64).ln() - ((i + 1) as f64).ln())
        .sum();
    ln_choose + x as f64 * p.ln() + (n - x) as f64 * (1.0 - p).ln()
}

/// The bound's promise, computed exactly over every outcome: at the true rate p the chance
/// that an evaluation's lower bound lies above p is at most 1 − confidence.
#[test]
fn the_bound_overstates_the_rate_no_more_often_than_promised() {
    let (n, confidence) = (300, 0.95);
    let bounds: Vec<f64> = (0..=n)
        .map(|x| clopper_pearson_lower(x, n, confidence).expect("valid"))
        .collect();
    for p in [0.5, 0.9, 0.95, 0.97, 0.98, 0.99, 0.995, 0.999] {
        let miss: f64 = (0..=n)
            .filter(|&x| bounds[x] > p)
            .map(|x| ln_binomial_pmf(n, x, p).exp())
            .sum();
        assert!(
            miss <= 1.0 - confidence + 1e-12,
            "true rate {p}: bound above it with probability {miss}"
        );
    }
    // And it is not vacuous: near the threshold it uses most of its error budget.
    let p = 0.9;
    let miss: f64 = (0..=n)
        .filter(|&x| bounds[x] > p)
        .map(|x| ln_binomial_pmf(n, x, p).exp())
        .sum();
    assert!(miss > 0.02, "{miss}");
}

#[test]
fn a_sequential_evaluation_looks_where_each_allowed_failure_first_passes() {
    // One look: 299 clean episodes support 99 % at 95 %; one failure needs 473.
    assert_eq!(min_episodes(0.99, 0, 0.95), Ok(299));
    assert_eq!(min_episodes(0.99, 1, 0.95), Ok(473));
    assert_eq!(
        StoppingRule::new(0.99, 0.95).and_then(|r| r.looks()),
        Ok(vec![299])
    );
    // Three failures allowed (the default): four looks at a per-look confidence of about
    // 97.8 %, whose plan errs 5 % in all (computed independently with SciPy's beta
    // quantiles: 381, 571, 738, 894).
    let rule = StoppingRule::sequential(0.99, 0.95, 3).expect("valid rule");
    assert_eq!(rule.looks(), Ok(vec![381, 571, 738, 894]));
    assert_eq!(rule.min_episodes(), Ok(381));
    assert_eq!(rule.block_episodes(), Ok(894));
    // The heads' rule: 99.5 % at 95 % (SciPy: 764, 1145, 1478, 1790).
    let heads = trainer::bc::BcConfig::default()
        .heads_rule()
        .expect("heads rule");
    assert_eq!(heads.looks(), Ok(vec![764, 1145, 1478, 1790]));
}

#[test]
fn a_verdict_keeps_its_evidence_whether_or_not_it_stops() {
    let rule = StoppingRule::new(0.99, 0.95).expect("valid rule");
    let pass = rule.judge(300, 300).expect("valid counts");
    assert!(pass.stops);
    assert_eq!(
        (pass.evidence.successes, pass.evidence.episodes),
        (300, 300)
    );
    let refused = rule.judge(99, 100).expect("valid counts");
    assert!(!refused.stops, "99/100 cannot support 99 %");
    assert!((refused.evidence.lower_bound - 0.953_440_188_546).abs() < 1e-9);
    assert!(matches!(rule.judge(5, 4), Err(StoppingError::Count { .. })));
    // The final evaluation agrees with 300/300 (Wilson 95 %: 98.7–100 %) at 99.5 %, not
    // at 98 %.
    assert!(pass.evidence.admits(0.995));
    assert!(
        pass.evidence.admits(1.0),
        "an all-success evaluation admits 100 %"
    );
    assert!(!pass.evidence.admits(0.98));
}

#[test]
fn confirmations_spend_half_of_what_is_left_on_fresh_consecutive_blocks() {
    let rule = StoppingRule::new(0.99, 0.95).expect("valid rule");
    let mut spent = 0.0;
    let mut next = 10_300;
    for k in 0..12 {
        let confirmation = rule.confirmation(k).expect("valid");
        let alpha = 1.0 - confirmation.confidence;
        assert!((alpha - 0.05 / f64::from(1u32 << (k + 1))).abs() < 1e-15);
        spent += alpha;
        // With no failure allowed, n clean episodes support 99 % when 0.99^n ≤ alpha.
        let clean = (alpha.ln() / 0.99f64.ln()).ceil() as usize;
        let (offset, episodes) = rule.confirmation_episodes(10_300, k).expect("valid");
        assert_eq!(episodes, clean, "confirmation {k}");
        assert_eq!(
            offset, next,
            "confirmation {k} starts where the last one ended"
        );
        assert!(confirmation.check(episodes, episodes).is_ok());
        assert!(confirmation.check(episodes - 1, episodes).is_err());
        next += episodes;
    }
    // However many confirmations a run needs, together they err less than one check.
    assert!(spent < 0.05);
    assert_eq!(rule.confirmation_episodes(0, 0), Ok((0, 368)));
    // The first confirmation asks more of a pass than the stopping episodes did (300/300).
    assert!(
        rule.confirmation(0)
            .expect("valid")
            .check(300, 300)
            .is_err()
    );
}
