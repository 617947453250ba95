//! Fitting one GP per condition and output: inputs and targets (SPEC 4), subsets
//! ([`super::subsample`]), hyperparameters by maximising the log marginal likelihood
//! ([`super::lml`]) with the bounded optimiser of [`super::lbfgsb`] from several
//! deterministic starts, then the final factorisation on the model's inputs.
//!
//! Bounds (the same as the reference fixture's): `ln sigma_f in [-5, 3]`, every
//! `ln l in [-5, 3]`, `ln sigma_n in [-5, 2]`.
//!
//! Two sizes: hyperparameters are optimised on `hyper_points` inputs (a stride subset of the
//! model's inputs; each optimiser step costs a Cholesky and an inverse), then `alpha` and the
//! factors are computed once on the `max_points` model inputs.
//!
//! `kernel: auto` fits `paper` and keeps it when every output's Gram matrix factors within
//! the jitter rule, at the starts, along the optimisation and at the fitted
//! hyperparameters on the model inputs; otherwise it refits with `product`. The choice and
//! its reason are recorded in [`ConditionGp::kernel_reason`].
//!
//! A fit given a [`Cancel`] token stops with [`GpError::Cancelled`] at the next condition,
//! output or optimiser evaluation after the token is cancelled.

use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use faer::{Mat, Par};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::cholesky::CholeskyWorkspace;
use super::gram::{PairFeatures, fill_gram_lower};
use super::kernel::{Kernel, KernelKind, kernel_for};
use super::lbfgsb::{LbfgsbOptions, minimize};
use super::lml::{LmlWorkspace, log_marginal_likelihood, solve_alpha};
use super::model::{ConditionGp, ConditionGpDoc};
use super::sparse::{SparseGp, SparseOptions};
use super::subsample::{Subsample, stride_indices};
use super::{GpError, OUTPUTS};
use crate::cancel::{Cancel, Cancelled};
use crate::dataset::{Condition, TrainingSet, Trajectory};
use crate::geometry::{PackedPose, Pose, d_mag_packed, velocity_targets};

/// Lower and upper bounds of `ln sigma_f`, `ln l`, `ln sigma_n`.
pub const LOG_SIGMA_F_BOUNDS: (f64, f64) = (-5.0, 3.0);
pub const LOG_LENGTH_BOUNDS: (f64, f64) = (-5.0, 3.0);
pub const LOG_SIGMA_N_BOUNDS: (f64, f64) = (-5.0, 2.0);

/// How to fit a condition's GPs. Every field has a default, so `{}` is a valid JSON value.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct FitOptions {
    /// Covariance function; `auto` picks `paper` or `product` per condition.
    pub kernel: KernelKind,
    /// Largest number of inputs the model conditions on (`None`: all of them).
    pub max_points: Option<usize>,
    /// How the `max_points` subset is chosen.
    pub subsample: Subsample,
    /// Inputs the hyperparameters are optimised on, a stride subset of the model's inputs
    /// (`None`: the model's inputs themselves).
    pub hyper_points: Option<usize>,
    /// Drop samples that repeat the previous sample's pose exactly (logging artefacts of
    /// slower sensors) before computing targets.
    pub dedup: bool,
    /// Resample every trajectory to this uniform rate (Hz) before computing targets, after
    /// `dedup` (for recordings with irregular time stamps; `None`: the samples as recorded).
    pub resample_hz: Option<f64>,
    /// Deterministic optimiser starts per output.
    pub starts: usize,
    /// Iteration limit of each optimiser run.
    pub max_iter: usize,
    /// Predict with a sparse GP ([`super::sparse`]) on every input of the condition, with
    /// the hyperparameters fitted here; `None`: the exact GP on the `max_points` inputs.
    /// A model file written before it existed has no sparse predictors and reads as `None`
    /// ([`ConditionGp`]'s and [`crate::model::Model::from_json`]'s normalisation).
    pub sparse: Option<SparseOptions>,
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            kernel: KernelKind::Auto,
            max_points: Some(DEFAULT_MAX_POINTS),
            subsample: Subsample::Stride,
            hyper_points: Some(DEFAULT_HYPER_POINTS),
            dedup: false,
            resample_hz: None,
            starts: 3,
            max_iter: 100,
            sparse: Some(SparseOptions::default()),
        }
    }
}

