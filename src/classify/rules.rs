//! The four decision rules of paper section III-B, as SPEC 6 pins them.
//!
//! Evaluated after every sample once `step >= warmup` (steps count from 1):
//! - absolute elimination: `p_n < theta_elim`;
//! - window elimination (`step >= window`): `W_n < rho_elim * max_i W_i`, where
//!   `W_n = sum of p_n over the last window samples` (the windowed form of eq. 13);
//! - absolute nomination: `max p_n >= theta_nom`;
//! - window nomination (`step >= window`): `W_best >= rho_nom * W_second`.
//!
//! - revocation (an option, off when `revoke_below = 0`, the paper's final nominations):
//!   after a nomination the probabilities keep being computed; when the nominated condition's
//!   `p_n` stays below `revoke_below` for `window` consecutive samples the nomination is
//!   revoked, and the rules above apply again from the next sample (the condition stays
//!   active and may be nominated again).
//!
//! Order: eliminations first (the best condition is never eliminated), then renormalise over
//! the remaining conditions, then nominations; one remaining condition is nominated. The
//! window holds the renormalised probabilities, so an eliminated condition's `W` is frozen and
//! no longer compared.

use serde::{Deserialize, Serialize};

/// Every parameter of the decision rules. Stored in a model, overridable per session.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DecisionParams {
    /// No rule fires before this many samples.
    pub warmup: usize,
    /// Absolute elimination threshold on `p_n`.
    pub theta_elim: f64,
    /// Window elimination ratio against the best window sum.
    pub rho_elim: f64,
    /// Absolute nomination threshold on `max p_n`.
    pub theta_nom: f64,
    /// Window nomination ratio of best to second-best window sum.
    pub rho_nom: f64,
    /// Window length `m` in samples.
    pub window: usize,
    /// Exponent `s` applied to the similarity before normalising: `p_n ~ score_n^s` (for
    /// `paper`, `d_M^-s`; for softmax, a temperature divided by `s`). 1 is the paper's eq. 12;
    /// larger values sharpen the probabilities of many similar conditions.
    pub sharpness: f64,
    /// Revocation threshold: a nomination is revoked when the nominated condition's `p_n`
    /// stays below this for `window` samples; 0 never revokes (the paper's rule).
    pub revoke_below: f64,
}

impl Default for DecisionParams {
    fn default() -> Self {
        Self {
            warmup: 10,
            theta_elim: 0.02,
            rho_elim: 0.3,
            theta_nom: 0.9,
            rho_nom: 3.0,
            window: 20,
            sharpness: 1.0,
            revoke_below: 0.0,
        }
    }
}

/// A partial override of [`DecisionParams`], e.g. from a session's query string.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DecisionOverrides {
    pub warmup: Option<usize>,
    pub theta_elim: Option<f64>,
    pub rho_elim: Option<f64>,
    pub theta_nom: Option<f64>,
    pub rho_nom: Option<f64>,
    pub window: Option<usize>,
    pub sharpness: Option<f64>,
    pub revoke_below: Option<f64>,
}

/// Why a parameter set is unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("decision parameter `{field}` = {value}: {reason}")]
pub struct InvalidParam {
    pub field: &'static str,
    pub value: f64,
    pub reason: &'static str,
}

impl DecisionParams {
    /// Applies `overrides` and validates the result.
    pub fn with(self, o: &DecisionOverrides) -> Result<Self, InvalidParam> {
        let p = Self {
            warmup: o.warmup.unwrap_or(self.warmup),
            theta_elim: o.theta_elim.unwrap_or(self.theta_elim),
            rho_elim: o.rho_elim.unwrap_or(self.rho_elim),
            theta_nom: o.theta_nom.unwrap_or(self.theta_nom),
            rho_nom: o.rho_nom.unwrap_or(self.rho_nom),
            window: o.window.unwrap_or(self.window),
            sharpness: o.sharpness.unwrap_or(self.sharpness),
            revoke_below: o.revoke_below.unwrap_or(self.revoke_below),
        };
        p.validate()?;
        Ok(p)
    }

