//! A fitted condition GP and its predictions (Rasmussen & Williams 2006, alg. 2.1,
//! eqs. 2.25-2.26): for each output `o`,
//!
//! `mean_o(x) = k_o(x)^T alpha_o`, `alpha_o = K_y,o^-1 y_o`;
//! `var_o(x) = k_o(x, x) - v^T v`, `L_o v = k_o(x)`,
//!
//! with `K_y,o = K_o + (sigma_n,o^2 + jitter_o) I = L_o L_o^T`. The variance is the *latent*
//! (noise-free) variance; rounding can make it slightly negative, in which case it is clipped
//! to 0 and counted ([`ConditionGp::clipped_variances`]).
//!
//! Hot path: the training inputs are kept as structure-of-arrays, the kernel features of a
//! query are computed once per training point and shared by the six outputs, and
//! `sigma_f^2 alpha` is precomputed, so [`ConditionGp::predict_mean_into`] costs one `d_arc`,
//! one square root and six `exp` per training point and allocates nothing.
//!
//! Serialisation stores inputs, targets, hyperparameters and jitter; the Cholesky factors and
//! `alpha` are rebuilt on load (no `n^2` matrices in JSON).

use std::sync::atomic::{AtomicU64, Ordering};

use faer::{Mat, MatMut, Par};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::cholesky::CholeskyWorkspace;
use super::fit::FitOptions;
use super::gram::{PairFeatures, fill_gram_lower};
use super::kernel::{Hyperparameters, KernelKind, kernel_for};
use super::lml::solve_alpha;
use super::sparse::{SparseGp, SparseGpDoc, SparseScratch};
use super::{GpError, OUTPUTS, fastmath};
use crate::geometry::PackedPose;

/// Predictive mean and latent variance of the six velocities.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Default)]
pub struct Prediction {
    pub mean: [f64; OUTPUTS],
    pub variance: [f64; OUTPUTS],
}

/// Caller-owned buffers for allocation-free prediction; get one from
/// [`ConditionGp::scratch`].
#[derive(Debug, Clone)]
pub struct PredictScratch {
    u: Vec<f64>,
    v: Vec<f64>,
    kstar: Mat<f64>,
    sparse: Option<SparseScratch>,
}

/// What is stored of a fitted GP: everything but the derived matrices.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct ConditionGpDoc {
    pub label: String,
    pub kernel: KernelKind,
    pub kernel_reason: String,
    pub points_used: usize,
    pub points_total: usize,
    /// Inputs the hyperparameters were optimised on (a subset of the `points_used`).
    pub hyper_points: usize,
    /// The absolute jitter each output's Gram matrix needed.
    pub jitter: [f64; OUTPUTS],
    pub hyper: [Hyperparameters; OUTPUTS],
    /// Log marginal likelihood of the stored model (all `points_used` inputs) at the fitted
    /// hyperparameters.
    pub lml: [f64; OUTPUTS],
    /// The condition's median sample period in seconds (the rollout step).
    pub dt: f64,
    pub options: FitOptions,
    pub inputs: Vec<PackedPose>,
    pub targets: Vec<[f64; OUTPUTS]>,
    /// The sparse predictor ([`super::sparse`]); absent in model files written before it
    /// existed and in models fitted without one, which predict with the exact GP.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sparse: Option<SparseGpDoc>,
}

/// One condition's six GPs, ready to predict: the stored description ([`ConditionGpDoc`],
/// read through `Deref`, never changed after the factors are built) and the matrices derived
/// from it.
///
/// With a sparse predictor ([`ConditionGp::sparse`]) every prediction comes from it and the
/// exact GP's `n x n` factors are not kept (only its inputs and targets, for the file). The
/// sparse predictor's description lives in `sparse`, not in `doc.sparse` (kept `None`), so it
/// is held once.
#[derive(Serialize, Deserialize, Debug)]
#[serde(try_from = "ConditionGpDoc", into = "ConditionGpDoc")]
pub struct ConditionGp {
    pub(super) doc: ConditionGpDoc,
    derived: Derived,
    sparse: Option<SparseGp>,
    clipped: AtomicU64,
}