/// Default model size (see BENCHMARKS.md for the measurements behind it).
pub const DEFAULT_MAX_POINTS: usize = 800;
/// Default size of the hyperparameter subset.
pub const DEFAULT_HYPER_POINTS: usize = 300;

/// A condition's GP inputs and targets, before subsetting.
#[derive(Debug, Clone, PartialEq)]
pub struct ConditionData {
    pub inputs: Vec<PackedPose>,
    pub targets: Vec<[f64; OUTPUTS]>,
    /// Median sample period (seconds).
    pub dt: f64,
}

/// Inputs (every sample but the last of each trajectory) and velocity targets (SPEC 4).
pub fn condition_data(
    label: &str,
    condition: &Condition,
    dedup: bool,
    resample_hz: Option<f64>,
) -> Result<ConditionData, GpError> {
    let mut inputs = Vec::new();
    let mut targets = Vec::new();
    let mut periods = Vec::new();
    for traj in &condition.trajectories {
        let (t, poses): (Vec<f64>, Vec<Pose>) = if dedup {
            let mut t = Vec::with_capacity(traj.t.len());
            let mut poses: Vec<Pose> = Vec::with_capacity(traj.poses.len());
            for (ti, p) in traj.t.iter().zip(&traj.poses) {
                let repeat = poses
                    .last()
                    .is_some_and(|q| d_mag_packed(&q.packed(), &p.packed()) <= 1e-12);
                if !repeat {
                    t.push(*ti);
                    poses.push(*p);
                }
            }
            (t, poses)
        } else {
            (traj.t.clone(), traj.poses.clone())
        };
        let (t, poses) = match resample_hz {
            Some(rate) => {
                let r = Trajectory {
                    id: String::new(),
                    t,
                    poses,
                }
                .resampled(rate);
                (r.t, r.poses)
            }
            None => (t, poses),
        };
        let v = velocity_targets(&t, &poses).map_err(|source| GpError::Targets {
            condition: label.to_string(),
            trajectory: traj.id.clone(),
            source,
        })?;
        inputs.extend(poses[..poses.len() - 1].iter().map(Pose::packed));
        targets.extend(v.values);
        periods.extend(t.windows(2).map(|w| w[1] - w[0]));
    }
    if inputs.len() < 2 {
        return Err(GpError::TooFewPoints {
            condition: label.to_string(),
            points: inputs.len(),
        });
    }
    periods.sort_by(f64::total_cmp);
    let dt = periods[periods.len() / 2];
    Ok(ConditionData {
        inputs,
        targets,
        dt,
    })
}

fn validate(opts: &FitOptions) -> Result<(), GpError> {
    let bad = |reason: &str| {
        Err(GpError::InvalidOptions {
            reason: reason.to_string(),
        })
    };
    if opts.starts == 0 {
        return bad("starts must be at least 1");
    }
    if opts.max_points.is_some_and(|m| m < 2) {
        return bad("max_points must be at least 2");
    }
    if opts
        .resample_hz
        .is_some_and(|r| !(r.is_finite() && r > 0.0 && r <= 10_000.0))
    {
        return bad("resample_hz must be in (0, 10000]");
    }
    if opts.hyper_points.is_some_and(|m| m < 2) {
        return bad("hyper_points must be at least 2");
    }
    if let Some(problem) = opts.sparse.as_ref().and_then(SparseOptions::problem) {
        return bad(&problem);
    }
    Ok(())
}

/// Fits the six GPs of one condition.
pub fn fit_condition(
    label: &str,
    condition: &Condition,
    opts: &FitOptions,
) -> Result<ConditionGp, GpError> {
    fit_condition_with(label, condition, opts, &|| {})
}

