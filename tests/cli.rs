//! The `fit` and `evaluate` commands as a user runs them: real files, the real binary.

use std::path::Path;
use std::process::{Command, Output};

fn handover(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_handover"))
        .args(args)
        .output()
        .expect("the binary runs")
}

fn synth(dir: &Path, name: &str, seed: &str, conditions: &str, trajectories: &str) -> String {
    let path = dir.join(name).to_string_lossy().into_owned();
    let out = handover(&[
        "synth",
        "--out",
        &path,
        "--seed",
        seed,
        "--conditions",
        conditions,
        "--trajectories",
        trajectories,
        "--rate",
        "60",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    path
}

const SMALL_FIT: [&str; 4] = ["--max-points", "150", "--hyper-points", "80"];

#[test]
fn evaluate_prints_every_metric_of_the_report_as_one_json_object() {
    let dir = tempfile::tempdir().unwrap();
    let train = synth(dir.path(), "train.json", "1", "3", "5");
    let test = synth(dir.path(), "test.json", "2", "3", "2");
    let mut args = vec!["evaluate", "--train", &train, "--test", &test, "--json"];
    args.extend(SMALL_FIT);
    let out = handover(&args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    for key in [
        "n_test",
        "accuracy",
        "mean_nomination_fraction",
        "accuracy_at",
        "velocity_rmse_dmag",
        "final_position_error_m",
        "final_rotation_error_deg",
        "final_pose_spread",
        "fit_seconds",
        "classify_us_per_sample",
        "per_condition",
        "settings",
    ] {
        assert!(report.get(key).is_some(), "missing {key} in {report:#}");
    }
    assert_eq!(report["n_test"], 6);
    for f in ["0.2", "0.4", "0.6", "0.8", "1.0"] {
        let a = report["accuracy_at"][f].as_f64().expect("a number");
        assert!((0.0..=1.0).contains(&a));
    }
    assert!(report["final_pose_spread"]["position_m"].as_f64().unwrap() > 0.0);
    assert!(
        report["final_pose_spread"]["rotation_deg"]
            .as_f64()
            .unwrap()
            > 0.0
    );
    assert!(report["classify_us_per_sample"]["median"].as_f64().unwrap() > 0.0);
    assert!(report["fit_seconds"].as_f64().unwrap() > 0.0);
    let per = report["per_condition"].as_array().unwrap();
    assert_eq!(per.len(), 3);
    assert_eq!(per[0]["label"], "b-r");
    assert_eq!(per[0]["n"], 2);
    // A fitted model names a concrete similarity (`auto` resolves to the one chosen).
    let kind = report["settings"]["similarity"]["kind"].as_str().unwrap();
    assert!(
        ["kinematic", "dtw", "nearest", "softmax"].contains(&kind),
        "{kind}"
    );
    assert_eq!(report["settings"]["calibrated"], true);
    assert!(report["settings"]["thresholds"]["theta_nom"].is_number());
}

#[test]
fn a_fitted_model_file_evaluates_like_the_fit_that_wrote_it() {
    let dir = tempfile::tempdir().unwrap();
    let train = synth(dir.path(), "train.json", "3", "2", "4");
    let test = synth(dir.path(), "test.json", "4", "2", "2");
    let model = dir
        .path()
        .join("m/model.json")
        .to_string_lossy()
        .into_owned();
    let mut fit = vec!["fit", "--train", &train, "--out", &model];
    fit.extend(SMALL_FIT);
    let out = handover(&fit);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    let mut direct = vec!["evaluate", "--train", &train, "--test", &test, "--json"];
    direct.extend(SMALL_FIT);
    let from_file = ["evaluate", "--model", &model, "--test", &test, "--json"];
    let a: serde_json::Value = serde_json::from_slice(&handover(&direct).stdout).unwrap();
    let b: serde_json::Value = serde_json::from_slice(&handover(&from_file).stdout).unwrap();
    for key in [
        "accuracy",
        "accuracy_at",
        "mean_nomination_fraction",
        "final_position_error_m",
    ] {
        assert_eq!(a[key], b[key], "{key}");
    }
    assert_eq!(a["settings"]["thresholds"], b["settings"]["thresholds"]);
    assert_eq!(b["fit_seconds"], 0.0);
}

#[test]
fn a_test_label_that_the_training_set_lacks_is_a_clear_error_before_any_fit() {
    let dir = tempfile::tempdir().unwrap();
    let train = synth(dir.path(), "train.json", "5", "2", "3");
    // Conditions 1-3 are b-r, b-u, b-l: the test set has b-l, which training does not.
    let test = synth(dir.path(), "test.json", "6", "3", "2");
    let out = handover(&["evaluate", "--train", &train, "--test", &test]);
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("\"b-l\""), "{stderr}");
    assert!(stderr.contains("/conditions/2/label"), "{stderr}");
    assert!(out.stdout.is_empty());
}

#[test]
fn cross_validation_needs_as_many_trajectories_per_condition_as_folds() {
    let dir = tempfile::tempdir().unwrap();
    let train = synth(dir.path(), "train.json", "7", "2", "3");
    let out = handover(&["evaluate", "--train", &train, "--folds", "5"]);
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("2 to 3 folds"), "{stderr}");
}

#[test]
fn bad_thresholds_are_refused_with_the_parameter_named() {
    let out = handover(&[
        "fit",
        "--train",
        "x.json",
        "--out",
        "y.json",
        "--theta-nom",
        "1.5",
    ]);
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("theta_nom"), "{stderr}");
}

#[test]
fn serve_refuses_weak_tokens_and_auth_reads_without_tokens() {
    let out = handover(&["serve", "--addr", "127.0.0.1:0", "--api-token", "short"]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("shorter than 16 characters"), "{err}");
    assert!(!err.contains("short\""), "the token is not echoed: {err}");
    let out = handover(&["serve", "--addr", "127.0.0.1:0", "--auth-reads"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--auth-reads needs"));
}
