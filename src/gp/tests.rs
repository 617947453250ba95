//! Tests against the reference fixture (`tests/fixtures/gp.json`, computed with numpy/scipy)
//! and on real poses (`tests/fixtures/kth-poses.json`).

use approx::assert_relative_eq;
use proptest::prelude::*;
use serde::Deserialize;

use super::cholesky::{cholesky_with_jitter, mean_diagonal};
use super::fit::{ConditionData, condition_data, log_bounds, optimise};
use super::gram::{PairFeatures, gram_matrix};
use super::kernel::{PaperKernel, kernel_for};
use super::lml::{LmlWorkspace, log_marginal_likelihood};
use super::model::ConditionGpDoc;
use super::*;
use crate::dataset::{Condition, TrainingSetDoc, Trajectory};
use crate::geometry::{PackedPose, Pose, make_continuous, velocity_targets};

#[derive(Deserialize)]
struct Sample {
    t: f64,
    position: [f64; 3],
    orientation: [f64; 4],
}

#[derive(Deserialize)]
struct PoseDoc {
    position: [f64; 3],
    orientation: [f64; 4],
}

#[derive(Deserialize)]
struct Params {
    sigma_f: f64,
    length_scale: f64,
    sigma_n: f64,
}

#[derive(Deserialize)]
struct PerOutput {
    lml: f64,
    grad_log_params: [f64; 3],
    jitter: f64,
    optimum_lml: f64,
}

#[derive(Deserialize)]
struct Fixture {
    trajectory: Vec<Sample>,
    targets: Vec<[f64; 6]>,
    params: Params,
    per_output: Vec<PerOutput>,
    test_poses: Vec<PoseDoc>,
    predictive_mean: Vec<[f64; 6]>,
    predictive_latent_variance: Vec<f64>,
}

fn fixture() -> Fixture {
    let text = include_str!("../../tests/fixtures/gp.json");
    serde_json::from_str(text).unwrap()
}

fn trajectory_of(samples: &[Sample], id: &str) -> Trajectory {
    let mut poses: Vec<Pose> = samples
        .iter()
        .map(|s| Pose::from_arrays(s.position, s.orientation))
        .collect();
    let mut q: Vec<_> = poses.iter().map(|p| p.orientation).collect();
    make_continuous(&mut q);
    for (p, q) in poses.iter_mut().zip(q) {
        p.orientation = q;
    }
    Trajectory {
        id: id.to_string(),
        t: samples.iter().map(|s| s.t).collect(),
        poses,
    }
}

fn fixture_condition(f: &Fixture) -> Condition {
    Condition {
        label: "fixture".into(),
        trajectories: vec![trajectory_of(&f.trajectory, "fixture-0")],
    }
}

fn fixture_hyper(f: &Fixture) -> Hyperparameters {
    Hyperparameters {
        sigma_f: f.params.sigma_f,
        length_rot: f.params.length_scale,
        length_pos: f.params.length_scale,
        sigma_n: f.params.sigma_n,
    }
}

fn fixture_data(f: &Fixture) -> ConditionData {
    condition_data("fixture", &fixture_condition(f), false, None).unwrap()
}

fn fixture_gp(f: &Fixture) -> ConditionGp {
    let data = fixture_data(f);
    let doc = ConditionGpDoc {
        label: "fixture".into(),
        kernel: KernelKind::Paper,
        kernel_reason: "test".into(),
        points_used: data.inputs.len(),
        points_total: data.inputs.len(),
        hyper_points: data.inputs.len(),
        jitter: [0.0; 6],
        hyper: [fixture_hyper(f); 6],
        lml: [0.0; 6],
        dt: data.dt,
        options: FitOptions::default(),
        inputs: data.inputs,
        targets: data.targets,
        sparse: None,
    };
    ConditionGp::try_from(doc).unwrap()
}

fn packed(p: &PoseDoc) -> PackedPose {
    Pose::from_arrays(p.position, p.orientation).packed()
}

#[test]
fn velocity_targets_match_the_fixture() {
    let f = fixture();
    let traj = trajectory_of(&f.trajectory, "x");
    let v = velocity_targets(&traj.t, &traj.poses).unwrap();
    assert_eq!(v.values.len(), f.targets.len());
    for (ours, theirs) in v.values.iter().zip(&f.targets) {
        for o in 0..6 {
            assert_relative_eq!(ours[o], theirs[o], max_relative = 1e-9, epsilon = 1e-12);
        }
    }
}