/// [`fit_conditions_until`] with a token nobody cancels.
pub fn fit_conditions(
    set: &TrainingSet,
    opts: &FitOptions,
    progress: &(dyn Fn(f64) + Sync),
) -> Result<Vec<ConditionGp>, GpError> {
    fit_conditions_until(set, opts, progress, &Cancel::new())
}

/// Fits every condition of a training set, in parallel over conditions and outputs.
/// `progress` receives the finished fraction in `[0, 1]`, non-decreasing. Stops with
/// [`GpError::Cancelled`] once `cancel` is cancelled.
pub fn fit_conditions_until(
    set: &TrainingSet,
    opts: &FitOptions,
    progress: &(dyn Fn(f64) + Sync),
    cancel: &Cancel,
) -> Result<Vec<ConditionGp>, GpError> {
    validate(opts)?;
    let total = AtomicUsize::new(OUTPUTS * set.conditions.len());
    let done = AtomicUsize::new(0);
    let reported = Mutex::new(0.0f64);
    let tick = || {
        let d = done.fetch_add(1, Ordering::Relaxed) + 1;
        let t = total.load(Ordering::Relaxed).max(1);
        let f = (d as f64 / t as f64).min(1.0);
        if let Ok(mut r) = reported.lock() {
            if f > *r {
                *r = f;
                progress(f);
            }
        }
    };
    let retry = || {
        total.fetch_add(OUTPUTS, Ordering::Relaxed);
    };
    let models = set
        .conditions
        .par_iter()
        .map(|c| fit_condition_inner(&c.label, c, opts, &tick, &retry, cancel))
        .collect::<Result<Vec<_>, _>>()?;
    progress(1.0);
    Ok(models)
}

fn fit_condition_with(
    label: &str,
    condition: &Condition,
    opts: &FitOptions,
    tick: &(dyn Fn() + Sync),
) -> Result<ConditionGp, GpError> {
    validate(opts)?;
    fit_condition_inner(label, condition, opts, tick, &|| {}, &Cancel::new())
}

fn fit_condition_inner(
    label: &str,
    condition: &Condition,
    opts: &FitOptions,
    tick: &(dyn Fn() + Sync),
    retry: &(dyn Fn() + Sync),
    cancel: &Cancel,
) -> Result<ConditionGp, GpError> {
    cancel.check()?;
    let data = condition_data(label, condition, opts.dedup, opts.resample_hz)?;
    let gp = fit_exact(label, &data, opts, tick, retry, cancel)?;
    cancel.check()?;
    match &opts.sparse {
        Some(sparse) => with_sparse(gp, &data, sparse),
        None => Ok(gp),
    }
}

/// `gp` predicting with a sparse GP on `data` (the condition's inputs and targets) with its
/// hyperparameters; the exact GP is kept, and the reason recorded, if `K_uu` does not factor.
pub fn with_sparse(
    mut gp: ConditionGp,
    data: &ConditionData,
    opts: &SparseOptions,
) -> Result<ConditionGp, GpError> {
    match SparseGp::fit(
        &gp.label,
        gp.kernel,
        &gp.hyper,
        &gp.jitter,
        &data.inputs,
        &data.targets,
        opts,
    ) {
        Ok(sparse) => Ok(gp.with_sparse(sparse)),
        Err(e @ GpError::NotPositiveDefinite { .. }) => {
            gp.doc.kernel_reason = format!("{}; exact predictor kept: {e}", gp.kernel_reason);
            Ok(gp)
        }
        Err(e) => Err(e),
    }
}