impl std::ops::Deref for ConditionGp {
    type Target = ConditionGpDoc;

    fn deref(&self) -> &ConditionGpDoc {
        &self.doc
    }
}

#[derive(Debug, Clone)]
struct Derived {
    /// Training inputs as structure of arrays: `qw, qx, qy, qz, px, py, pz`.
    soa: [Vec<f64>; 7],
    /// `sigma_f^2 alpha` of each output (structure of arrays).
    alpha_sf2: [Vec<f64>; OUTPUTS],
    /// `(c_u, c_v)` of each output.
    rates: [(f64, f64); OUTPUTS],
    sf2: [f64; OUTPUTS],
    factors: Vec<Mat<f64>>,
}

impl Clone for ConditionGp {
    fn clone(&self) -> Self {
        Self {
            doc: self.doc.clone(),
            derived: self.derived.clone(),
            sparse: self.sparse.clone(),
            clipped: AtomicU64::new(self.clipped.load(Ordering::Relaxed)),
        }
    }
}

impl From<ConditionGp> for ConditionGpDoc {
    fn from(gp: ConditionGp) -> Self {
        let mut doc = gp.doc;
        doc.sparse = gp.sparse.map(SparseGp::into_doc);
        doc
    }
}

impl TryFrom<ConditionGpDoc> for ConditionGp {
    type Error = GpError;

    /// Rebuilds the factors with the recorded jitter (falling back to the jitter rule if the
    /// recorded jitter no longer suffices, which only rounding differences could cause).
    /// Stops with [`GpError::Cancelled`] before the condition and before each output once the
    /// reading thread's token ([`crate::cancel::current`]) is cancelled.
    fn try_from(mut doc: ConditionGpDoc) -> Result<Self, GpError> {
        let cancel = crate::cancel::current();
        cancel.check()?;
        let invalid = |reason: String| GpError::InvalidModel {
            condition: doc.label.clone(),
            reason,
        };
        if doc.inputs.len() != doc.targets.len() || doc.inputs.is_empty() {
            return Err(invalid(format!(
                "{} inputs and {} targets",
                doc.inputs.len(),
                doc.targets.len()
            )));
        }
        if doc.inputs.len() > super::MAX_POINTS {
            return Err(invalid(format!(
                "{} inputs, more than the limit of {}",
                doc.inputs.len(),
                super::MAX_POINTS
            )));
        }
        if !(doc.dt.is_finite() && doc.dt > 0.0) {
            return Err(invalid(format!("dt = {} is not a positive number", doc.dt)));
        }
        let Some(kernel) = kernel_for(doc.kernel) else {
            return Err(invalid(
                "kernel \"auto\" is not a covariance function".into(),
            ));
        };
        let finite = doc.inputs.iter().flatten().all(|x| x.is_finite())
            && doc.targets.iter().flatten().all(|x| x.is_finite())
            && doc.hyper.iter().all(|h| {
                [h.sigma_f, h.length_rot, h.length_pos, h.sigma_n]
                    .iter()
                    .all(|x| x.is_finite() && *x > 0.0)
            });
        if !finite {
            return Err(invalid("non-finite or non-positive numbers".into()));
        }
        if let Some(sparse_doc) = doc.sparse.take() {
            let sparse = SparseGp::from_doc(&doc.label, doc.kernel, &doc.hyper, sparse_doc)?;
            let jitter = doc.jitter;
            return Ok(Self::from_factors(doc, jitter, Vec::new()).with_sparse(sparse));
        }
        let feats = PairFeatures::new(kernel, &doc.inputs);
        let n = doc.inputs.len();
        let mut jitter = doc.jitter;
        let factors = (0..OUTPUTS)
            .into_par_iter()
            .map(|o| {
                cancel.check()?;
                let h = &doc.hyper[o];
                let mut k = Mat::<f64>::zeros(n, n);
                fill_gram_lower(kernel, h, &feats, h.sigma_n * h.sigma_n, &mut k);
                let mut ws = CholeskyWorkspace::new(n);
                let used = match ws.factor(k.as_ref(), doc.jitter[o], Par::Seq) {
                    Ok(()) => doc.jitter[o],
                    Err(_) => ws
                        .factor_with_jitter(k.as_ref(), Par::Seq)
                        .map(|(j, _)| j)
                        .map_err(|f| GpError::NotPositiveDefinite {
                            condition: doc.label.clone(),
                            output: o,
                            smallest_pivot: f.smallest_pivot,
                            largest_jitter: f.largest_jitter,
                        })?,
                };
                Ok((ws.l, used))
            })
            .collect::<Result<Vec<_>, GpError>>()?;
        let mut ls = Vec::with_capacity(OUTPUTS);
        for (o, (l, used)) in factors.into_iter().enumerate() {
            jitter[o] = used;
            ls.push(l);
        }
        Ok(Self::from_factors(doc, jitter, ls))
    }
}