    /// Checks ranges: probabilities in `[0, 1]`, ratios finite and non-negative, window >= 1.
    pub fn validate(&self) -> Result<(), InvalidParam> {
        let bad = |field, value, reason| {
            Err(InvalidParam {
                field,
                value,
                reason,
            })
        };
        if !(0.0..=1.0).contains(&self.theta_elim) {
            return bad("theta_elim", self.theta_elim, "must be in [0, 1]");
        }
        if !(0.0..=1.0).contains(&self.theta_nom) {
            return bad("theta_nom", self.theta_nom, "must be in [0, 1]");
        }
        if !(self.rho_elim.is_finite() && self.rho_elim >= 0.0) {
            return bad("rho_elim", self.rho_elim, "must be finite and >= 0");
        }
        if !(self.rho_nom.is_finite() && self.rho_nom >= 1.0) {
            return bad("rho_nom", self.rho_nom, "must be finite and >= 1");
        }
        if !(self.sharpness.is_finite() && self.sharpness > 0.0 && self.sharpness <= 100.0) {
            return bad("sharpness", self.sharpness, "must be in (0, 100]");
        }
        if !(0.0..1.0).contains(&self.revoke_below) {
            return bad("revoke_below", self.revoke_below, "must be in [0, 1)");
        }
        if self.window == 0 || self.window > MAX_WINDOW {
            return bad("window", self.window as f64, "must be in 1..=10000");
        }
        Ok(())
    }
}

/// Largest accepted window, so that a session's ring buffer stays small.
pub const MAX_WINDOW: usize = 10_000;

/// Which rule fired.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Rule {
    AbsoluteElimination,
    WindowElimination,
    AbsoluteNomination,
    WindowNomination,
    LastRemaining,
    /// The nominated condition's probability stayed below `revoke_below` for a window.
    Revocation,
}

/// A decision: a condition eliminated or nominated at a step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Decision {
    Eliminated { condition: usize, rule: Rule },
    Nominated { condition: usize, rule: Rule },
    Revoked { condition: usize, rule: Rule },
}

/// Rule state of one stream: the active set, the window ring and the running integral.
#[derive(Debug, Clone)]
pub struct RuleState {
    params: DecisionParams,
    active: Vec<bool>,
    /// `window x n` ring of renormalised probabilities, row `step % window`.
    ring: Vec<f64>,
    window_sum: Vec<f64>,
    integral: Vec<f64>,
    step: usize,
    nominated: Option<usize>,
    /// Consecutive samples the nominated condition has been below `revoke_below`.
    below: usize,
}

impl RuleState {
    pub fn new(n: usize, params: DecisionParams) -> Self {
        Self {
            params,
            active: vec![true; n],
            ring: vec![0.0; n * params.window],
            window_sum: vec![0.0; n],
            integral: vec![0.0; n],
            step: 0,
            nominated: None,
            below: 0,
        }
    }

    pub fn params(&self) -> &DecisionParams {
        &self.params
    }

    pub fn active(&self) -> &[bool] {
        &self.active
    }

    pub fn nominated(&self) -> Option<usize> {
        self.nominated
    }

    /// Whether the rules still need every active condition's probabilities: before a
    /// nomination, or after one when it may be revoked.
    pub fn tracking(&self) -> bool {
        self.nominated.is_none() || self.params.revoke_below > 0.0
    }

    /// Samples seen so far.
    pub fn step(&self) -> usize {
        self.step
    }

    /// Integral of `p_n` over every sample seen (eq. 13), for the argmax answer.
    pub fn integral(&self) -> &[f64] {
        &self.integral
    }

    /// Argmax of the integral among the active conditions (first on ties).
    pub fn integral_argmax(&self) -> usize {
        argmax(&self.integral, &self.active).unwrap_or(0)
    }

    /// Current answer: the nominated condition, else the integral's argmax.
    pub fn answer(&self) -> usize {
        self.nominated.unwrap_or_else(|| self.integral_argmax())
    }

    /// Resets to the first sample of a new trajectory.
    pub fn reset(&mut self) {
        self.active.iter_mut().for_each(|a| *a = true);
        self.ring.iter_mut().for_each(|v| *v = 0.0);
        self.window_sum.iter_mut().for_each(|v| *v = 0.0);
        self.integral.iter_mut().for_each(|v| *v = 0.0);
        self.step = 0;
        self.nominated = None;
        self.below = 0;
    }

