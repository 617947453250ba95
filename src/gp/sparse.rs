//! Sparse prediction from `m` inducing poses chosen from the training set: the variational
//! free energy approximation (VFE / SGPR, Titsias 2009) or the fully independent training
//! conditional (FITC, Snelson & Ghahramani 2006), both in the form of Quinonero-Candela &
//! Rasmussen (2005). Prediction costs `O(m)` kernel values and `O(m^2)` for the variance per
//! output, independent of the number `n` of training inputs.
//!
//! For one output with kernel `k`, inducing poses `Z` (`m`), training inputs `X` (`n`) and
//! targets `y`, noise `s^2 = sigma_n^2 + jitter` (the exact GP's, SPEC 5):
//!
//! - `K_uu = k(Z, Z) + e I = L L^T` (`e` the smallest jitter of SPEC 5's rule, at least
//!   `1e-10 mean(diag K_uu)`), `A = L^-1 K_uf` (`m x n`);
//! - `Lambda = s^2 I` (VFE) or `Lambda = s^2 I + diag(K_ff - A^T A)` (FITC);
//! - `B = I + A Lambda^-1 A^T = L_B L_B^T`;
//! - mean weights `w = L^-T L_B^-T L_B^-1 A Lambda^-1 y`, so `mean(x) = k(x, Z) w`
//!   (VFE: Titsias eq. 6; FITC: Snelson eq. 8);
//! - latent variance `var(x) = k(x, x) - |L^-1 k_u|^2 + |L_B^-1 L^-1 k_u|^2` with
//!   `k_u = k(Z, x)`, i.e. `k(x, x) - k_u^T D k_u`, `D = K_uu^-1 - (K_uu + K_uf Lambda^-1
//!   K_fu)^-1` positive semidefinite (`B >= I`), so the variance never exceeds the prior.
//!   Both triangular products `P = L^-1` and `Q = L_B^-1 L^-1` are precomputed, so a variance
//!   is two triangular matrix-vector products (`m^2` multiply-adds), no solve. Forming `D`
//!   itself would lose the square root of `K_uu`'s condition number (the difference of two
//!   inverses); rounding can still make the variance slightly negative, in which case it is
//!   clipped to 0 and counted.
//!
//! With `Z = X` both reduce to the exact GP (`A^T A = K_ff` up to `e`, so FITC's correction
//! vanishes and `mean = k^T (K + s^2 I)^-1 y`); the tests check that limit.
//!
//! The hyperparameters are the exact GP's (fitted on the `hyper_points` subset,
//! [`super::fit`]); only the conditioning set grows from the exact GP's `max_points` to every
//! input of the condition (up to [`SparseOptions::training_points`]). Inducing poses are
//! picked by greedy farthest-point sampling in `d_mag` ([`super::subsample`]) over those
//! inputs, so slow phases of a motion do not crowd them; the six outputs share them, so the
//! pose features are computed once per query.
//!
//! What is kept (and stored): the `m` inducing poses, and per output `sigma_f^2 w`,
//! `sigma_f^2 P` and `sigma_f^2 Q` (lower triangles, packed row by row): `6 (m^2 + 2 m) + 7 m`
//! numbers, plus the poses and weights once more as structure of arrays for the hot loop.

use faer::linalg::triangular_solve::{
    solve_lower_triangular_in_place, solve_upper_triangular_in_place,
};
use faer::{Mat, Par};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::cholesky::{CholeskyWorkspace, JITTER_EXPONENTS, zero_upper};
use super::kernel::{Hyperparameters, Kernel, KernelKind, kernel_for};
use super::model::{Prediction, features_into, weighted_exp_sum};
use super::subsample::{farthest_point_indices, stride_indices};
use super::{GpError, OUTPUTS};
use crate::geometry::PackedPose;

/// Which sparse approximation.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
pub enum SparseMethod {
    /// Variational free energy (Titsias 2009): homoscedastic noise `sigma_n^2`.
    #[default]
    Vfe,
    /// Fully independent training conditional (Snelson & Ghahramani 2006): the noise of
    /// each input grows by what the inducing poses do not explain of its prior variance.
    Fitc,
}