fn fit_exact(
    label: &str,
    data: &ConditionData,
    opts: &FitOptions,
    tick: &(dyn Fn() + Sync),
    retry: &(dyn Fn() + Sync),
    cancel: &Cancel,
) -> Result<ConditionGp, GpError> {
    let m = opts.max_points.unwrap_or(usize::MAX);
    let idx = opts.subsample.indices(&data.inputs, m);
    let inputs: Vec<PackedPose> = idx.iter().map(|&i| data.inputs[i]).collect();
    let targets: Vec<[f64; OUTPUTS]> = idx.iter().map(|&i| data.targets[i]).collect();
    let prepared = Prepared {
        label,
        points_total: data.inputs.len(),
        dt: data.dt,
        inputs,
        targets,
    };
    match opts.kernel {
        KernelKind::Auto => match prepared.fit(KernelKind::Paper, opts, tick, cancel) {
            Ok(mut gp) => {
                gp.doc.kernel_reason = format!(
                    "auto: paper kernel kept, all {OUTPUTS} Gram matrices factored within the \
                     jitter rule (largest jitter {:e})",
                    gp.jitter.iter().fold(0.0f64, |a, b| a.max(*b))
                );
                Ok(gp)
            }
            Err(GpError::NotPositiveDefinite {
                output,
                smallest_pivot,
                largest_jitter,
                ..
            }) => {
                retry();
                let paper_failure = format!(
                    "the paper kernel's Gram matrix of output {output} did not factor within the \
                     jitter rule (pivot {smallest_pivot:e} with jitter {largest_jitter:e})"
                );
                match prepared.fit(KernelKind::Product, opts, tick, cancel) {
                    Ok(mut gp) => {
                        gp.doc.kernel_reason = format!("auto: product kernel, {paper_failure}");
                        Ok(gp)
                    }
                    // A Gaussian of the geodesic angle is not positive definite on the sphere
                    // for every length scale either; the chordal kernel always is.
                    Err(GpError::NotPositiveDefinite {
                        output,
                        smallest_pivot,
                        ..
                    }) => {
                        retry();
                        let mut gp = prepared.fit(KernelKind::Chordal, opts, tick, cancel)?;
                        gp.doc.kernel_reason = format!(
                            "auto: chordal kernel, {paper_failure}, and the product kernel's of \
                             output {output} neither (pivot {smallest_pivot:e})"
                        );
                        Ok(gp)
                    }
                    Err(e) => Err(e),
                }
            }
            Err(e) => Err(e),
        },
        kind => {
            let mut gp = prepared.fit(kind, opts, tick, cancel)?;
            gp.doc.kernel_reason = format!("{kind:?} kernel requested").to_lowercase();
            Ok(gp)
        }
    }
}

/// A condition's model inputs, ready to fit with any kernel.
struct Prepared<'a> {
    label: &'a str,
    points_total: usize,
    dt: f64,
    inputs: Vec<PackedPose>,
    targets: Vec<[f64; OUTPUTS]>,
}

/// One output's fitted hyperparameters and final factor.
struct OutputFit {
    theta: Vec<f64>,
    factor: Mat<f64>,
    jitter: f64,
    lml: f64,
}

impl Prepared<'_> {
    fn fit(
        &self,
        kind: KernelKind,
        opts: &FitOptions,
        tick: &(dyn Fn() + Sync),
        cancel: &Cancel,
    ) -> Result<ConditionGp, GpError> {
        let kernel = kernel_for(kind).ok_or_else(|| GpError::InvalidOptions {
            reason: "auto is not a covariance function".into(),
        })?;
        let n = self.inputs.len();
        let hyper_idx = stride_indices(n, opts.hyper_points.unwrap_or(n));
        let hyper_inputs: Vec<PackedPose> = hyper_idx.iter().map(|&i| self.inputs[i]).collect();
        let hyper_feats = PairFeatures::new(kernel, &hyper_inputs);
        let model_feats = if hyper_idx.len() == n {
            None
        } else {
            Some(PairFeatures::new(kernel, &self.inputs))
        };
        let model_feats = model_feats.as_ref().unwrap_or(&hyper_feats);
        let fits = (0..OUTPUTS)
            .into_par_iter()
            .map(|o| {
                let y: Vec<f64> = self.targets.iter().map(|t| t[o]).collect();
                let y_hyper: Vec<f64> = hyper_idx.iter().map(|&i| y[i]).collect();
                let theta = optimise_until(kernel, &hyper_feats, &y_hyper, opts, cancel)?
                    .map_err(|f| self.not_pd(o, f.smallest_pivot, f.largest_jitter))?;
                cancel.check()?;
                let fit = final_factor(kernel, model_feats, &y, theta)
                    .map_err(|f| self.not_pd(o, f.smallest_pivot, f.largest_jitter))?;
                tick();
                Ok(fit)
            })
            .collect::<Result<Vec<OutputFit>, GpError>>()?;
        let mut jitter = [0.0; OUTPUTS];
        let mut lml = [0.0; OUTPUTS];
        let mut hyper = [kernel.hyper_from_log(&fits[0].theta); OUTPUTS];
        let mut factors = Vec::with_capacity(OUTPUTS);
        for (o, f) in fits.into_iter().enumerate() {
            jitter[o] = f.jitter;
            lml[o] = f.lml;
            hyper[o] = kernel.hyper_from_log(&f.theta);
            factors.push(f.factor);
        }
        let doc = ConditionGpDoc {
            label: self.label.to_string(),
            kernel: kind,
            kernel_reason: String::new(),
            points_used: n,
            points_total: self.points_total,
            hyper_points: hyper_idx.len(),
            jitter,
            hyper,
            lml,
            dt: self.dt,
            options: opts.clone(),
            inputs: self.inputs.clone(),
            targets: self.targets.clone(),
            sparse: None,
        };
        Ok(ConditionGp::from_factors(doc, jitter, factors))
    }

    fn not_pd(&self, output: usize, smallest_pivot: f64, largest_jitter: f64) -> GpError {
        GpError::NotPositiveDefinite {
            condition: self.label.to_string(),
            output,
            smallest_pivot,
            largest_jitter,
        }
    }
}