#[test]
fn lml_and_gradient_match_the_fixture_per_output() {
    let f = fixture();
    let data = fixture_data(&f);
    let feats = PairFeatures::new(&PaperKernel, &data.inputs);
    let theta = PaperKernel.log_params(&fixture_hyper(&f));
    let mut ws = LmlWorkspace::new(data.inputs.len());
    for (o, expected) in f.per_output.iter().enumerate() {
        let y: Vec<f64> = data.targets.iter().map(|t| t[o]).collect();
        let v = log_marginal_likelihood(&PaperKernel, &feats, &y, &theta, true, &mut ws).unwrap();
        assert_relative_eq!(v.lml, expected.lml, max_relative = 1e-6);
        assert_relative_eq!(v.jitter, expected.jitter, epsilon = 1e-300);
        for p in 0..3 {
            assert_relative_eq!(v.grad[p], expected.grad_log_params[p], max_relative = 1e-6);
        }
    }
}

#[test]
fn optimiser_reaches_the_scipy_optimum_within_the_same_bounds() {
    let f = fixture();
    let data = fixture_data(&f);
    let feats = PairFeatures::new(&PaperKernel, &data.inputs);
    let opts = FitOptions::default();
    let (lo, hi) = log_bounds(&PaperKernel);
    let mut ws = LmlWorkspace::new(data.inputs.len());
    for (o, expected) in f.per_output.iter().enumerate() {
        let y: Vec<f64> = data.targets.iter().map(|t| t[o]).collect();
        let theta = optimise(&PaperKernel, &feats, &y, &opts).unwrap();
        for p in 0..3 {
            assert!(theta[p] >= lo[p] && theta[p] <= hi[p]);
        }
        let v = log_marginal_likelihood(&PaperKernel, &feats, &y, &theta, false, &mut ws).unwrap();
        assert!(
            v.lml >= expected.optimum_lml - 1e-3,
            "output {o}: {} < scipy's {}",
            v.lml,
            expected.optimum_lml
        );
    }
}

#[test]
fn predictions_match_the_fixture() {
    let f = fixture();
    let gp = fixture_gp(&f);
    for (i, p) in f.test_poses.iter().enumerate() {
        let pred = gp.predict(&packed(p));
        for o in 0..6 {
            assert_relative_eq!(
                pred.mean[o],
                f.predictive_mean[i][o],
                max_relative = 1e-6,
                epsilon = 1e-12
            );
            assert_relative_eq!(
                pred.variance[o],
                f.predictive_latent_variance[i],
                max_relative = 1e-6
            );
        }
    }
    assert_eq!(gp.clipped_variances(), 0);
}

#[test]
fn predict_into_and_the_mean_path_equal_predict() {
    let f = fixture();
    let gp = fixture_gp(&f);
    let mut scratch = gp.scratch();
    let xs: Vec<PackedPose> = f.test_poses.iter().map(packed).collect();
    let batch = gp.predict_batch(&xs);
    for (x, b) in xs.iter().zip(&batch) {
        let p = gp.predict(x);
        let mut q = Prediction::default();
        gp.predict_into(x, &mut scratch, &mut q);
        let mut mean = [0.0; 6];
        gp.predict_mean_into(x, &mut scratch, &mut mean);
        assert_eq!(p, q);
        assert_eq!(&p, b);
        for (m, pm) in mean.iter().zip(&p.mean) {
            assert_relative_eq!(*m, *pm, max_relative = 1e-12, epsilon = 1e-15);
        }
    }
}

#[test]
fn a_model_survives_a_json_round_trip() {
    let f = fixture();
    let gp = fixture_gp(&f);
    let json = serde_json::to_string(&gp).unwrap();
    assert!(json.len() < 40_000, "no n^2 matrices in JSON");
    let back: ConditionGp = serde_json::from_str(&json).unwrap();
    for p in &f.test_poses {
        assert_eq!(gp.predict(&packed(p)), back.predict(&packed(p)));
    }
    let bad = json.replace("\"kernel\":\"paper\"", "\"kernel\":\"auto\"");
    assert!(serde_json::from_str::<ConditionGp>(&bad).is_err());
}