/// How a condition's sparse predictor is built (fit option `sparse`).
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct SparseOptions {
    pub method: SparseMethod,
    /// Number `m` of inducing poses.
    pub inducing: usize,
    /// Most training inputs the predictor conditions on (a stride subset of the condition's
    /// inputs when there are more).
    pub training_points: usize,
}

/// Default `m`: the held-out accuracy and rollout cost behind it are in RESULTS.md and
/// BENCHMARKS.md (`cargo bench --bench sparse_gp`).
pub const DEFAULT_INDUCING: usize = 150;
/// Default conditioning set: every input of a paper-scale condition (~6,500).
pub const DEFAULT_TRAINING_POINTS: usize = 10_000;
/// Most inducing poses (memory `48 m^2` bytes, variance `6 m^2` multiply-adds per pose).
pub const MAX_INDUCING: usize = 1_000;
/// Most training inputs of a sparse predictor (cost `O(n m^2)` per output).
pub const MAX_TRAINING_POINTS: usize = 50_000;

impl Default for SparseOptions {
    fn default() -> Self {
        Self {
            method: SparseMethod::Vfe,
            inducing: DEFAULT_INDUCING,
            training_points: DEFAULT_TRAINING_POINTS,
        }
    }
}

impl SparseOptions {
    /// Why these options cannot be used, if they cannot.
    pub fn problem(&self) -> Option<String> {
        if !(2..=MAX_INDUCING).contains(&self.inducing) {
            return Some(format!(
                "sparse.inducing = {} is not in 2..={MAX_INDUCING}",
                self.inducing
            ));
        }
        if !(2..=MAX_TRAINING_POINTS).contains(&self.training_points) {
            return Some(format!(
                "sparse.training_points = {} is not in 2..={MAX_TRAINING_POINTS}",
                self.training_points
            ));
        }
        None
    }
}

/// What is stored of a sparse predictor.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct SparseGpDoc {
    pub method: SparseMethod,
    /// Training inputs it conditioned on.
    pub training_points: usize,
    pub inducing: Vec<PackedPose>,
    /// `sigma_f^2 w` of each output, per inducing pose.
    pub weights: Vec<[f64; OUTPUTS]>,
    /// `sigma_f^2 L^-1` of each output, lower triangle row by row (`m (m + 1) / 2` numbers).
    pub prior_factor: [Vec<f64>; OUTPUTS],
    /// `sigma_f^2 L_B^-1 L^-1` of each output, packed the same way.
    pub posterior_factor: [Vec<f64>; OUTPUTS],
}

/// A condition's sparse predictor, ready to predict.
#[derive(Debug, Clone)]
pub struct SparseGp {
    doc: SparseGpDoc,
    kernel: KernelKind,
    /// Inducing poses as structure of arrays `qw, qx, qy, qz, px, py, pz`.
    soa: [Vec<f64>; 7],
    /// `sigma_f^2 w` per output.
    weights: [Vec<f64>; OUTPUTS],
    rates: [(f64, f64); OUTPUTS],
    sf2: [f64; OUTPUTS],
}

/// Caller-owned buffers for [`SparseGp::predict_into`]; get one from [`SparseGp::scratch`].
#[derive(Debug, Clone)]
pub struct SparseScratch {
    u: Vec<f64>,
    v: Vec<f64>,
    e: Vec<f64>,
}

