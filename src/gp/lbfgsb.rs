//! A small projected L-BFGS for box-constrained minimisation (in the spirit of L-BFGS-B,
//! Byrd, Lu, Nocedal & Zhu 1995; two-loop recursion from Nocedal & Wright 2006, alg. 7.4).
//!
//! Why hand-written: the obvious crate, argmin, reaches linear algebra through
//! `argmin-math`, which has no backend for the nalgebra (0.35) and faer (0.24) versions this
//! crate uses, and the problems here are tiny (3-4 log hyperparameters), so a hundred lines
//! do the job without pulling in a second copy of nalgebra.
//!
//! Algorithm, per iteration `k`:
//! 1. the search direction `dk = -H_k gk` from the two-loop recursion over the stored pairs
//!    `(sk, yk)`, `rhok = 1 / (yk^T sk)`, with `H_0 = gamma I`, `gamma = s^T y / y^T y`;
//!    components that would leave the box from an active bound are zeroed, and if the
//!    result is not a descent direction the memory is dropped and `dk = -gk` (same zeroing);
//! 2. a backtracking line search along the projected path `x(t) = P(xk + t dk)` with the
//!    Armijo condition `f(x(t)) <= f(xk) + c1 gk^T (x(t) - xk)`; a non-finite `f` (e.g. a
//!    Gram matrix that would not factor) counts as a failed trial;
//! 3. the pair `(sk, yk)` is stored only if `sk^T yk > 0` (curvature condition).
//!
//! Stops when the projected gradient `|P(x - g) - x|_inf <= pgtol`, when the relative decrease
//! of `f` falls below `ftol` (scipy's `factr` criterion), or after `max_iter` iterations.
//!
//! Requirements: `f` is differentiable on the box; `lower <= upper` componentwise.

/// Limits of the optimiser.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LbfgsbOptions {
    pub memory: usize,
    pub max_iter: usize,
    pub pgtol: f64,
    pub ftol: f64,
    /// Largest step (infinity norm, in the units of `x`) of the first trial of an iteration.
    pub max_step: f64,
}

impl Default for LbfgsbOptions {
    fn default() -> Self {
        Self {
            memory: 8,
            max_iter: 100,
            pgtol: 1e-5,
            ftol: 1e-11,
            max_step: 1.0,
        }
    }
}

/// Result of a minimisation.
#[derive(Debug, Clone, PartialEq)]
pub struct LbfgsbResult {
    pub x: Vec<f64>,
    pub f: f64,
    pub iterations: usize,
    pub evaluations: usize,
    pub converged: bool,
}

const C1: f64 = 1e-4;
const MAX_BACKTRACKS: usize = 30;

