//! Log marginal likelihood of one output's GP and its analytic gradient in log space
//! (Rasmussen & Williams 2006, eq. 2.30 and eqs. 5.8-5.9):
//!
//! `log p(y) = -1/2 y^T K_y^-1 y - sum_i log L_ii - n/2 log 2 pi`, with `K_y = K + sigma_n^2 I`
//! (+ the jitter of SPEC 5 when `K_y` does not factor) and `K_y = L L^T`;
//!
//! `d log p / d theta_p = 1/2 tr((alpha alpha^T - K_y^-1) dK_y / d theta_p)`,
//! `alpha = K_y^-1 y`.
//!
//! The jitter is held constant in the gradient (as in `tests/fixtures/gp.json`).

use std::f64::consts::PI;

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::{inverse, solve};
use faer::{Mat, MatMut, Par};

use super::cholesky::{CholeskyWorkspace, JitterFailure};
use super::gram::{PairFeatures, fill_gram_lower};
use super::kernel::Kernel;

/// Value of the log marginal likelihood, its gradient and the jitter that was needed.
#[derive(Debug, Clone, PartialEq)]
pub struct LmlValue {
    pub lml: f64,
    /// Gradient with respect to the log hyperparameters (order of [`Kernel::log_params`]);
    /// empty when not requested.
    pub grad: Vec<f64>,
    /// Absolute jitter added to `K_y` (0 if none).
    pub jitter: f64,
}

/// Buffers reused across evaluations at a fixed problem size.
pub struct LmlWorkspace {
    k: Mat<f64>,
    chol: CholeskyWorkspace,
    inv: Mat<f64>,
    alpha: Mat<f64>,
    mem: MemBuffer,
}

impl std::fmt::Debug for LmlWorkspace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LmlWorkspace")
            .field("n", &self.l_size())
            .finish_non_exhaustive()
    }
}

impl LmlWorkspace {
    fn l_size(&self) -> usize {
        self.k.nrows()
    }

    pub fn new(n: usize) -> Self {
        let req = inverse::inverse_scratch::<f64>(n, Par::Seq)
            .or(solve::solve_in_place_scratch::<f64>(n, 1, Par::Seq));
        Self {
            k: Mat::zeros(n, n),
            chol: CholeskyWorkspace::new(n),
            inv: Mat::zeros(n, n),
            alpha: Mat::zeros(n, 1),
            mem: MemBuffer::new(req),
        }
    }
}

/// Evaluates the LML (and, if `want_grad`, its gradient) of targets `y` at log
/// hyperparameters `theta`, from precomputed pair features.
pub fn log_marginal_likelihood(
    kernel: &dyn Kernel,
    feats: &PairFeatures,
    y: &[f64],
    theta: &[f64],
    want_grad: bool,
    ws: &mut LmlWorkspace,
) -> Result<LmlValue, JitterFailure> {
    let n = feats.n;
    assert_eq!(y.len(), n, "one target per input");
    let h = kernel.hyper_from_log(theta);
    let sn2 = h.sigma_n * h.sigma_n;
    fill_gram_lower(kernel, &h, feats, sn2, &mut ws.k);
    let (jitter, _) = ws.chol.factor_with_jitter(ws.k.as_ref(), Par::Seq)?;
    let l = ws.chol.l.as_ref();

    for (i, yi) in y.iter().enumerate() {
        ws.alpha[(i, 0)] = *yi;
    }
    solve::solve_in_place(l, ws.alpha.as_mut(), Par::Seq, MemStack::new(&mut ws.mem));
    let fit: f64 = (0..n).map(|i| y[i] * ws.alpha[(i, 0)]).sum();
    let log_det_half: f64 = (0..n).map(|i| l[(i, i)].ln()).sum();
    let lml = -0.5 * fit - log_det_half - 0.5 * n as f64 * (2.0 * PI).ln();
    if !want_grad {
        return Ok(LmlValue {
            lml,
            grad: Vec::new(),
            jitter,
        });
    }

    // K_y^-1 (lower triangle) from L.
    inverse::inverse(ws.inv.as_mut(), l, Par::Seq, MemStack::new(&mut ws.mem));
    let np = kernel.n_params();
    let mut grad = vec![0.0; np];
    let mut dk = [0.0; 3];
    let mut trace_w = 0.0;
    for j in 0..n {
        let aj = ws.alpha[(j, 0)];
        for i in j..n {
            let w = ws.alpha[(i, 0)] * aj - ws.inv[(i, j)];
            kernel.value_and_gradient(&h, feats.get(i, j), &mut dk);
            let weight = if i == j { 0.5 } else { 1.0 };
            for p in 0..np - 1 {
                grad[p] += weight * w * dk[p];
            }
            if i == j {
                trace_w += w;
            }
        }
    }
    // d K_y / d ln sigma_n = 2 sigma_n^2 I.
    grad[np - 1] = trace_w * sn2;
    Ok(LmlValue { lml, grad, jitter })
}

/// Writes `K_y^-1 y` for an already factored `K_y = L L^T` into `out`.
pub fn solve_alpha(l: faer::MatRef<'_, f64>, y: &[f64], out: MatMut<'_, f64>) {
    let mut out = out;
    for (i, yi) in y.iter().enumerate() {
        out[(i, 0)] = *yi;
    }
    let mut mem = MemBuffer::new(solve::solve_in_place_scratch::<f64>(
        l.nrows(),
        out.ncols(),
        Par::Seq,
    ));
    solve::solve_in_place(l, out, Par::Seq, MemStack::new(&mut mem));
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::PackedPose;
    use crate::gp::kernel::{KernelKind, kernel_for};

    fn problem(n: usize) -> (Vec<PackedPose>, Vec<f64>) {
        let xs: Vec<PackedPose> = (0..n)
            .map(|i| {
                let a = 0.1 * i as f64;
                let (s, c) = (0.4 * a).sin_cos();
                [c, 0.0, s, 0.0, 0.2 * a.sin(), 0.1 * a, 0.05 * a.cos()]
            })
            .collect();
        let y = (0..n).map(|i| (0.3 * i as f64).sin()).collect();
        (xs, y)
    }

    #[test]
    fn gradient_matches_central_differences() {
        let (xs, y) = problem(25);
        for kind in [KernelKind::Paper, KernelKind::Product, KernelKind::Chordal] {
            let kernel = kernel_for(kind).unwrap();
            let feats = PairFeatures::new(kernel, &xs);
            let mut ws = LmlWorkspace::new(25);
            let theta: Vec<f64> = match kernel.n_params() {
                3 => vec![-0.3, -0.5, -2.0],
                _ => vec![-0.3, -0.5, -1.0, -2.0],
            };
            let v = log_marginal_likelihood(kernel, &feats, &y, &theta, true, &mut ws).unwrap();
            for p in 0..theta.len() {
                let eps = 1e-5;
                let mut hi = theta.clone();
                let mut lo = theta.clone();
                hi[p] += eps;
                lo[p] -= eps;
                let fh = log_marginal_likelihood(kernel, &feats, &y, &hi, false, &mut ws)
                    .unwrap()
                    .lml;
                let fl = log_marginal_likelihood(kernel, &feats, &y, &lo, false, &mut ws)
                    .unwrap()
                    .lml;
                let fd = (fh - fl) / (2.0 * eps);
                assert!(
                    (v.grad[p] - fd).abs() <= 1e-5 * fd.abs().max(1.0),
                    "{kind:?} p={p}: {} vs {fd}",
                    v.grad[p]
                );
            }
        }
    }
}