impl SparseGp {
    /// Builds the predictor of one condition from its GP inputs and targets, with the
    /// kernel, hyperparameters and noise jitter of its exact GP.
    pub fn fit(
        label: &str,
        kind: KernelKind,
        hyper: &[Hyperparameters; OUTPUTS],
        jitter: &[f64; OUTPUTS],
        inputs: &[PackedPose],
        targets: &[[f64; OUTPUTS]],
        opts: &SparseOptions,
    ) -> Result<Self, GpError> {
        let idx = stride_indices(inputs.len(), opts.training_points);
        let xs: Vec<PackedPose> = idx.iter().map(|&i| inputs[i]).collect();
        let ys: Vec<[f64; OUTPUTS]> = idx.iter().map(|&i| targets[i]).collect();
        let z_idx = farthest_point_indices(&xs, opts.inducing);
        let z: Vec<PackedPose> = z_idx.iter().map(|&i| xs[i]).collect();
        Self::fit_with_inducing(label, kind, hyper, jitter, &xs, &ys, z, opts.method)
    }

    /// [`SparseGp::fit`] with given inducing poses `z` and every input.
    #[allow(clippy::too_many_arguments)]
    pub fn fit_with_inducing(
        label: &str,
        kind: KernelKind,
        hyper: &[Hyperparameters; OUTPUTS],
        jitter: &[f64; OUTPUTS],
        xs: &[PackedPose],
        ys: &[[f64; OUTPUTS]],
        z: Vec<PackedPose>,
        method: SparseMethod,
    ) -> Result<Self, GpError> {
        let invalid = |reason: String| GpError::InvalidModel {
            condition: label.to_string(),
            reason,
        };
        let kernel = kernel_for(kind)
            .ok_or_else(|| invalid("kernel \"auto\" is not a covariance function".into()))?;
        let (m, n) = (z.len(), xs.len());
        if m == 0 || n != ys.len() {
            return Err(invalid(format!(
                "{m} inducing poses, {n} inputs and {} targets",
                ys.len()
            )));
        }
        // Hyperparameter-free features of every (inducing, input) and (inducing, inducing)
        // pair, column-major, shared by the six outputs.
        let cross = |rows: &[PackedPose], cols: &[PackedPose]| {
            let r = rows.len();
            let mut u = vec![0.0; r * cols.len()];
            let mut v = vec![0.0; r * cols.len()];
            u.par_chunks_mut(r)
                .zip(v.par_chunks_mut(r))
                .zip(cols.par_iter())
                .for_each(|((cu, cv), x)| {
                    for i in 0..r {
                        let f = kernel.features(&rows[i], x);
                        cu[i] = f.u;
                        cv[i] = f.v;
                    }
                });
            (u, v)
        };
        let (uf_u, uf_v) = cross(&z, xs);
        let (uu_u, uu_v) = cross(&z, &z);
        let per_output = (0..OUTPUTS)
            .into_par_iter()
            .map(|o| {
                let y: Vec<f64> = ys.iter().map(|t| t[o]).collect();
                output_factors(
                    kernel,
                    &hyper[o],
                    hyper[o].sigma_n.powi(2) + jitter[o],
                    method,
                    (m, n),
                    (&uu_u, &uu_v),
                    (&uf_u, &uf_v),
                    &y,
                )
                .ok_or_else(|| GpError::NotPositiveDefinite {
                    condition: label.to_string(),
                    output: o,
                    smallest_pivot: f64::NAN,
                    largest_jitter: 10f64.powi(*JITTER_EXPONENTS.end()),
                })
            })
            .collect::<Result<Vec<_>, GpError>>()?;
        let mut weights = vec![[0.0; OUTPUTS]; m];
        let mut prior_factor: [Vec<f64>; OUTPUTS] = Default::default();
        let mut posterior_factor: [Vec<f64>; OUTPUTS] = Default::default();
        let pack = |t: &Mat<f64>, scale: f64| {
            let mut packed = Vec::with_capacity(m * (m + 1) / 2);
            for i in 0..m {
                for j in 0..=i {
                    packed.push(scale * t[(i, j)]);
                }
            }
            packed
        };
        for (o, (w, p, q)) in per_output.into_iter().enumerate() {
            let sf2 = hyper[o].sigma_f.powi(2);
            for (row, wi) in weights.iter_mut().zip(&w) {
                row[o] = sf2 * wi;
            }
            prior_factor[o] = pack(&p, sf2);
            posterior_factor[o] = pack(&q, sf2);
        }
        let doc = SparseGpDoc {
            method,
            training_points: n,
            inducing: z,
            weights,
            prior_factor,
            posterior_factor,
        };
        Self::from_doc(label, kind, hyper, doc)
    }