impl ConditionGp {
    /// Assembles a model from its description and already computed factors `L_o` (lower
    /// triangles read) of `K_o + (sigma_n,o^2 + jitter_o) I` (none when a sparse predictor
    /// follows, [`ConditionGp::with_sparse`]).
    pub(crate) fn from_factors(
        doc: ConditionGpDoc,
        jitter: [f64; OUTPUTS],
        mut factors: Vec<Mat<f64>>,
    ) -> Self {
        let n = doc.inputs.len();
        let kernel = kernel_for(doc.kernel).unwrap_or(&super::kernel::PaperKernel);
        let mut alpha_sf2: [Vec<f64>; OUTPUTS] = std::array::from_fn(|_| vec![0.0; n]);
        let mut rates = [(0.0, 0.0); OUTPUTS];
        let mut sf2 = [0.0; OUTPUTS];
        let exact = !factors.is_empty();
        if factors.is_empty() {
            alpha_sf2 = Default::default();
        }
        let mut a = Mat::<f64>::zeros(n, 1);
        for (o, l) in factors.iter_mut().enumerate() {
            super::cholesky::zero_upper(l);
            let y: Vec<f64> = doc.targets.iter().map(|t| t[o]).collect();
            solve_alpha(l.as_ref(), &y, a.as_mut());
            let h = &doc.hyper[o];
            sf2[o] = h.sigma_f * h.sigma_f;
            rates[o] = kernel.rates(h);
            for (i, value) in alpha_sf2[o].iter_mut().enumerate() {
                *value = sf2[o] * a[(i, 0)];
            }
        }
        let soa = if exact {
            std::array::from_fn(|c| doc.inputs.iter().map(|x| x[c]).collect())
        } else {
            Default::default()
        };
        Self {
            doc: ConditionGpDoc { jitter, ..doc },
            derived: Derived {
                soa,
                alpha_sf2,
                rates,
                sf2,
                factors,
            },
            sparse: None,
            clipped: AtomicU64::new(0),
        }
    }

    /// This model predicting with `sparse` from now on; the exact factors are dropped.
    pub fn with_sparse(mut self, sparse: SparseGp) -> Self {
        self.derived = Derived {
            soa: Default::default(),
            alpha_sf2: Default::default(),
            rates: self.derived.rates,
            sf2: self.derived.sf2,
            factors: Vec::new(),
        };
        self.sparse = Some(sparse);
        self
    }

    /// Records that this model was fitted without a sparse predictor (a model file from before
    /// sparse predictors, whose fit options read with the default one).
    pub(crate) fn forget_sparse_option(&mut self) {
        self.doc.options.sparse = None;
    }

    /// The sparse predictor every prediction comes from, when the model has one.
    pub fn sparse(&self) -> Option<&SparseGp> {
        self.sparse.as_ref()
    }

    /// Bytes of the buffers this condition's GP keeps for prediction and for its file
    /// (inputs, targets, factors, weights; not the struct's few scalars and strings).
    pub fn resident_bytes(&self) -> usize {
        let f = std::mem::size_of::<f64>();
        let d = &self.derived;
        let stored = self.inputs.len() * (7 + OUTPUTS) * f;
        let soa: usize = d.soa.iter().map(Vec::len).sum::<usize>() * f;
        let alpha: usize = d.alpha_sf2.iter().map(Vec::len).sum::<usize>() * f;
        let factors: usize = d.factors.iter().map(|l| l.nrows() * l.ncols() * f).sum();
        std::mem::size_of::<Self>()
            + stored
            + soa
            + alpha
            + factors
            + self.sparse.as_ref().map_or(0, SparseGp::resident_bytes)
    }

