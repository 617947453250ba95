//! Each rule on hand-built probability sequences: which fires, at which step, in which order.

use super::*;

fn params() -> DecisionParams {
    DecisionParams {
        warmup: 3,
        theta_elim: 0.05,
        rho_elim: 0.0, // window elimination off unless a test turns it on
        theta_nom: 0.95,
        rho_nom: 1e9, // window nomination off unless a test turns it on
        window: 4,
        sharpness: 1.0,
        revoke_below: 0.0,
    }
}

/// Feeds the same probabilities `steps` times, returns (step, decision) pairs.
fn run(state: &mut RuleState, probs: &[&[f64]]) -> Vec<(usize, Decision)> {
    let mut all = Vec::new();
    for p in probs {
        let mut p = p.to_vec();
        let mut out = Vec::new();
        state.update(&mut p, &mut out);
        all.extend(out.into_iter().map(|d| (state.step(), d)));
    }
    all
}

#[test]
fn absolute_elimination_waits_for_warmup_then_fires() {
    let mut s = RuleState::new(3, params());
    let seq: Vec<&[f64]> = vec![&[0.6, 0.38, 0.02]; 4];
    let got = run(&mut s, &seq);
    assert_eq!(
        got,
        vec![(
            3,
            Decision::Eliminated {
                condition: 2,
                rule: Rule::AbsoluteElimination
            }
        )]
    );
    assert_eq!(s.active(), &[true, true, false]);
}

#[test]
fn the_best_condition_is_never_eliminated() {
    let mut s = RuleState::new(
        3,
        DecisionParams {
            warmup: 1,
            theta_elim: 0.5,
            ..params()
        },
    );
    // Every probability is below theta_elim; the best (index 1) must survive and, being the
    // last one left, is nominated.
    let got = run(&mut s, &[&[0.33, 0.34, 0.33]]);
    assert_eq!(
        got,
        vec![
            (
                1,
                Decision::Eliminated {
                    condition: 0,
                    rule: Rule::AbsoluteElimination
                }
            ),
            (
                1,
                Decision::Eliminated {
                    condition: 2,
                    rule: Rule::AbsoluteElimination
                }
            ),
            (
                1,
                Decision::Nominated {
                    condition: 1,
                    rule: Rule::LastRemaining
                }
            ),
        ]
    );
}

#[test]
fn window_elimination_compares_window_sums_once_the_window_is_full() {
    let p = DecisionParams {
        warmup: 1,
        theta_elim: 0.0,
        rho_elim: 0.5,
        ..params()
    };
    let mut s = RuleState::new(3, p);
    // Condition 2 sits at 0.2 against a best of 0.45: W_2 / W_0 = 0.44 < 0.5 once 4 samples in.
    let seq: Vec<&[f64]> = vec![&[0.45, 0.35, 0.2]; 5];
    let got = run(&mut s, &seq);
    assert_eq!(
        got,
        vec![(
            4,
            Decision::Eliminated {
                condition: 2,
                rule: Rule::WindowElimination
            }
        )]
    );
}

#[test]
fn absolute_nomination_fires_on_the_first_armed_step_above_threshold() {
    let mut s = RuleState::new(2, params());
    let got = run(&mut s, &[&[0.97, 0.03], &[0.97, 0.03], &[0.97, 0.03]]);
    // Step 3: condition 1 (0.03 < 0.05) is eliminated first, then condition 0 is the last one.
    assert_eq!(
        got,
        vec![
            (
                3,
                Decision::Eliminated {
                    condition: 1,
                    rule: Rule::AbsoluteElimination
                }
            ),
            (
                3,
                Decision::Nominated {
                    condition: 0,
                    rule: Rule::LastRemaining
                }
            ),
        ]
    );
    let mut s = RuleState::new(3, params());
    let got = run(
        &mut s,
        &[&[0.2, 0.7, 0.1], &[0.2, 0.7, 0.1], &[0.02, 0.96, 0.02]],
    );
    assert_eq!(
        got.last(),
        Some(&(
            3,
            Decision::Nominated {
                condition: 1,
                rule: Rule::LastRemaining
            }
        ))
    );
    let mut s = RuleState::new(
        3,
        DecisionParams {
            theta_elim: 0.0,
            ..params()
        },
    );
    let got = run(&mut s, &[&[0.96, 0.03, 0.01][..]; 3]);
    assert_eq!(
        got,
        vec![(
            3,
            Decision::Nominated {
                condition: 0,
                rule: Rule::AbsoluteNomination
            }
        )]
    );
}