    /// One sample. `p` holds the probabilities of the active conditions (inactive entries are
    /// ignored) and is renormalised in place after eliminations; decisions are pushed to `out`
    /// in the order they happen. Once a condition is nominated only revocation is checked
    /// (and nothing at all when it is off).
    pub fn update(&mut self, p: &mut [f64], out: &mut Vec<Decision>) {
        if let Some(nominated) = self.nominated {
            if self.tracking() {
                self.update_nominated(nominated, p, out);
            }
            return;
        }
        let n = self.active.len();
        debug_assert_eq!(p.len(), n);
        self.step += 1;
        let step = self.step;
        let params = self.params;
        let window_full = step >= params.window;
        let armed = step >= params.warmup;
        for (i, v) in p.iter_mut().enumerate() {
            if !self.active[i] {
                *v = 0.0;
            }
        }
        // Window sums include this sample (before renormalisation, which changes nothing for
        // the best condition's rank).
        let Some(best) = argmax(p, &self.active) else {
            return;
        };
        if armed {
            let max_w = self.max_window_sum_with(p);
            for i in 0..n {
                if !self.active[i] || i == best {
                    continue;
                }
                let rule = if p[i] < params.theta_elim {
                    Some(Rule::AbsoluteElimination)
                } else if window_full && self.window_sum_with(i, p) < params.rho_elim * max_w {
                    Some(Rule::WindowElimination)
                } else {
                    None
                };
                if let Some(rule) = rule {
                    self.active[i] = false;
                    p[i] = 0.0;
                    out.push(Decision::Eliminated { condition: i, rule });
                }
            }
        }
        let total: f64 = p.iter().sum();
        if total > 0.0 {
            p.iter_mut().for_each(|v| *v /= total);
        }
        self.push_window(p);
        for (acc, v) in self.integral.iter_mut().zip(&p[..n]) {
            *acc += v;
        }
        if !armed {
            return;
        }
        let remaining = self.active.iter().filter(|a| **a).count();
        let rule = if remaining == 1 {
            Some(Rule::LastRemaining)
        } else if p[best] >= params.theta_nom {
            Some(Rule::AbsoluteNomination)
        } else if window_full && self.window_best_over_second(best, params.rho_nom) {
            Some(Rule::WindowNomination)
        } else {
            None
        };
        if let Some(rule) = rule {
            self.nominated = Some(best);
            self.below = 0;
            out.push(Decision::Nominated {
                condition: best,
                rule,
            });
        }
    }

    /// A sample after nomination with revocation on: the window and integral go on, and the
    /// nomination is revoked after `window` samples in a row below `revoke_below`.
    fn update_nominated(&mut self, nominated: usize, p: &mut [f64], out: &mut Vec<Decision>) {
        self.step += 1;
        for (i, v) in p.iter_mut().enumerate() {
            if !self.active[i] {
                *v = 0.0;
            }
        }
        self.push_window(p);
        for (acc, v) in self.integral.iter_mut().zip(p.iter()) {
            *acc += v;
        }
        if p[nominated] < self.params.revoke_below {
            self.below += 1;
        } else {
            self.below = 0;
        }
        if self.below >= self.params.window {
            self.nominated = None;
            self.below = 0;
            out.push(Decision::Revoked {
                condition: nominated,
                rule: Rule::Revocation,
            });
        }
    }

    fn row(&self, step: usize) -> usize {
        (step % self.params.window) * self.active.len()
    }

    /// `W_i` over the last `window` samples, counting `p` as the newest.
    fn window_sum_with(&self, i: usize, p: &[f64]) -> f64 {
        // The slot about to be overwritten holds the sample that drops out of the window.
        let oldest = self.ring[self.row(self.step) + i];
        self.window_sum[i] - oldest + p[i]
    }

    fn max_window_sum_with(&self, p: &[f64]) -> f64 {
        (0..self.active.len())
            .filter(|&i| self.active[i])
            .map(|i| self.window_sum_with(i, p))
            .fold(f64::NEG_INFINITY, f64::max)
    }

    fn push_window(&mut self, p: &[f64]) {
        let row = self.row(self.step);
        for (i, &v) in p.iter().enumerate() {
            self.window_sum[i] += v - self.ring[row + i];
            self.ring[row + i] = v;
        }
    }

    fn window_best_over_second(&self, best: usize, rho: f64) -> bool {
        let w_best = self.window_sum[best];
        let second = (0..self.active.len())
            .filter(|&i| self.active[i] && i != best)
            .map(|i| self.window_sum[i])
            .fold(f64::NEG_INFINITY, f64::max);
        second.is_finite() && w_best >= rho * second
    }
}

/// Index of the largest active value, first on ties; `None` when nothing is active.
pub fn argmax(values: &[f64], active: &[bool]) -> Option<usize> {
    let mut best: Option<usize> = None;
    for (i, &v) in values.iter().enumerate() {
        if active[i] && best.is_none_or(|b| v > values[b]) {
            best = Some(i);
        }
    }
    best
}

#[cfg(test)]
mod tests;