#[test]
fn fitting_the_fixture_condition_reaches_the_optimum_and_records_everything() {
    let f = fixture();
    let opts = FitOptions {
        kernel: KernelKind::Paper,
        ..FitOptions::default()
    };
    let gp = fit_condition("fixture", &fixture_condition(&f), &opts).unwrap();
    assert_eq!(gp.kernel, KernelKind::Paper);
    assert_eq!(gp.points_used, 60);
    assert_eq!(gp.points_total, 60);
    assert_relative_eq!(gp.dt, 1.0 / 60.0, max_relative = 1e-9);
    for (o, expected) in f.per_output.iter().enumerate() {
        assert!(gp.lml[o] >= expected.optimum_lml - 1e-3);
        assert_relative_eq!(gp.hyper[o].length_rot, gp.hyper[o].length_pos);
    }
    let c = gp.classifier_hyper();
    let gm = (gp.hyper.iter().map(|h| h.sigma_f.ln()).sum::<f64>() / 6.0).exp();
    assert_relative_eq!(c.sigma_f, gm, max_relative = 1e-12);
}

/// 200 real poses (two KTH handover trajectories, every 8th sample).
fn kth_condition() -> Condition {
    let text = include_str!("../../tests/fixtures/kth-poses.json");
    let doc: TrainingSetDoc = serde_json::from_str(text).unwrap();
    let c = &doc.conditions[0];
    Condition {
        label: c.label.clone(),
        trajectories: c
            .trajectories
            .iter()
            .map(|t| {
                let samples: Vec<Sample> = t
                    .samples
                    .iter()
                    .map(|s| Sample {
                        t: s.t,
                        position: s.position,
                        orientation: s.orientation,
                    })
                    .collect();
                trajectory_of(&samples, t.id.as_deref().unwrap_or("?"))
            })
            .collect(),
    }
}

fn eigenvalues(k: &faer::Mat<f64>) -> Vec<f64> {
    k.self_adjoint_eigenvalues(faer::Side::Lower).unwrap()
}

fn kth_hyper(l: f64, sigma_n: f64) -> Hyperparameters {
    Hyperparameters {
        sigma_f: 1.0,
        length_rot: l,
        length_pos: l,
        sigma_n,
    }
}

// Measured on the 200 KTH poses (every 8th sample of two trajectories), sigma_f = 1,
// no noise: the paper Gram matrix has 17 (l = 0.05) to 98 (l = 1) negative eigenvalues, the
// smallest between -0.05 and -0.17 against a largest of 19 to 163; product and chordal are
// positive definite (smallest eigenvalue 1e-18 to 1e-6, positive).
#[test]
fn the_paper_gram_matrix_of_real_poses_is_indefinite_beyond_any_jitter() {
    let data = condition_data("normal", &kth_condition(), false, None).unwrap();
    assert_eq!(data.inputs.len(), 200);
    for l in [0.05, 0.1, 0.3, 1.0] {
        let k = gram_matrix(&PaperKernel, &kth_hyper(l, 0.0), &data.inputs, 0.0);
        let ev = eigenvalues(&k);
        let negative = ev.iter().filter(|e| **e < 0.0).count();
        assert!(negative >= 10, "l = {l}: {negative} negative eigenvalues");
        assert!(ev[0] < -0.02, "l = {l}: smallest eigenvalue {}", ev[0]);
        // The largest jitter is 1e-2 x mean diag = 1e-2: far too small.
        let e = cholesky_with_jitter(k.as_ref(), faer::Par::Seq).unwrap_err();
        assert!(e.smallest_pivot < 0.0);
        assert_relative_eq!(e.largest_jitter, 1e-2, max_relative = 1e-12);
    }
}

#[test]
fn noise_close_to_the_negative_eigenvalue_is_rescued_by_the_largest_jitter() {
    // l = 0.3: smallest eigenvalue -0.1418. sigma_n^2 = 0.14 leaves -0.0018, which
    // 1e-3 x mean diag (0.00114) cannot fix and 1e-2 x mean diag (0.0114) can.
    let data = condition_data("normal", &kth_condition(), false, None).unwrap();
    let h = kth_hyper(0.3, 0.14f64.sqrt());
    let k = gram_matrix(&PaperKernel, &h, &data.inputs, 0.14);
    let f = cholesky_with_jitter(k.as_ref(), faer::Par::Seq).unwrap();
    assert_eq!(f.exponent, Some(-2));
    assert_relative_eq!(
        f.jitter,
        0.01 * mean_diagonal(k.as_ref()),
        max_relative = 1e-12
    );
}