#[test]
fn eliminations_renormalise_before_nomination_is_tested() {
    // Before renormalisation 0.93 < 0.95; after eliminating the 0.01 condition, 0.93 / 0.99 = 0.939,
    // still below; eliminating both small ones makes it 1.0, but then the rule is LastRemaining.
    // With theta_nom 0.935 the renormalised value (0.9394) nominates by the absolute rule.
    let p = DecisionParams {
        warmup: 1,
        theta_elim: 0.02,
        theta_nom: 0.935,
        ..params()
    };
    let mut s = RuleState::new(3, p);
    let got = run(&mut s, &[&[0.93, 0.06, 0.01]]);
    assert_eq!(
        got,
        vec![
            (
                1,
                Decision::Eliminated {
                    condition: 2,
                    rule: Rule::AbsoluteElimination
                }
            ),
            (
                1,
                Decision::Nominated {
                    condition: 0,
                    rule: Rule::AbsoluteNomination
                }
            ),
        ]
    );
}

#[test]
fn window_nomination_needs_a_full_window_and_the_ratio() {
    let p = DecisionParams {
        warmup: 1,
        theta_elim: 0.0,
        rho_nom: 2.0,
        ..params()
    };
    let mut s = RuleState::new(3, p);
    let seq: Vec<&[f64]> = vec![&[0.6, 0.25, 0.15]; 6];
    let got = run(&mut s, &seq);
    assert_eq!(
        got,
        vec![(
            4,
            Decision::Nominated {
                condition: 0,
                rule: Rule::WindowNomination
            }
        )]
    );
}

#[test]
fn nomination_ends_classification_and_reset_starts_over() {
    let mut s = RuleState::new(
        2,
        DecisionParams {
            theta_elim: 0.0,
            ..params()
        },
    );
    let got = run(&mut s, &[&[0.99, 0.01][..]; 5]);
    assert_eq!(got.len(), 1);
    assert_eq!(s.nominated(), Some(0));
    assert_eq!(s.step(), 3, "no step counted after nomination");
    s.reset();
    assert_eq!((s.step(), s.nominated()), (0, None));
    assert_eq!(s.active(), &[true, true]);
}

#[test]
fn the_integral_answers_before_nomination() {
    let mut s = RuleState::new(
        2,
        DecisionParams {
            warmup: 100,
            ..params()
        },
    );
    run(&mut s, &[&[0.6, 0.4], &[0.3, 0.7], &[0.3, 0.7]]);
    assert_eq!(s.answer(), 1);
    assert!((s.integral()[1] - 1.8).abs() < 1e-12);
}

#[test]
fn overrides_are_validated() {
    let err = DecisionParams::default()
        .with(&DecisionOverrides {
            theta_nom: Some(1.5),
            ..Default::default()
        })
        .unwrap_err();
    assert_eq!(err.field, "theta_nom");
    let ok = DecisionParams::default()
        .with(&DecisionOverrides {
            window: Some(7),
            ..Default::default()
        })
        .unwrap();
    assert_eq!(ok.window, 7);
}

#[test]
fn a_nomination_below_revoke_below_for_a_window_is_revoked_and_may_come_again() {
    let p = DecisionParams {
        warmup: 1,
        theta_elim: 0.0,
        window: 3,
        theta_nom: 0.8,
        revoke_below: 0.3,
        ..params()
    };
    let mut s = RuleState::new(2, p);
    let seq: Vec<&[f64]> = vec![
        &[0.9, 0.1], // 1: nominated 0
        &[0.2, 0.8], // 2: below 1
        &[0.5, 0.5], // 3: back above: the count restarts
        &[0.2, 0.8], // 4, 5, 6: three in a row
        &[0.1, 0.9],
        &[0.2, 0.8],
        &[0.1, 0.9], // 7: nominated 1
    ];
    let got = run(&mut s, &seq);
    assert_eq!(
        got,
        vec![
            (
                1,
                Decision::Nominated {
                    condition: 0,
                    rule: Rule::AbsoluteNomination
                }
            ),
            (
                6,
                Decision::Revoked {
                    condition: 0,
                    rule: Rule::Revocation
                }
            ),
            (
                7,
                Decision::Nominated {
                    condition: 1,
                    rule: Rule::AbsoluteNomination
                }
            ),
        ]
    );
    assert_eq!(s.answer(), 1);
    // With revoke_below 0 (the paper's rule) the first nomination is final.
    let mut paper = RuleState::new(
        2,
        DecisionParams {
            revoke_below: 0.0,
            ..p
        },
    );
    let got = run(&mut paper, &seq);
    assert_eq!(got.len(), 1);
    assert_eq!(paper.answer(), 0);
    assert!(!paper.tracking());
}

#[test]
fn revoke_below_must_be_a_probability_below_one() {
    for bad in [-0.1, 1.0, f64::NAN] {
        let e = DecisionParams::default()
            .with(&DecisionOverrides {
                revoke_below: Some(bad),
                ..DecisionOverrides::default()
            })
            .unwrap_err();
        assert_eq!(e.field, "revoke_below");
    }
}