/// Factor, `alpha` and LML on the model inputs at fitted log hyperparameters.
fn final_factor(
    kernel: &dyn Kernel,
    feats: &PairFeatures,
    y: &[f64],
    theta: Vec<f64>,
) -> Result<OutputFit, super::cholesky::JitterFailure> {
    let n = feats.n;
    let h = kernel.hyper_from_log(&theta);
    let mut k = Mat::<f64>::zeros(n, n);
    fill_gram_lower(kernel, &h, feats, h.sigma_n * h.sigma_n, &mut k);
    let mut ws = CholeskyWorkspace::new(n);
    let (jitter, _) = ws.factor_with_jitter(k.as_ref(), Par::Seq)?;
    drop(k);
    let mut l = ws.l;
    super::cholesky::zero_upper(&mut l);
    let mut alpha = Mat::<f64>::zeros(n, 1);
    solve_alpha(l.as_ref(), y, alpha.as_mut());
    let fit: f64 = (0..n).map(|i| y[i] * alpha[(i, 0)]).sum();
    let log_det_half: f64 = (0..n).map(|i| l[(i, i)].ln()).sum();
    let lml = -0.5 * fit - log_det_half - 0.5 * n as f64 * (2.0 * std::f64::consts::PI).ln();
    Ok(OutputFit {
        theta,
        factor: l,
        jitter,
        lml,
    })
}

/// Box of the log hyperparameters for `kernel`.
pub fn log_bounds(kernel: &dyn Kernel) -> (Vec<f64>, Vec<f64>) {
    let lengths = kernel.n_params() - 2;
    let mut lo = vec![LOG_SIGMA_F_BOUNDS.0];
    let mut hi = vec![LOG_SIGMA_F_BOUNDS.1];
    for _ in 0..lengths {
        lo.push(LOG_LENGTH_BOUNDS.0);
        hi.push(LOG_LENGTH_BOUNDS.1);
    }
    lo.push(LOG_SIGMA_N_BOUNDS.0);
    hi.push(LOG_SIGMA_N_BOUNDS.1);
    (lo, hi)
}

