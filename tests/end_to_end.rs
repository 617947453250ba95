//! End to end on synthetic paper-like data: fit on one seeded set, stream a second seeded set
//! sample by sample through the classifier, roll out the nominated GP and predict the final pose.
#![allow(clippy::float_cmp)] // accuracy must be exactly 1

use handover::classify::calibrate::Method;
use handover::dataset::TrainingSet;
use handover::dataset::synth::{SynthOptions, generate};
use handover::evaluate::report::evaluate;
use handover::model::{Model, ModelOptions};

fn synthetic(seed: u64, trajectories: usize) -> TrainingSet {
    let doc = generate(&SynthOptions {
        seed,
        conditions: 10,
        trajectories,
        rate_hz: 240.0,
    });
    TrainingSet::from_doc(doc).expect("the generator's output validates")
}

/// The former calibration, one option away from the default: leave-one-trajectory-out,
/// most accurate then earliest (the default, held-out halves, nominates later on
/// this data: the test below).
#[test]
fn paper_like_handovers_are_named_correctly_before_half_way_and_their_end_is_predicted() {
    let train = synthetic(11, 20);
    let test = synthetic(12, 4);
    let options = ModelOptions {
        calibration_method: Method::LeaveOneOut,
        ..ModelOptions::default()
    };
    let model = Model::fit(&train, "e2e", options, &|_| {}).expect("fits");
    let calibration = model.calibration.as_ref().expect("calibrated by default");
    assert_eq!(calibration.method, Method::LeaveOneOut);
    assert!(calibration.cv_accuracy >= 0.99, "{calibration:?}");

    let report = evaluate(&model, &test, model.options.decision, false).expect("evaluates");
    eprintln!("{}", serde_json::to_string_pretty(&report).unwrap());
    assert_eq!(report.n_test, 40);
    assert_eq!(
        report.accuracy, 1.0,
        "every held-out trajectory named correctly"
    );
    assert!(
        report.mean_nomination_fraction <= 0.5,
        "nominated on average at {:.1} % of the motion",
        100.0 * report.mean_nomination_fraction
    );
    // The rollout from the pose at nomination: far better than assuming the hand stops there.
    let rollout = report
        .rollout_final_position_error_m
        .expect("nominations happened");
    let still = report
        .stand_still_position_error_m
        .expect("nominations happened");
    assert!(
        rollout * 5.0 < still,
        "rollout final position error {rollout:.4} m against {still:.4} m standing still"
    );
    // Refreshed as the motion goes on, the rollout ends within the human spread of final poses.
    let spread = report.final_pose_spread.position_m;
    let refreshed = report.rollout_final_position_error_at["0.8"].expect("nominated by 80 %");
    assert!(
        refreshed < spread,
        "rollout refreshed at 80 %: final position error {refreshed:.4} m against a spread of {spread:.4} m"
    );
    // The predicted final pose (the regression on the observed motion) is within the human
    // spread already at nomination, about half way, and beats the rollout's endpoint.
    let at_nomination = report.final_position_error_m.expect("nominations happened");
    assert!(
        at_nomination < spread,
        "final position error at nomination {at_nomination:.4} m against a spread of {spread:.4} m"
    );
    assert!(
        at_nomination * 5.0 < still && at_nomination < rollout,
        "final position error at nomination {at_nomination:.4} m, rollout {rollout:.4} m, standing still {still:.4} m"
    );
    let refreshed = report.final_position_error_at["0.8"].expect("nominated by 80 %");
    assert!(
        refreshed < spread,
        "refreshed at 80 %: final position error {refreshed:.4} m against a spread of {spread:.4} m"
    );
    let rotation = report
        .final_rotation_error_deg
        .expect("nominations happened");
    let rollout_rotation = report
        .rollout_final_rotation_error_deg
        .expect("nominations happened");
    assert!(
        rotation < rollout_rotation,
        "final rotation error {rotation:.2} deg against the rollout's {rollout_rotation:.2} deg"
    );
}

/// The default calibration (held-out halves, Wilson bound over the plateau, target 0.95) on the
/// same data: every held-out trajectory still named correctly, and every nomination it makes is
/// right; it nominates later than leave-one-out (RESULTS.md, "Choosing the calibration").
#[test]
fn by_default_paper_like_handovers_are_named_correctly_and_every_nomination_is_right() {
    let train = synthetic(11, 20);
    let test = synthetic(12, 4);
    let model = Model::fit(&train, "e2e", ModelOptions::default(), &|_| {}).expect("fits");
    let calibration = model.calibration.as_ref().expect("calibrated by default");
    assert_eq!(calibration.method, Method::HalvesBoundPlateau);
    assert_eq!(calibration.target_precision, Some(0.95));
    let report = evaluate(&model, &test, model.options.decision, false).expect("evaluates");
    assert_eq!(report.n_test, 40);
    assert_eq!(
        report.accuracy, 1.0,
        "every held-out trajectory named correctly"
    );
    assert!(report.nominated_fraction > 0.0, "no nomination at all");
    eprintln!(
        "nominated {:.3}, precision {:.3}, mean nomination {:.3}",
        report.nominated_fraction, report.nomination_precision, report.mean_nomination_fraction
    );
    assert_eq!(report.nomination_precision, 1.0);
    assert!(report.mean_nomination_fraction < 1.0);
}