    /// The training inputs the model conditions on.
    pub fn inputs(&self) -> &[PackedPose] {
        &self.inputs
    }

    /// The velocity targets of [`ConditionGp::inputs`].
    pub fn targets(&self) -> &[[f64; OUTPUTS]] {
        &self.targets
    }

    /// How many predicted variances were negative from rounding and clipped to 0 so far.
    pub fn clipped_variances(&self) -> u64 {
        self.clipped.load(Ordering::Relaxed)
    }

    /// Buffers for [`ConditionGp::predict_into`] and [`ConditionGp::predict_mean_into`].
    pub fn scratch(&self) -> PredictScratch {
        if let Some(s) = &self.sparse {
            return PredictScratch {
                u: Vec::new(),
                v: Vec::new(),
                kstar: Mat::zeros(0, OUTPUTS),
                sparse: Some(s.scratch()),
            };
        }
        let n = self.inputs.len();
        PredictScratch {
            u: vec![0.0; n],
            v: vec![0.0; n],
            kstar: Mat::zeros(n, OUTPUTS),
            sparse: None,
        }
    }

    /// Predictive mean only: the cheap path used by rollouts. Allocates nothing.
    pub fn predict_mean_into(
        &self,
        x: &PackedPose,
        scratch: &mut PredictScratch,
        mean: &mut [f64; OUTPUTS],
    ) {
        if let Some(sparse) = &self.sparse {
            // A scratch of another model allocates its buffers once here.
            let s = scratch.sparse.get_or_insert_with(|| sparse.scratch());
            sparse.predict_mean_into(x, s, mean);
            return;
        }
        features_into(
            self.kernel,
            &self.derived.soa,
            x,
            &mut scratch.u,
            &mut scratch.v,
        );
        for ((m, &(cu, cv)), alpha) in mean
            .iter_mut()
            .zip(&self.derived.rates)
            .zip(&self.derived.alpha_sf2)
        {
            *m = weighted_exp_sum(alpha, cu, cv, &scratch.u, &scratch.v);
        }
    }

    /// Mean and latent variance into `out`. Allocates nothing.
    pub fn predict_into(&self, x: &PackedPose, scratch: &mut PredictScratch, out: &mut Prediction) {
        if let Some(sparse) = &self.sparse {
            let s = scratch.sparse.get_or_insert_with(|| sparse.scratch());
            let clipped = sparse.predict_into(x, s, out);
            if clipped > 0 {
                self.clipped
                    .fetch_add(u64::from(clipped), Ordering::Relaxed);
            }
            return;
        }
        self.predict_mean_into(x, scratch, &mut out.mean);
        let rates = &self.derived.rates;
        let sf2 = &self.derived.sf2;
        for (o, (&(cu, cv), &s)) in rates.iter().zip(sf2).enumerate() {
            let col = scratch.kstar.col_as_slice_mut(o);
            for ((k, u), v) in col.iter_mut().zip(&scratch.u).zip(&scratch.v) {
                *k = s * fastmath::exp(-(cu * u + cv * v));
            }
        }
        for (o, (l, &s)) in self.derived.factors.iter().zip(sf2).enumerate() {
            let rhs: MatMut<'_, f64> = scratch.kstar.as_mut().subcols_mut(o, 1);
            faer::linalg::triangular_solve::solve_lower_triangular_in_place(
                l.as_ref(),
                rhs,
                Par::Seq,
            );
            let vv: f64 = scratch.kstar.col_as_slice(o).iter().map(|x| x * x).sum();
            let var = s - vv;
            out.variance[o] = if var < 0.0 {
                self.clipped.fetch_add(1, Ordering::Relaxed);
                0.0
            } else {
                var
            };
        }
    }

    /// Mean and latent variance at `x`.
    pub fn predict(&self, x: &PackedPose) -> Prediction {
        let mut scratch = self.scratch();
        let mut out = Prediction::default();
        self.predict_into(x, &mut scratch, &mut out);
        out
    }