/// Deterministic starts from the data: `sigma_f` = std of `y`, length scales around the
/// median pairwise feature distance, `sigma_n` a fraction of `sigma_f`; later starts shift
/// the length scales and noise by fixed offsets. All projected onto the box.
pub fn starts(kernel: &dyn Kernel, feats: &PairFeatures, y: &[f64], count: usize) -> Vec<Vec<f64>> {
    let n = y.len() as f64;
    // Zero-mean GP: the prior scale is the RMS of the targets.
    let sd = (y.iter().map(|v| v * v).sum::<f64>() / n).sqrt().max(1e-6);
    let median_sqrt = |vals: &[f64]| {
        let mut d: Vec<f64> = vals.iter().map(|v| v.sqrt()).filter(|v| *v > 0.0).collect();
        if d.is_empty() {
            return 1.0;
        }
        d.sort_by(f64::total_cmp);
        d[d.len() / 2]
    };
    let med_u = median_sqrt(&feats.u);
    let med_v = if feats.v.is_empty() {
        med_u
    } else {
        median_sqrt(&feats.v)
    };
    // (length offset, noise as a fraction of sigma_f), in log space.
    const OFFSETS: [(f64, f64); 6] = [
        (0.0, -2.3),
        (-1.5, -1.2),
        (1.0, -4.6),
        (-3.0, -3.0),
        (2.0, -0.7),
        (-0.7, -1.6),
    ];
    let (lo, hi) = log_bounds(kernel);
    (0..count)
        .map(|s| {
            let (dl, dn) = OFFSETS[s % OFFSETS.len()];
            let extra = (s / OFFSETS.len()) as f64 * 0.37;
            let mut theta = vec![sd.ln()];
            theta.push(med_u.ln() + dl + extra);
            if kernel.n_params() == 4 {
                theta.push(med_v.ln() + dl + extra);
            }
            theta.push(sd.ln() + dn);
            for ((t, l), h) in theta.iter_mut().zip(&lo).zip(&hi) {
                *t = t.clamp(*l, *h);
            }
            theta
        })
        .collect()
}

/// Maximises the LML over the box from `opts.starts` starts; returns the best log
/// hyperparameters. Fails only if no start's Gram matrix factors.
pub fn optimise(
    kernel: &dyn Kernel,
    feats: &PairFeatures,
    y: &[f64],
    opts: &FitOptions,
) -> Result<Vec<f64>, super::cholesky::JitterFailure> {
    match optimise_until(kernel, feats, y, opts, &Cancel::new()) {
        Ok(result) => result,
        Err(Cancelled) => unreachable!("a fresh token is never cancelled"),
    }
}

/// [`optimise`], stopping with [`Cancelled`] at the first objective evaluation after `cancel`
/// is cancelled (the optimiser sees a non-finite value there and gives up at once).
pub fn optimise_until(
    kernel: &dyn Kernel,
    feats: &PairFeatures,
    y: &[f64],
    opts: &FitOptions,
    cancel: &Cancel,
) -> Result<Result<Vec<f64>, super::cholesky::JitterFailure>, Cancelled> {
    let (lo, hi) = log_bounds(kernel);
    let mut ws = LmlWorkspace::new(feats.n);
    let lbfgs = LbfgsbOptions {
        max_iter: opts.max_iter,
        ..Default::default()
    };
    let mut best: Option<(f64, Vec<f64>)> = None;
    let mut last_failure = None;
    for theta0 in starts(kernel, feats, y, opts.starts) {
        cancel.check()?;
        let objective = |theta: &[f64], grad: &mut [f64]| -> f64 {
            if cancel.is_cancelled() {
                return f64::NAN;
            }
            match log_marginal_likelihood(kernel, feats, y, theta, true, &mut ws) {
                Ok(v) => {
                    for (g, d) in grad.iter_mut().zip(&v.grad) {
                        *g = -d;
                    }
                    -v.lml
                }
                Err(f) => {
                    last_failure = Some(f);
                    f64::NAN
                }
            }
        };
        let r = minimize(objective, &theta0, &lo, &hi, &lbfgs);
        cancel.check()?;
        if r.f.is_finite() && best.as_ref().is_none_or(|(f, _)| r.f < *f) {
            best = Some((r.f, r.x));
        }
    }
    Ok(match (best, last_failure) {
        (Some((_, x)), _) => Ok(x),
        (None, Some(f)) => Err(f),
        (None, None) => Ok(starts(kernel, feats, y, 1).swap_remove(0)),
    })
}