    /// Checks a stored predictor and expands it for prediction.
    pub fn from_doc(
        label: &str,
        kind: KernelKind,
        hyper: &[Hyperparameters; OUTPUTS],
        doc: SparseGpDoc,
    ) -> Result<Self, GpError> {
        let invalid = |reason: String| GpError::InvalidModel {
            condition: label.to_string(),
            reason: format!("sparse predictor: {reason}"),
        };
        let kernel = kernel_for(kind)
            .ok_or_else(|| invalid("kernel \"auto\" is not a covariance function".into()))?;
        let m = doc.inducing.len();
        if m == 0 || m > MAX_INDUCING {
            return Err(invalid(format!(
                "{m} inducing poses, not in 1..={MAX_INDUCING}"
            )));
        }
        if doc.weights.len() != m {
            return Err(invalid(format!(
                "{} weight rows for {m} inducing poses",
                doc.weights.len()
            )));
        }
        let tri = m * (m + 1) / 2;
        for (name, factors) in [
            ("prior_factor", &doc.prior_factor),
            ("posterior_factor", &doc.posterior_factor),
        ] {
            if let Some((o, v)) = factors.iter().enumerate().find(|(_, v)| v.len() != tri) {
                return Err(invalid(format!(
                    "{name} of output {o}: {} entries, {tri} expected for {m} inducing poses",
                    v.len()
                )));
            }
        }
        let finite = doc.inducing.iter().flatten().all(|x| x.is_finite())
            && doc.weights.iter().flatten().all(|x| x.is_finite())
            && doc.prior_factor.iter().flatten().all(|x| x.is_finite())
            && doc.posterior_factor.iter().flatten().all(|x| x.is_finite());
        if !finite {
            return Err(invalid("non-finite numbers".into()));
        }
        let soa = std::array::from_fn(|c| doc.inducing.iter().map(|x| x[c]).collect());
        let weights = std::array::from_fn(|o| doc.weights.iter().map(|w| w[o]).collect());
        Ok(Self {
            kernel: kind,
            soa,
            weights,
            rates: std::array::from_fn(|o| kernel.rates(&hyper[o])),
            sf2: std::array::from_fn(|o| hyper[o].sigma_f.powi(2)),
            doc,
        })
    }

    /// The stored description.
    pub fn doc(&self) -> &SparseGpDoc {
        &self.doc
    }

    pub fn into_doc(self) -> SparseGpDoc {
        self.doc
    }

    pub fn method(&self) -> SparseMethod {
        self.doc.method
    }

    /// Number `m` of inducing poses.
    pub fn inducing(&self) -> usize {
        self.doc.inducing.len()
    }

    /// Training inputs the predictor conditioned on.
    pub fn training_points(&self) -> usize {
        self.doc.training_points
    }

    /// Bytes of every buffer kept, the stored description included.
    pub fn resident_bytes(&self) -> usize {
        let f = std::mem::size_of::<f64>();
        let m = self.inducing();
        let doc = m * (7 + OUTPUTS) * f + 2 * OUTPUTS * m * (m + 1) / 2 * f;
        let expanded = 7 * m * f + OUTPUTS * m * f;
        std::mem::size_of::<Self>() + doc + expanded
    }

    /// Mean and latent variance at `x` (allocates its scratch; tests and tools).
    pub fn predict(&self, x: &PackedPose) -> Prediction {
        let mut scratch = self.scratch();
        let mut out = Prediction::default();
        self.predict_into(x, &mut scratch, &mut out);
        out
    }

    /// Buffers for [`SparseGp::predict_into`].
    pub fn scratch(&self) -> SparseScratch {
        let m = self.inducing();
        SparseScratch {
            u: vec![0.0; m],
            v: vec![0.0; m],
            e: vec![0.0; m],
        }
    }