#[test]
fn product_and_chordal_gram_matrices_of_real_poses_factor_without_jitter() {
    let data = condition_data("normal", &kth_condition(), false, None).unwrap();
    for kind in [KernelKind::Product, KernelKind::Chordal] {
        for l in [0.05, 0.1, 0.3, 0.5] {
            let k = gram_matrix(
                kernel_for(kind).unwrap(),
                &kth_hyper(l, 0.0),
                &data.inputs,
                0.0,
            );
            assert!(eigenvalues(&k)[0] > -1e-12, "{kind:?} l = {l}");
            let f = cholesky_with_jitter(k.as_ref(), faer::Par::Seq).unwrap();
            assert_eq!(f.exponent, None, "{kind:?} l = {l}");
        }
    }
}

#[test]
fn auto_falls_back_to_product_on_real_poses_and_says_why() {
    let c = kth_condition();
    let opts = FitOptions::default();
    assert_eq!(opts.kernel, KernelKind::Auto);
    let gp = fit_condition("normal", &c, &opts).unwrap();
    assert_eq!(gp.kernel, KernelKind::Product);
    assert!(
        gp.kernel_reason.contains("did not factor"),
        "{}",
        gp.kernel_reason
    );
    assert!(gp.jitter.iter().all(|j| *j == 0.0));
    assert!(gp.lml.iter().all(|l| l.is_finite()));
    // Asking for the paper kernel explicitly is a typed error naming the output.
    let paper = FitOptions {
        kernel: KernelKind::Paper,
        ..FitOptions::default()
    };
    match fit_condition("normal", &c, &paper) {
        Err(GpError::NotPositiveDefinite {
            condition,
            smallest_pivot,
            largest_jitter,
            ..
        }) => {
            assert_eq!(condition, "normal");
            assert!(smallest_pivot <= 0.0);
            assert!(largest_jitter > 0.0);
        }
        other => panic!("expected NotPositiveDefinite, got {other:?}"),
    }
}

#[test]
fn fit_conditions_reports_monotone_progress_to_one() {
    let f = fixture();
    let set = crate::dataset::TrainingSet {
        name: "two".into(),
        conditions: vec![
            fixture_condition(&f),
            Condition {
                label: "again".into(),
                ..fixture_condition(&f)
            },
        ],
    };
    let seen = std::sync::Mutex::new(Vec::new());
    let opts = FitOptions {
        kernel: KernelKind::Chordal,
        ..FitOptions::default()
    };
    let models = fit_conditions(&set, &opts, &|p| seen.lock().unwrap().push(p)).unwrap();
    assert_eq!(models.len(), 2);
    assert_eq!(models[1].label, "again");
    let seen = seen.into_inner().unwrap();
    assert!(seen.windows(2).all(|w| w[0] <= w[1]));
    assert_relative_eq!(*seen.last().unwrap(), 1.0);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn latent_variance_is_never_negative(
        w in -1.0f64..1.0, x in -1.0f64..1.0, y in -1.0f64..1.0, z in -1.0f64..1.0,
        px in -1.0f64..1.5, py in -0.5f64..1.0, pz in -0.5f64..1.0,
        scale in 0.0f64..0.01,
    ) {
        let f = fixture();
        let gp = fixture_gp(&f);
        let n = (w * w + x * x + y * y + z * z).sqrt().max(1e-3);
        // Random poses and poses very close to training inputs (where rounding bites).
        let far = [w / n, x / n, y / n, z / n, px, py, pz];
        let mut near = gp.inputs()[((px.abs() * 37.0) as usize) % 60];
        near[4] += scale * py;
        for x in [far, near] {
            let p = gp.predict(&x);
            for o in 0..6 {
                prop_assert!(p.variance[o] >= 0.0);
                prop_assert!(p.variance[o] <= gp.hyper[o].sigma_f.powi(2) * (1.0 + 1e-12));
            }
        }
    }
}