fn project(x: &mut [f64], lower: &[f64], upper: &[f64]) {
    for ((xi, lo), hi) in x.iter_mut().zip(lower).zip(upper) {
        *xi = xi.clamp(*lo, *hi);
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn projected_gradient_norm(x: &[f64], g: &[f64], lower: &[f64], upper: &[f64]) -> f64 {
    x.iter()
        .zip(g)
        .zip(lower.iter().zip(upper))
        .map(|((xi, gi), (lo, hi))| ((xi - gi).clamp(*lo, *hi) - xi).abs())
        .fold(0.0, f64::max)
}

/// Zeroes the components of `d` that point out of the box at an active bound.
fn clip_direction(d: &mut [f64], x: &[f64], lower: &[f64], upper: &[f64]) {
    for i in 0..d.len() {
        let at_lower = x[i] <= lower[i] && d[i] < 0.0;
        let at_upper = x[i] >= upper[i] && d[i] > 0.0;
        if at_lower || at_upper {
            d[i] = 0.0;
        }
    }
}

/// Minimises `f` over the box `[lower, upper]` from `x0` (projected onto the box first).
/// `f` returns the value and writes the gradient; it may return a non-finite value where it
/// is undefined.
pub fn minimize<F>(
    mut f: F,
    x0: &[f64],
    lower: &[f64],
    upper: &[f64],
    opts: &LbfgsbOptions,
) -> LbfgsbResult
where
    F: FnMut(&[f64], &mut [f64]) -> f64,
{
    let m = x0.len();
    let mut xk = x0.to_vec();
    project(&mut xk, lower, upper);
    let mut gk = vec![0.0; m];
    let mut fk = f(&xk, &mut gk);
    let mut evaluations = 1;
    let mut history: std::collections::VecDeque<(Vec<f64>, Vec<f64>, f64)> =
        std::collections::VecDeque::new();
    let mut iterations = 0;
    let mut converged = false;
    if !fk.is_finite() {
        return LbfgsbResult {
            x: xk,
            f: fk,
            iterations,
            evaluations,
            converged,
        };
    }
    let mut x_trial = vec![0.0; m];
    let mut g_trial = vec![0.0; m];
    let mut dk = vec![0.0; m];
    let mut alpha = vec![0.0; opts.memory];
    while iterations < opts.max_iter {
        if projected_gradient_norm(&xk, &gk, lower, upper) <= opts.pgtol {
            converged = true;
            break;
        }
        iterations += 1;
        // Two-loop recursion: dk = -H gk.
        let mut q = gk.clone();
        for (idx, (sk, yk, rhok)) in history.iter().enumerate().rev() {
            alpha[idx] = rhok * dot(sk, &q);
            for (qi, yi) in q.iter_mut().zip(yk) {
                *qi -= alpha[idx] * yi;
            }
        }
        let gamma = history
            .back()
            .map(|(sk, yk, _)| dot(sk, yk) / dot(yk, yk))
            .unwrap_or(1.0);
        for qi in &mut q {
            *qi *= gamma;
        }
        for (idx, (sk, yk, rhok)) in history.iter().enumerate() {
            let beta = rhok * dot(yk, &q);
            for (qi, si) in q.iter_mut().zip(sk) {
                *qi += (alpha[idx] - beta) * si;
            }
        }
        for (d, qi) in dk.iter_mut().zip(&q) {
            *d = -qi;
        }
        clip_direction(&mut dk, &xk, lower, upper);
        if dot(&dk, &gk) >= 0.0 {
            history.clear();
            for (d, g) in dk.iter_mut().zip(&gk) {
                *d = -g;
            }
            clip_direction(&mut dk, &xk, lower, upper);
        }
        let dmax = dk.iter().fold(0.0f64, |a, d| a.max(d.abs()));
        if dmax <= 0.0 {
            converged = true;
            break;
        }
        let mut t = if history.is_empty() {
            (opts.max_step / dmax).min(1.0)
        } else {
            1.0_f64.min(4.0 * opts.max_step / dmax)
        };
        // Backtracking Armijo line search along the projected path.
        let mut accepted = None;
        for _ in 0..MAX_BACKTRACKS {
            for i in 0..m {
                x_trial[i] = xk[i] + t * dk[i];
            }
            project(&mut x_trial, lower, upper);
            let decrease: f64 = gk
                .iter()
                .zip(x_trial.iter().zip(&xk))
                .map(|(g, (xt, x))| g * (xt - x))
                .sum();
            let ft = f(&x_trial, &mut g_trial);
            evaluations += 1;
            if ft.is_finite() && ft <= fk + C1 * decrease {
                accepted = Some(ft);
                break;
            }
            t *= 0.5;
        }
        let Some(f_new) = accepted else {
            // No progress possible along this direction: restart from steepest descent once.
            if history.is_empty() {
                break;
            }
            history.clear();
            continue;
        };
        let sk: Vec<f64> = x_trial.iter().zip(&xk).map(|(a, b)| a - b).collect();
        let yk: Vec<f64> = g_trial.iter().zip(&gk).map(|(a, b)| a - b).collect();
        let sy = dot(&sk, &yk);
        if sy > 1e-12 * dot(&yk, &yk).max(f64::MIN_POSITIVE) {
            if history.len() == opts.memory {
                history.pop_front();
            }
            history.push_back((sk, yk, 1.0 / sy));
        }
        let rel = (fk - f_new) / fk.abs().max(f_new.abs()).max(1.0);
        xk.copy_from_slice(&x_trial);
        gk.copy_from_slice(&g_trial);
        fk = f_new;
        if rel <= opts.ftol {
            converged = true;
            break;
        }
    }
    LbfgsbResult {
        x: xk,
        f: fk,
        iterations,
        evaluations,
        converged,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rosenbrock(x: &[f64], g: &mut [f64]) -> f64 {
        let (a, b) = (x[0], x[1]);
        g[0] = -2.0 * (1.0 - a) - 400.0 * a * (b - a * a);
        g[1] = 200.0 * (b - a * a);
        (1.0 - a).powi(2) + 100.0 * (b - a * a).powi(2)
    }

    #[test]
    fn finds_the_unconstrained_rosenbrock_minimum() {
        let opts = LbfgsbOptions {
            max_iter: 500,
            ftol: 0.0,
            pgtol: 1e-9,
            ..Default::default()
        };
        let r = minimize(rosenbrock, &[-1.2, 1.0], &[-5.0, -5.0], &[5.0, 5.0], &opts);
        assert!(r.converged);
        assert!(
            (r.x[0] - 1.0).abs() < 1e-6 && (r.x[1] - 1.0).abs() < 1e-6,
            "{r:?}"
        );
    }

    #[test]
    fn stops_on_an_active_bound() {
        // Minimum of the unconstrained problem at (1, 1) lies outside x0 <= 0.5; the
        // constrained minimum is (0.5, 0.25).
        let opts = LbfgsbOptions {
            max_iter: 500,
            pgtol: 1e-9,
            ftol: 0.0,
            ..Default::default()
        };
        let r = minimize(rosenbrock, &[-1.0, 2.0], &[-5.0, -5.0], &[0.5, 5.0], &opts);
        assert!((r.x[0] - 0.5).abs() < 1e-9, "{r:?}");
        assert!((r.x[1] - 0.25).abs() < 1e-6, "{r:?}");
    }

    #[test]
    fn treats_non_finite_values_as_failed_trials() {
        // f = x^2 but undefined for x < 0.3: the minimum on [0.3, 2] found from the right.
        let f = |x: &[f64], g: &mut [f64]| {
            g[0] = 2.0 * x[0];
            if x[0] < 0.3 { f64::NAN } else { x[0] * x[0] }
        };
        let r = minimize(f, &[1.5], &[-2.0], &[2.0], &LbfgsbOptions::default());
        assert!(r.x[0] >= 0.3 && r.x[0] < 0.4, "{r:?}");
    }
}