    /// Predictive mean only. Allocates nothing.
    pub fn predict_mean_into(
        &self,
        x: &PackedPose,
        scratch: &mut SparseScratch,
        mean: &mut [f64; OUTPUTS],
    ) {
        features_into(self.kernel, &self.soa, x, &mut scratch.u, &mut scratch.v);
        for ((m, &(cu, cv)), w) in mean.iter_mut().zip(&self.rates).zip(&self.weights) {
            *m = weighted_exp_sum(w, cu, cv, &scratch.u, &scratch.v);
        }
    }

    /// Mean and latent variance into `out`; returns how many variances were clipped to 0.
    /// Allocates nothing.
    pub fn predict_into(
        &self,
        x: &PackedPose,
        scratch: &mut SparseScratch,
        out: &mut Prediction,
    ) -> u32 {
        features_into(self.kernel, &self.soa, x, &mut scratch.u, &mut scratch.v);
        let m = self.inducing();
        let mut clipped = 0;
        for o in 0..OUTPUTS {
            let (cu, cv) = self.rates[o];
            let e = &mut scratch.e[..m];
            for ((e, u), v) in e.iter_mut().zip(&scratch.u).zip(&scratch.v) {
                *e = super::fastmath::exp(-(cu * u + cv * v));
            }
            let e = &scratch.e[..m];
            out.mean[o] = dot(&self.weights[o], e);
            let var = self.sf2[o] - triangular_norm2(&self.doc.prior_factor[o], e)
                + triangular_norm2(&self.doc.posterior_factor[o], e);
            out.variance[o] = if var < 0.0 {
                clipped += 1;
                0.0
            } else {
                var
            };
        }
        clipped
    }
}

/// `|T e|^2` for a lower triangle `T` packed row by row.
#[inline]
fn triangular_norm2(packed: &[f64], e: &[f64]) -> f64 {
    let mut sum = 0.0;
    let mut start = 0;
    for i in 0..e.len() {
        let row = &packed[start..start + i + 1];
        let r = dot(row, e);
        sum += r * r;
        start += i + 1;
    }
    sum
}

/// `a . b`, four accumulators wide.
#[inline]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len();
    let b = &b[..n];
    let mut acc = [0.0; 4];
    for (a, b) in a.chunks_exact(4).zip(b.chunks_exact(4)) {
        for l in 0..4 {
            acc[l] += a[l] * b[l];
        }
    }
    let mut sum = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for i in n / 4 * 4..n {
        sum += a[i] * b[i];
    }
    sum
}

/// `L L^T = K + e I` with the smallest `e = mean(diag K) 10^k` of SPEC 5's exponents that
/// factors (never 0: `K_uu` alone has no noise on its diagonal).
fn factor_floor_jitter(k: &Mat<f64>) -> Option<Mat<f64>> {
    let mean_diag = super::cholesky::mean_diagonal(k.as_ref());
    let mut ws = CholeskyWorkspace::new(k.nrows());
    for e in JITTER_EXPONENTS {
        if ws
            .factor(k.as_ref(), mean_diag * 10f64.powi(e), Par::Seq)
            .is_ok()
        {
            let mut l = ws.l;
            zero_upper(&mut l);
            return Some(l);
        }
    }
    None
}