    /// [`ConditionGp::predict`] for many poses, in parallel.
    pub fn predict_batch(&self, xs: &[PackedPose]) -> Vec<Prediction> {
        xs.par_iter()
            .map_init(
                || self.scratch(),
                |scratch, x| {
                    let mut out = Prediction::default();
                    self.predict_into(x, scratch, &mut out);
                    out
                },
            )
            .collect()
    }

    /// Hyperparameters of the classifier kernel (SPEC 6 step 2): the geometric mean of each
    /// hyperparameter over the six outputs.
    pub fn classifier_hyper(&self) -> Hyperparameters {
        let gm = |f: fn(&Hyperparameters) -> f64| {
            (self.hyper.iter().map(|h| f(h).ln()).sum::<f64>() / OUTPUTS as f64).exp()
        };
        Hyperparameters {
            sigma_f: gm(|h| h.sigma_f),
            length_rot: gm(|h| h.length_rot),
            length_pos: gm(|h| h.length_pos),
            sigma_n: gm(|h| h.sigma_n),
        }
    }
}

/// Features `(u_i, v_i)` of `(x, x_i)` for every point `x_i` of `soa` (structure of arrays
/// `qw, qx, qy, qz, px, py, pz`), into `u` and `v` (one straight loop per kernel, so the match
/// is outside the hot loop). Shared by the exact and the sparse predictor.
#[inline]
pub(super) fn features_into(
    kernel: KernelKind,
    soa: &[Vec<f64>; 7],
    x: &PackedPose,
    u: &mut [f64],
    v: &mut [f64],
) {
    let [qw, qx, qy, qz, px, py, pz] = soa;
    let xq = [x[0], x[1], x[2], x[3]];
    let n = qw.len();
    // Equal lengths up front, so the loops below carry no bounds checks and vectorise.
    let (qw, qx, qy, qz) = (&qw[..n], &qx[..n], &qy[..n], &qz[..n]);
    let (px, py, pz) = (&px[..n], &py[..n], &pz[..n]);
    let (u, v) = (&mut u[..n], &mut v[..n]);
    let dp2 = |i: usize| {
        let (dx, dy, dz) = (px[i] - x[4], py[i] - x[5], pz[i] - x[6]);
        dx * dx + dy * dy + dz * dz
    };
    match kernel {
        KernelKind::Chordal => {
            for i in 0..n {
                let c = qw[i] * xq[0] + qx[i] * xq[1] + qy[i] * xq[2] + qz[i] * xq[3];
                u[i] = (1.0 - c * c).max(0.0);
                v[i] = dp2(i);
            }
        }
        KernelKind::Product => {
            for i in 0..n {
                let a = fastmath::d_arc([qw[i], qx[i], qy[i], qz[i]], xq);
                u[i] = a * a;
                v[i] = dp2(i);
            }
        }
        KernelKind::Paper | KernelKind::Auto => {
            for i in 0..n {
                let d = fastmath::d_arc([qw[i], qx[i], qy[i], qz[i]], xq) + dp2(i).sqrt();
                u[i] = d * d;
                v[i] = 0.0;
            }
        }
    }
}

/// `sum_i a_i exp(-(c_u u_i + c_v v_i))` over `a.len()` terms, four accumulators wide.
#[inline]
pub(super) fn weighted_exp_sum(a: &[f64], cu: f64, cv: f64, u: &[f64], v: &[f64]) -> f64 {
    let n = a.len();
    let (u, v) = (&u[..n], &v[..n]);
    let mut acc = [0.0; 4];
    let chunks = a
        .chunks_exact(4)
        .zip(u.chunks_exact(4))
        .zip(v.chunks_exact(4));
    for ((a, u), v) in chunks {
        for l in 0..4 {
            acc[l] += a[l] * fastmath::exp(-(cu * u[l] + cv * v[l]));
        }
    }
    let tail = n / 4 * 4;
    let mut sum = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for i in tail..n {
        sum += a[i] * fastmath::exp(-(cu * u[i] + cv * v[i]));
    }
    sum
}