/// One output's mean weights `w` and the triangles `P = L^-1`, `Q = L_B^-1 L^-1` (module
/// docs), `None` when `K_uu` does not factor within the jitter rule.
#[allow(clippy::too_many_arguments)]
fn output_factors(
    kernel: &dyn Kernel,
    h: &Hyperparameters,
    noise: f64,
    method: SparseMethod,
    (m, n): (usize, usize),
    (uu_u, uu_v): (&[f64], &[f64]),
    (uf_u, uf_v): (&[f64], &[f64]),
    y: &[f64],
) -> Option<(Vec<f64>, Mat<f64>, Mat<f64>)> {
    let (cu, cv) = kernel.rates(h);
    let sf2 = h.sigma_f * h.sigma_f;
    let kuu = Mat::<f64>::from_fn(m, m, |i, j| {
        sf2 * (-(cu * uu_u[j * m + i] + cv * uu_v[j * m + i])).exp()
    });
    let l = factor_floor_jitter(&kuu)?;
    // A = L^-1 K_uf.
    let mut a = Mat::<f64>::from_fn(m, n, |i, j| {
        sf2 * (-(cu * uf_u[j * m + i] + cv * uf_v[j * m + i])).exp()
    });
    solve_lower_triangular_in_place(l.as_ref(), a.as_mut(), Par::Seq);
    // Lambda^-1/2 per input, then A Lambda^-1/2 and Lambda^-1/2 y.
    let mut scaled_y = vec![0.0; n];
    for j in 0..n {
        let lambda = match method {
            SparseMethod::Vfe => noise,
            SparseMethod::Fitc => {
                let q: f64 = a.col_as_slice(j).iter().map(|x| x * x).sum();
                noise + (sf2 - q).max(0.0)
            }
        };
        let s = 1.0 / lambda.sqrt();
        for x in a.col_as_slice_mut(j) {
            *x *= s;
        }
        scaled_y[j] = y[j] * s;
    }
    let mut b = &a * a.transpose();
    for i in 0..m {
        b[(i, i)] += 1.0;
    }
    let mut ws = CholeskyWorkspace::new(m);
    ws.factor(b.as_ref(), 0.0, Par::Seq).ok()?;
    let mut lb = ws.l;
    zero_upper(&mut lb);
    // w = L^-T L_B^-T L_B^-1 (A Lambda^-1/2) (Lambda^-1/2 y).
    let mut c = Mat::<f64>::zeros(m, 1);
    for (j, yj) in scaled_y.iter().enumerate() {
        for (i, x) in a.col_as_slice(j).iter().enumerate() {
            c[(i, 0)] += x * yj;
        }
    }
    solve_lower_triangular_in_place(lb.as_ref(), c.as_mut(), Par::Seq);
    solve_upper_triangular_in_place(lb.transpose(), c.as_mut(), Par::Seq);
    solve_upper_triangular_in_place(l.transpose(), c.as_mut(), Par::Seq);
    let w = (0..m).map(|i| c[(i, 0)]).collect();
    // P = L^-1 and Q = L_B^-1 P, both lower triangular.
    let mut p = Mat::<f64>::identity(m, m);
    solve_lower_triangular_in_place(l.as_ref(), p.as_mut(), Par::Seq);
    let mut q = p.clone();
    solve_lower_triangular_in_place(lb.as_ref(), q.as_mut(), Par::Seq);
    Some((w, p, q))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::synth::{SynthOptions, generate};
    use crate::dataset::{Condition, TrainingSet};
    use crate::gp::fit::{FitOptions, condition_data, fit_condition};
    use crate::gp::model::ConditionGp;

    fn condition(trajectories: usize) -> Condition {
        let doc = generate(&SynthOptions {
            seed: 3,
            conditions: 1,
            trajectories,
            rate_hz: 20.0,
        });
        let set = TrainingSet::from_doc(doc).expect("valid synthetic set");
        set.conditions.into_iter().next().expect("one condition")
    }

    /// An exact GP on every input of a small condition (no sparse predictor).
    fn exact(c: &Condition, kernel: KernelKind) -> ConditionGp {
        let opts = FitOptions {
            kernel,
            max_points: Some(80),
            subsample: crate::gp::Subsample::FarthestPoint,
            hyper_points: Some(80),
            starts: 1,
            max_iter: 30,
            sparse: None,
            ..FitOptions::default()
        };
        let gp = fit_condition(&c.label, c, &opts).expect("fits");
        assert!(gp.sparse().is_none());
        gp
    }

    /// Poses on and between the training inputs.
    fn queries(gp: &ConditionGp) -> Vec<PackedPose> {
        let xs = gp.inputs();
        let mut out: Vec<PackedPose> = xs.iter().step_by(7).copied().collect();
        for w in xs.windows(2).step_by(11) {
            let mut mid = w[0];
            for c in 4..7 {
                mid[c] = 0.5 * (w[0][c] + w[1][c]) + 0.01;
            }
            out.push(mid);
        }
        out
    }

    #[test]
    fn with_every_input_inducing_both_methods_are_the_exact_gp() {
        let c = condition(3);
        for kernel in [KernelKind::Product, KernelKind::Chordal] {
            let gp = exact(&c, kernel);
            for method in [SparseMethod::Vfe, SparseMethod::Fitc] {
                let sparse = SparseGp::fit_with_inducing(
                    "limit",
                    gp.kernel,
                    &gp.hyper,
                    &gp.jitter,
                    gp.inputs(),
                    gp.targets(),
                    gp.inputs().to_vec(),
                    method,
                )
                .expect("factors");
                let mut scratch = sparse.scratch();
                let mut got = Prediction::default();
                for x in queries(&gp) {
                    let want = gp.predict(&x);
                    sparse.predict_into(&x, &mut scratch, &mut got);
                    for o in 0..OUTPUTS {
                        let sf = gp.hyper[o].sigma_f;
                        let sf2 = sf * sf;
                        assert!(
                            (got.mean[o] - want.mean[o]).abs() <= 1e-6 * sf,
                            "{kernel:?} {method:?} output {o}: mean {} vs exact {}",
                            got.mean[o],
                            want.mean[o]
                        );
                        assert!(
                            // K_uu carries a jitter of 1e-10 mean(diag K) that the exact
                            // K + s^2 I does not: relative 1e-10 / (s^2 / sigma_f^2).
                            (got.variance[o] - want.variance[o]).abs() <= 1e-6 * sf2,
                            "{kernel:?} {method:?} output {o}: variance {} vs exact {}",
                            got.variance[o],
                            want.variance[o]
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn few_inducing_poses_give_variances_between_zero_and_the_prior_and_track_the_mean() {
        let c = condition(4);
        let gp = exact(&c, KernelKind::Product);
        let data = condition_data(&c.label, &c, false, None).expect("targets");
        let opts = SparseOptions {
            inducing: 40,
            ..SparseOptions::default()
        };
        for method in [SparseMethod::Vfe, SparseMethod::Fitc] {
            let sparse = SparseGp::fit(
                "few",
                gp.kernel,
                &gp.hyper,
                &gp.jitter,
                &data.inputs,
                &data.targets,
                &SparseOptions {
                    method,
                    ..opts.clone()
                },
            )
            .expect("factors");
            assert_eq!(sparse.inducing(), 40);
            assert_eq!(sparse.training_points(), data.inputs.len());
            let mut scratch = sparse.scratch();
            let mut p = Prediction::default();
            let far = [0.5, 0.5, 0.5, 0.5, 1e3, -2e3, 1e3];
            for x in queries(&gp).into_iter().chain([far]) {
                sparse.predict_into(&x, &mut scratch, &mut p);
                for o in 0..OUTPUTS {
                    let prior = gp.hyper[o].sigma_f.powi(2);
                    assert!(p.variance[o] >= 0.0, "{method:?}: {}", p.variance[o]);
                    assert!(p.variance[o] <= prior * (1.0 + 1e-9), "{method:?}");
                }
            }
            // Far from every input the prediction returns to the prior.
            sparse.predict_into(&far, &mut scratch, &mut p);
            for o in 0..OUTPUTS {
                let prior = gp.hyper[o].sigma_f.powi(2);
                assert!(p.mean[o].abs() < 1e-9, "{method:?}: mean {}", p.mean[o]);
                assert!(p.variance[o] > prior * (1.0 - 1e-9), "{method:?}");
            }
            // Against the exact GP on the same inputs (every one of them inducing would be
            // exact): 40 of 80 inducing poses keep the mean within 1 % (measured 0.26 %).
            let half = SparseGp::fit(
                "half",
                gp.kernel,
                &gp.hyper,
                &gp.jitter,
                gp.inputs(),
                gp.targets(),
                &SparseOptions {
                    method,
                    ..opts.clone()
                },
            )
            .expect("factors");
            let (mut se, mut ss) = (0.0, 0.0);
            for x in queries(&gp) {
                let (got, want) = (half.predict(&x), gp.predict(&x));
                for o in 0..OUTPUTS {
                    se += (got.mean[o] - want.mean[o]).powi(2);
                    ss += want.mean[o].powi(2);
                }
            }
            let relative = (se / ss).sqrt();
            assert!(
                relative < 0.01,
                "{method:?}: relative mean error {relative}"
            );
        }
    }

    #[test]
    fn prediction_reuses_the_scratch_and_the_mean_path_agrees() {
        let c = condition(3);
        let gp = exact(&c, KernelKind::Chordal);
        let sparse = SparseGp::fit(
            "scratch",
            gp.kernel,
            &gp.hyper,
            &gp.jitter,
            gp.inputs(),
            gp.targets(),
            &SparseOptions {
                inducing: 30,
                ..SparseOptions::default()
            },
        )
        .expect("factors");
        let mut scratch = sparse.scratch();
        let ptrs = |s: &SparseScratch| (s.u.as_ptr(), s.v.as_ptr(), s.e.as_ptr(), s.e.capacity());
        let before = ptrs(&scratch);
        let mut p = Prediction::default();
        let mut mean = [0.0; OUTPUTS];
        for x in queries(&gp) {
            sparse.predict_into(&x, &mut scratch, &mut p);
            sparse.predict_mean_into(&x, &mut scratch, &mut mean);
            assert_eq!(p.mean.map(f64::to_bits), mean.map(f64::to_bits));
        }
        assert_eq!(before, ptrs(&scratch));
    }

    #[test]
    fn a_sparse_model_survives_a_json_round_trip_without_exact_factors() {
        let c = condition(3);
        let gp = exact(&c, KernelKind::Product);
        let exact_bytes = gp.resident_bytes();
        let sparse = SparseGp::fit(
            "json",
            gp.kernel,
            &gp.hyper,
            &gp.jitter,
            gp.inputs(),
            gp.targets(),
            &SparseOptions {
                inducing: 25,
                method: SparseMethod::Fitc,
                ..SparseOptions::default()
            },
        )
        .expect("factors");
        let gp = gp.with_sparse(sparse);
        assert!(gp.resident_bytes() < exact_bytes);
        let json = serde_json::to_string(&gp).expect("serialises");
        let back: ConditionGp = serde_json::from_str(&json).expect("reads back");
        assert_eq!(back.sparse().map(SparseGp::inducing), Some(25));
        assert_eq!(
            back.sparse().map(SparseGp::method),
            Some(SparseMethod::Fitc)
        );
        assert_eq!(back.resident_bytes(), gp.resident_bytes());
        for x in queries(&gp) {
            assert_eq!(gp.predict(&x), back.predict(&x));
        }
        // A truncated triangle is refused with the output it belongs to.
        let mut doc: serde_json::Value = serde_json::from_str(&json).expect("json");
        doc["sparse"]["posterior_factor"][2]
            .as_array_mut()
            .expect("array")
            .pop();
        let err = serde_json::from_value::<ConditionGp>(doc).expect_err("refused");
        assert!(
            err.to_string().contains("posterior_factor of output 2"),
            "{err}"
        );
    }

    #[test]
    fn options_out_of_range_are_refused() {
        let bad = SparseOptions {
            inducing: 1,
            ..SparseOptions::default()
        };
        assert!(bad.problem().is_some_and(|p| p.contains("sparse.inducing")));
        let bad = SparseOptions {
            training_points: MAX_TRAINING_POINTS + 1,
            ..SparseOptions::default()
        };
        assert!(bad.problem().is_some_and(|p| p.contains("training_points")));
        assert!(SparseOptions::default().problem().is_none());
    }
}
