//! Choosing a model's decision parameters (SPEC 6's rules: warmup, elimination and nomination
//! thresholds, window, sharpness) and, for `auto`, its similarity from its own training data,
//! so that they hold on recordings the model has never seen.
//!
//! # Recording
//! Every training trajectory is streamed through a classifier built from the *other* blocks
//! of trajectories, with the rules switched off, and the per-sample log-scores of every
//! condition are recorded. The decision rules only see those scores (renormalised over the
//! conditions still active), so the recording is re-run offline under every candidate
//! [`DecisionParams`] of a grid without touching the search again.
//!
//! # Why held-out halves, a lower bound and a plateau (the default, `HalvesBoundPlateau`)
//! Consecutive recordings (in id order, [`crate::dataset::id_order`]) are far closer to each
//! other than to recordings of another block or day: the ipromps objects were recorded one block
//! each, the forearm IMU drifts between blocks. Leaving one trajectory out leaves its neighbours
//! in, so 15-50 trajectories per condition find many settings at 100 % and the earliest of them
//! nominates far too early on new data. Measured on every real set with conditions, time-ordered
//! 60/40 (`handover evaluate --split ordered --baselines`, RESULTS.md "Choosing the
//! calibration"), three changes together:
//!
//! - **Held-out halves**: each condition's trajectories in id order are cut into an earlier and
//!   a later half; each half of every condition is held out at once and streamed through a
//!   classifier of the other half. A held-out trajectory is then as far from what the
//!   classifier knows as tomorrow's recordings are from today's. [`BLOCKS`] consecutive blocks
//!   (`Blocked*`) leave the held-out block's neighbours in the adjacent blocks and measured no
//!   better than leave-one-out.
//! - **A lower confidence bound of nomination precision**: the precision of a setting is
//!   `k / m` (m trajectories nominated, k of them correctly, SPEC 7); with m of 15-50 the point
//!   estimate is 1 for many settings by chance. The Wilson score lower bound
//!   `(p + z^2/2m - z sqrt(p(1-p)/m + z^2/4m^2)) / (1 + z^2/m)` with `z = 1.645` (one-sided
//!   95 %) is what the setting is credited with.
//! - **The middle of a plateau**: a setting counts as meeting the bound only if every
//!   neighbour in the grid (one step of one parameter) does too; its credited bound is the
//!   lowest of theirs. The earliest edge of a plateau of good settings is where precision is
//!   about to fall; one step inside it holds when the data move a little.
//!
//! **`target_precision`** (default 0.95; fit options, model record, `--target-precision`) picks
//! the earliest-nominating setting whose credited bound meets it. With m held-out nominations,
//! all correct, the bound is `m / (m + z^2)`: below 0.95 for m < 52, so with fewer than 52
//! training trajectories (the 60 % training parts of the ipromps 2017 sets have 33) no setting
//! can meet it. Then the setting with the highest credited bound wins, then the earliest, and
//! the model says so (`calibration.target_met: false`): it is the setting the held-out halves
//! trust most, and on the time-ordered test parts its nominations were all correct on every
//! real set, while not nominating at all (measured too) gave the same accuracy with no early
//! decision and no prediction. A user who needs the guarantee checks `target_met`; one who
//! accepts a weaker one lowers the target. The caller's setting (grid candidate 0, the
//! built-in defaults unless overridden) is not tuned on the data and has no grid neighbours, so
//! it is credited with its own bound; it was the one kept on three of the five real sets and on
//! synthetic data.
//!
//! The former default, `LeaveOneOut` (leave one trajectory out, most accurate then earliest),
//! and the intermediate methods stay selectable (`--calibration-method`); RESULTS.md keeps the
//! record of each.
//!
//! # Similarity (`auto`)
//! With [`Similarity::Auto`] the same recordings are made for `kinematic`, `dtw`, `nearest`
//! and `softmax`; each gets its parameters by the rule above, and the similarity whose choice
//! has the highest mean held-out accuracy over the observed fractions 0.2-1.0 (SPEC 7) wins,
//! ties to the higher precision bound, then the earlier nomination. Every similarity's scores
//! are stored in the model's calibration.
//!
//! # Revocation
//! The grid is searched with revocation off (the paper's final nominations). On the chosen
//! setting `revoke_below` is then tried at each of [`REVOKE_BELOW`]; a value is kept when it
//! raises the mean held-out accuracy over the observed fractions without pushing the precision
//! bound below the one credited (or the target, if lower). So revocation is on for a model
//! only where it measured better on its own held-out blocks.
//!
//! For `paper` the classifier kernel's hyperparameters come from the GP fitted on all
//! trajectories (refitting per held-out block would cost a full fit each); the search and the
//! similarity of the held-out trajectory never see it.

use std::collections::BTreeMap;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::similarity::normalise;
use super::{Classifier, ConditionIndex, Decision, DecisionParams, RuleState, Similarity, sharpen};
use crate::cancel::{Cancel, Cancelled};
use crate::dataset::id_order;

/// Observed fractions at which accuracy is scored (SPEC 7, as in [`crate::evaluate`]).
pub const FRACTIONS: [f64; 5] = [0.2, 0.4, 0.6, 0.8, 1.0];

/// Default `target_precision`: the Wilson lower bound of nomination precision a setting must
/// reach.
pub const DEFAULT_TARGET_PRECISION: f64 = 0.95;

/// Consecutive blocks per condition in blocked cross-validation.
pub const BLOCKS: usize = 5;

/// One-sided 95 % normal quantile of the Wilson bound.
pub const WILSON_Z: f64 = 1.645;

/// Revocation thresholds tried on the chosen setting (0, off, is the setting itself).
pub const REVOKE_BELOW: [f64; 3] = [0.1, 0.3, 0.5];

/// The similarities `auto` chooses among.
pub const AUTO_CANDIDATES: [Similarity; 4] = [
    Similarity::KINEMATIC_DEFAULT,
    Similarity::Dtw { temperature: 0.05 },
    Similarity::Nearest,
    Similarity::Softmax { temperature: 0.05 },
];

/// How calibration holds out trajectories and picks a setting (the default and why: the
/// module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// Leave one trajectory out; the most accurate setting, then the earliest (the rule before
    /// held-out halves; early and over-confident on recordings of later blocks).
    LeaveOneOut,
    /// Blocked cross-validation; the most accurate setting, then the earliest.
    BlockedAccuracy,
    /// Blocked cross-validation; the earliest setting whose Wilson bound meets the target.
    BlockedBound,
    /// As `BlockedBound`, a setting credited with the lowest bound of its grid neighbours.
    BlockedBoundPlateau,
    /// Two blocks (each condition's earlier and later half in id order, each held out in
    /// turn); the most accurate setting, then the earliest.
    HalvesAccuracy,
    /// Two blocks as `HalvesAccuracy`; chosen as `BlockedBoundPlateau`. The default.
    #[default]
    HalvesBoundPlateau,
}

/// How one setting scored on the held-out recordings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scores {
    /// Final accuracy and the accuracy after each observed fraction (keys "0.2" .. "1.0").
    pub accuracy: f64,
    pub accuracy_at: BTreeMap<String, f64>,
    /// Mean nomination point (never nominated counts as 1).
    pub mean_nomination_fraction: f64,
    /// Fraction of trajectories nominated, and the precision of those nominations.
    pub nominated_fraction: f64,
    pub nomination_precision: f64,
    /// Wilson lower bound of the precision (credited bound: over the plateau, where used).
    pub precision_lower_bound: f64,
    /// Revocations per trajectory.
    #[serde(default)]
    pub revocations_per_trajectory: f64,
}

/// One similarity's best setting, as `auto` compared them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimilarityScores {
    pub similarity: Similarity,
    pub params: DecisionParams,
    pub scores: Scores,
}

/// What calibration chose and how the choice scored, stored in the model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// The thresholds chosen (also the model's decision defaults).
    pub params: DecisionParams,
    /// The similarity chosen (the requested one unless `auto`).
    #[serde(default)]
    pub similarity: Option<Similarity>,
    #[serde(default = "Method::leave_one_out")]
    pub method: Method,
    #[serde(default)]
    pub target_precision: Option<f64>,
    /// Whether the chosen setting's credited bound meets `target_precision`.
    #[serde(default)]
    pub target_met: Option<bool>,
    /// Held-out accuracy and mean nomination fraction with the chosen thresholds.
    #[serde(alias = "loo_accuracy")]
    pub cv_accuracy: f64,
    #[serde(alias = "loo_mean_nomination_fraction")]
    pub cv_mean_nomination_fraction: f64,
    /// Every score of the chosen setting.
    #[serde(default)]
    pub scores: Option<Scores>,
    /// The same two numbers with the built-in defaults, for comparison.
    #[serde(alias = "default_loo_accuracy")]
    pub default_cv_accuracy: f64,
    #[serde(alias = "default_loo_mean_nomination_fraction")]
    pub default_cv_mean_nomination_fraction: f64,
    /// `auto` only: each candidate similarity's best setting and its scores.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub similarities: Vec<SimilarityScores>,
    /// Held-out trajectories (conditions with a single trajectory cannot be held out).
    pub trajectories: usize,
    /// Candidate parameter sets tried (per similarity).
    pub candidates: usize,
}

impl Method {
    fn leave_one_out() -> Self {
        Method::LeaveOneOut
    }

    /// Consecutive blocks per condition the method holds out in turn (`None`: one trajectory
    /// at a time).
    pub fn blocks(self) -> Option<usize> {
        match self {
            Method::LeaveOneOut => None,
            Method::BlockedAccuracy | Method::BlockedBound | Method::BlockedBoundPlateau => {
                Some(BLOCKS)
            }
            Method::HalvesAccuracy | Method::HalvesBoundPlateau => Some(2),
        }
    }

    /// Whether the method chooses by the precision bound (else by accuracy).
    pub fn bounded(self) -> bool {
        matches!(
            self,
            Method::BlockedBound | Method::BlockedBoundPlateau | Method::HalvesBoundPlateau
        )
    }
}

/// One held-out trajectory's recorded log-scores, `len x n` row-major.
#[derive(Debug, Clone)]
pub struct Recording {
    pub truth: usize,
    pub len: usize,
    pub log_scores: Vec<f64>,
}

/// The answer and nomination a parameter set gives on one recording.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Simulated {
    pub answer: usize,
    /// Condition and 1-based step of the nomination in force at the end.
    pub nomination: Option<(usize, usize)>,
    /// Answer after `ceil(f T)` samples for each of [`FRACTIONS`].
    pub answers_at: [usize; 5],
    pub revocations: usize,
}

/// Held-out parts: `(condition, trajectory)` pairs per part. Leave-one-out makes one part per
/// trajectory; blocked makes [`Method::blocks`] parts, block `b` of each condition's id order
/// in part `b`. Conditions with one trajectory are never held out.
fn parts(
    conditions: &[ConditionIndex],
    ids: &[Vec<String>],
    method: Method,
) -> Vec<Vec<(usize, usize)>> {
    let holdable = |c: &ConditionIndex| c.trajectories.len() >= 2;
    match method.blocks() {
        None => conditions
            .iter()
            .enumerate()
            .filter(|(_, c)| holdable(c))
            .flat_map(|(n, c)| (0..c.trajectories.len()).map(move |j| vec![(n, j)]))
            .collect(),
        Some(blocks) => {
            let mut parts = vec![Vec::new(); blocks];
            for (n, c) in conditions.iter().enumerate().filter(|(_, c)| holdable(c)) {
                let len = c.trajectories.len();
                let order = match ids.get(n) {
                    Some(ids) if ids.len() == len => id_order(ids),
                    _ => (0..len).collect(),
                };
                for (rank, &j) in order.iter().enumerate() {
                    parts[rank * blocks / len].push((n, j));
                }
            }
            parts.retain(|p| !p.is_empty());
            parts
        }
    }
}

/// Streams every held-out trajectory of `conditions` through a classifier of the trajectories
/// not held out with it and records its log-scores. `ids` are the trajectory ids per condition
/// (their order is the recording order); parts run in parallel.
pub fn record(
    conditions: &[ConditionIndex],
    ids: &[Vec<String>],
    similarity: Similarity,
    method: Method,
) -> Vec<Recording> {
    let silent = DecisionParams {
        warmup: usize::MAX,
        ..DecisionParams::default()
    };
    let parts = parts(conditions, ids, method);
    let per_part: Vec<Vec<Recording>> = parts
        .par_iter()
        .map(|part| {
            let mut rest = conditions.to_vec();
            let mut held = Vec::new();
            // Remove from the back so that earlier indices stay valid.
            let mut sorted = part.clone();
            sorted.sort_unstable_by(|a, b| b.cmp(a));
            for &(n, j) in &sorted {
                held.push((n, rest[n].trajectories.remove(j)));
            }
            held.reverse();
            let classifier = Classifier::new(rest, similarity, silent);
            let k = conditions.len();
            held.into_iter()
                .map(|(n, traj)| {
                    let mut stream = classifier.stream(silent);
                    let mut decisions = Vec::new();
                    let mut log_scores = Vec::with_capacity(traj.len() * k);
                    for (pose, &t) in traj.poses().iter().zip(traj.times()) {
                        classifier.update(&mut stream, pose, t, &mut decisions);
                        log_scores.extend_from_slice(stream.log_scores());
                    }
                    Recording {
                        truth: n,
                        len: traj.len(),
                        log_scores,
                    }
                })
                .collect()
        })
        .collect();
    per_part.into_iter().flatten().collect()
}

/// Runs the decision rules with `params` over a recording, exactly as a live stream would.
pub fn simulate(recording: &Recording, n: usize, params: DecisionParams) -> Simulated {
    let len = recording.len;
    let checkpoints = FRACTIONS.map(|f| ((f * len as f64).ceil() as usize).clamp(1, len));
    let mut rules = RuleState::new(n, params);
    let mut p = vec![0.0; n];
    let mut decisions = Vec::new();
    let mut answers_at = [0; 5];
    let mut nomination = None;
    let mut revocations = 0;
    for step in 0..len {
        if rules.tracking() {
            let row = &recording.log_scores[step * n..(step + 1) * n];
            sharpen(row, rules.active(), params.sharpness, &mut p);
            normalise(&mut p, rules.active());
            decisions.clear();
            rules.update(&mut p, &mut decisions);
            for d in &decisions {
                match *d {
                    Decision::Nominated { condition, .. } => {
                        nomination = Some((condition, step + 1))
                    }
                    Decision::Revoked { .. } => {
                        nomination = None;
                        revocations += 1;
                    }
                    Decision::Eliminated { .. } => {}
                }
            }
        }
        for (c, &at) in checkpoints.iter().enumerate() {
            if at == step + 1 {
                answers_at[c] = rules.answer();
            }
        }
    }
    Simulated {
        answer: rules.answer(),
        nomination,
        answers_at,
        revocations,
    }
}

/// Wilson score lower bound of a proportion `k / m` at normal quantile `z`; 0 when `m = 0`.
pub fn wilson_lower_bound(k: usize, m: usize, z: f64) -> f64 {
    if m == 0 {
        return 0.0;
    }
    let m_f = m as f64;
    let p = k as f64 / m_f;
    let z2 = z * z;
    let centre = p + z2 / (2.0 * m_f);
    let margin = z * (p * (1.0 - p) / m_f + z2 / (4.0 * m_f * m_f)).sqrt();
    ((centre - margin) / (1.0 + z2 / m_f)).max(0.0)
}

/// Scores of `params` over `recordings` (`n` conditions).
pub fn score(recordings: &[Recording], n: usize, params: DecisionParams) -> Scores {
    let count = recordings.len().max(1) as f64;
    let (mut correct, mut fraction, mut revocations) = (0usize, 0.0, 0usize);
    let (mut nominated, mut nominated_correct) = (0usize, 0usize);
    let mut at = [0usize; 5];
    for r in recordings {
        let s = simulate(r, n, params);
        correct += (s.answer == r.truth) as usize;
        for (c, &a) in s.answers_at.iter().enumerate() {
            at[c] += (a == r.truth) as usize;
        }
        revocations += s.revocations;
        match s.nomination {
            Some((condition, step)) => {
                nominated += 1;
                nominated_correct += (condition == r.truth) as usize;
                fraction += step as f64 / r.len as f64;
            }
            None => fraction += 1.0,
        }
    }
    Scores {
        accuracy: correct as f64 / count,
        accuracy_at: FRACTIONS
            .iter()
            .zip(at)
            .map(|(f, hits)| (format!("{f:.1}"), hits as f64 / count))
            .collect(),
        mean_nomination_fraction: fraction / count,
        nominated_fraction: nominated as f64 / count,
        nomination_precision: if nominated == 0 {
            0.0
        } else {
            nominated_correct as f64 / nominated as f64
        },
        precision_lower_bound: wilson_lower_bound(nominated_correct, nominated, WILSON_Z),
        revocations_per_trajectory: revocations as f64 / count,
    }
}

impl Scores {
    /// Mean accuracy over the observed fractions 0.2-1.0.
    pub fn mean_accuracy_at(&self) -> f64 {
        self.accuracy_at.values().sum::<f64>() / self.accuracy_at.len().max(1) as f64
    }
}

/// The candidate grid: every combination of a few values per parameter. Axis order and values
/// are [`grid_axes`]; [`Grid::neighbours`] finds the settings one step away.
#[derive(Debug, Clone)]
pub struct Grid {
    /// Candidate 0 is the base (the caller's parameters); then the product of the axes.
    pub candidates: Vec<DecisionParams>,
    lens: Vec<usize>,
}

/// Values per parameter: sharpness, warmup, window, theta_nom, rho_nom, theta_elim, rho_elim;
/// all with `revoke_below` 0 (revocation is tried on the chosen setting, [`REVOKE_BELOW`]).
type Axes = (
    [f64; 5],
    [usize; 2],
    [usize; 3],
    [f64; 4],
    [f64; 3],
    [f64; 3],
    [f64; 3],
);

fn grid_axes() -> Axes {
    (
        [1.0, 2.0, 4.0, 8.0, 16.0],
        [5, 15],
        [10, 20, 40],
        [0.6, 0.75, 0.9, 0.97],
        [2.0, 3.0, 5.0],
        [0.0, 0.02, 0.05],
        [0.0, 0.1, 0.3],
    )
}

impl Grid {
    pub fn new(base: DecisionParams) -> Self {
        let (sharpness, warmup, window, theta_nom, rho_nom, theta_elim, rho_elim) = grid_axes();
        let mut candidates = vec![base];
        for &sharpness in &sharpness {
            for &warmup in &warmup {
                for &window in &window {
                    for &theta_nom in &theta_nom {
                        for &rho_nom in &rho_nom {
                            for &theta_elim in &theta_elim {
                                for &rho_elim in &rho_elim {
                                    candidates.push(DecisionParams {
                                        warmup,
                                        window,
                                        theta_nom,
                                        rho_nom,
                                        theta_elim,
                                        rho_elim,
                                        sharpness,
                                        revoke_below: 0.0,
                                    });
                                }
                            }
                        }
                    }
                }
            }
        }
        Self {
            candidates,
            lens: vec![
                sharpness.len(),
                warmup.len(),
                window.len(),
                theta_nom.len(),
                rho_nom.len(),
                theta_elim.len(),
                rho_elim.len(),
            ],
        }
    }

    /// Candidates one step along one axis from candidate `i` (none for the base).
    pub fn neighbours(&self, i: usize) -> Vec<usize> {
        if i == 0 {
            return Vec::new();
        }
        let mut index = i - 1;
        let mut digits = vec![0; self.lens.len()];
        for (d, &len) in digits.iter_mut().zip(&self.lens).rev() {
            *d = index % len;
            index /= len;
        }
        let mut out = Vec::new();
        for axis in 0..self.lens.len() {
            for step in [-1i64, 1] {
                let v = digits[axis] as i64 + step;
                if v < 0 || v >= self.lens[axis] as i64 {
                    continue;
                }
                let mut flat = 0;
                for (a, &len) in self.lens.iter().enumerate() {
                    let d = if a == axis { v as usize } else { digits[a] };
                    flat = flat * len + d;
                }
                out.push(flat + 1);
            }
        }
        out
    }
}

/// Index of the chosen candidate under `method`, and the bound it is credited with.
pub fn choose(grid: &Grid, scores: &[Scores], method: Method, target: f64) -> (usize, f64) {
    const EPS: f64 = 1e-12;
    let earlier = |a: &Scores, b: &Scores| {
        a.mean_nomination_fraction < b.mean_nomination_fraction - EPS
            || ((a.mean_nomination_fraction - b.mean_nomination_fraction).abs() <= EPS
                && a.accuracy > b.accuracy + EPS)
    };
    match method {
        Method::LeaveOneOut | Method::BlockedAccuracy | Method::HalvesAccuracy => {
            // Best accuracy first, then earliest nomination; the base wins ties.
            let mut best = 0;
            for (i, s) in scores.iter().enumerate() {
                let b = &scores[best];
                if s.accuracy > b.accuracy + EPS
                    || ((s.accuracy - b.accuracy).abs() <= EPS
                        && s.mean_nomination_fraction < b.mean_nomination_fraction - EPS)
                {
                    best = i;
                }
            }
            (best, scores[best].precision_lower_bound)
        }
        Method::BlockedBound | Method::BlockedBoundPlateau | Method::HalvesBoundPlateau => {
            let credited: Vec<f64> = (0..scores.len())
                .map(|i| {
                    let own = scores[i].precision_lower_bound;
                    if method == Method::BlockedBound {
                        own
                    } else {
                        grid.neighbours(i)
                            .iter()
                            .map(|&j| scores[j].precision_lower_bound)
                            .fold(own, f64::min)
                    }
                })
                .collect();
            let meets = |i: usize| credited[i] >= target - EPS;
            let mut best: Option<usize> = None;
            for i in 0..scores.len() {
                let better = match best {
                    None => true,
                    Some(b) => match (meets(i), meets(b)) {
                        (true, false) => true,
                        (false, true) => false,
                        (true, true) => earlier(&scores[i], &scores[b]),
                        (false, false) => {
                            credited[i] > credited[b] + EPS
                                || ((credited[i] - credited[b]).abs() <= EPS
                                    && earlier(&scores[i], &scores[b]))
                        }
                    },
                };
                if better {
                    best = Some(i);
                }
            }
            let best = best.unwrap_or(0);
            (best, credited[best])
        }
    }
}

/// Chooses decision parameters (and for [`Similarity::Auto`] the similarity) for
/// `conditions` by `method`. `ids` are the trajectory ids per condition. `None` when there is
/// only one condition or no condition has two trajectories (nothing to decide).
pub fn calibrate(
    conditions: &[ConditionIndex],
    ids: &[Vec<String>],
    similarity: Similarity,
    base: DecisionParams,
    method: Method,
    target_precision: f64,
) -> Option<Calibration> {
    let never = Cancel::new();
    calibrate_until(
        conditions,
        ids,
        similarity,
        base,
        method,
        target_precision,
        &never,
    )
    .unwrap_or_else(|Cancelled| unreachable!("a fresh token is never cancelled"))
}

/// [`calibrate`], stopping with [`Cancelled`] at the next similarity or candidate setting
/// once `cancel` is cancelled.
pub fn calibrate_until(
    conditions: &[ConditionIndex],
    ids: &[Vec<String>],
    similarity: Similarity,
    base: DecisionParams,
    method: Method,
    target_precision: f64,
    cancel: &Cancel,
) -> Result<Option<Calibration>, Cancelled> {
    let n = conditions.len();
    if n < 2 || conditions.iter().all(|c| c.trajectories.len() < 2) {
        return Ok(None);
    }
    let grid = Grid::new(base);
    let candidates: Vec<Similarity> = match similarity {
        Similarity::Auto => AUTO_CANDIDATES.to_vec(),
        s => vec![s],
    };
    let mut results = Vec::new();
    for s in candidates {
        cancel.check()?;
        let recordings = record(conditions, ids, s, method);
        let scores: Vec<Scores> = grid
            .candidates
            .par_iter()
            .map(|&params| {
                cancel.check()?;
                Ok(score(&recordings, n, params))
            })
            .collect::<Result<_, Cancelled>>()?;
        let (best, credited) = choose(&grid, &scores, method, target_precision);
        let mut params = grid.candidates[best];
        let mut chosen = scores[best].clone();
        chosen.precision_lower_bound = credited;
        // Revocation on the chosen setting: kept when it is more accurate over the observed
        // fractions without a lower precision bound than the one credited (or the target).
        let floor = credited.min(target_precision);
        for revoke_below in REVOKE_BELOW {
            let revoking = DecisionParams {
                revoke_below,
                ..grid.candidates[best]
            };
            let tried = score(&recordings, n, revoking);
            if tried.precision_lower_bound >= floor - 1e-12
                && tried.mean_accuracy_at() > chosen.mean_accuracy_at() + 1e-12
            {
                params = revoking;
                chosen = tried;
            }
        }
        results.push((s, params, chosen, scores[0].clone(), recordings.len()));
    }
    // The similarity whose choice is most accurate over the observed fractions.
    let mut pick = 0;
    for (i, r) in results.iter().enumerate() {
        let (a, b) = (&r.2, &results[pick].2);
        let (ma, mb) = (a.mean_accuracy_at(), b.mean_accuracy_at());
        if ma > mb + 1e-12
            || ((ma - mb).abs() <= 1e-12
                && (a.precision_lower_bound > b.precision_lower_bound + 1e-12
                    || ((a.precision_lower_bound - b.precision_lower_bound).abs() <= 1e-12
                        && a.mean_nomination_fraction < b.mean_nomination_fraction - 1e-12)))
        {
            pick = i;
        }
    }
    let similarities = if matches!(similarity, Similarity::Auto) {
        results
            .iter()
            .map(|(s, params, chosen, _, _)| SimilarityScores {
                similarity: *s,
                params: *params,
                scores: chosen.clone(),
            })
            .collect()
    } else {
        Vec::new()
    };
    let (s, params, chosen, defaults, trajectories) = results.swap_remove(pick);
    let bounded = method.bounded();
    Ok(Some(Calibration {
        params,
        similarity: Some(s),
        method,
        target_precision: bounded.then_some(target_precision),
        target_met: bounded.then_some(chosen.precision_lower_bound >= target_precision - 1e-12),
        cv_accuracy: chosen.accuracy,
        cv_mean_nomination_fraction: chosen.mean_nomination_fraction,
        default_cv_accuracy: defaults.accuracy,
        default_cv_mean_nomination_fraction: defaults.mean_nomination_fraction,
        scores: Some(chosen),
        similarities,
        trajectories,
        candidates: grid.candidates.len(),
    }))
}

#[cfg(test)]
#[allow(clippy::float_cmp)] // exact equality is the property under test
mod tests {
    use super::*;
    use crate::dataset::TrainingSet;
    use crate::dataset::synth::{SynthOptions, generate};
    use crate::gp::{Hyperparameters, KernelKind};

    fn conditions(seed: u64) -> (Vec<ConditionIndex>, Vec<Vec<String>>) {
        let set = TrainingSet::from_doc(generate(&SynthOptions {
            seed,
            conditions: 4,
            trajectories: 4,
            rate_hz: 120.0,
        }))
        .unwrap();
        let hyper = Hyperparameters {
            sigma_f: 1.0,
            length_rot: 0.3,
            length_pos: 0.3,
            sigma_n: 0.05,
        };
        let ids = set
            .conditions
            .iter()
            .map(|c| c.trajectories.iter().map(|t| t.id.clone()).collect())
            .collect();
        let indexes = set
            .conditions
            .iter()
            .map(|c| ConditionIndex::from_condition(c, KernelKind::Product, hyper))
            .collect();
        (indexes, ids)
    }

    /// The live classifier on held-out trajectories `part`: answer and nomination of each.
    fn live(
        all: &[ConditionIndex],
        part: &[(usize, usize)],
        similarity: Similarity,
        params: DecisionParams,
    ) -> Vec<(usize, Option<(usize, usize)>)> {
        let mut rest = all.to_vec();
        let mut sorted = part.to_vec();
        sorted.sort_unstable_by(|a, b| b.cmp(a));
        let mut held = Vec::new();
        for &(n, j) in &sorted {
            held.push(rest[n].trajectories.remove(j));
        }
        held.reverse();
        let classifier = Classifier::new(rest, similarity, params);
        held.iter()
            .map(|traj| {
                let mut stream = classifier.stream(params);
                let mut out = Vec::new();
                let mut nominated = None;
                for (k, (pose, &t)) in traj.poses().iter().zip(traj.times()).enumerate() {
                    classifier.update(&mut stream, pose, t, &mut out);
                    for d in &out {
                        match *d {
                            Decision::Nominated { condition, .. } => {
                                nominated = Some((condition, k + 1))
                            }
                            Decision::Revoked { .. } => nominated = None,
                            Decision::Eliminated { .. } => {}
                        }
                    }
                }
                (stream.rules().answer(), nominated)
            })
            .collect()
    }

    #[test]
    fn re_running_the_rules_on_recorded_scores_reproduces_the_live_stream() {
        let (all, ids) = conditions(5);
        let sharp = DecisionParams {
            warmup: 5,
            theta_elim: 0.05,
            rho_elim: 0.3,
            theta_nom: 0.75,
            rho_nom: 3.0,
            window: 10,
            sharpness: 4.0,
            revoke_below: 0.0,
        };
        let revoking = DecisionParams {
            revoke_below: 0.5,
            theta_nom: 0.6,
            rho_nom: 2.0,
            ..sharp
        };
        let mut nominations = 0;
        for method in [Method::LeaveOneOut, Method::BlockedBoundPlateau] {
            let held_out = parts(&all, &ids, method);
            for similarity in [
                Similarity::Nearest,
                Similarity::KINEMATIC_DEFAULT,
                Similarity::Softmax { temperature: 0.02 },
                Similarity::Dtw { temperature: 0.05 },
            ] {
                let recordings = record(&all, &ids, similarity, method);
                assert_eq!(recordings.len(), 16);
                for params in [DecisionParams::default(), sharp, revoking] {
                    let mut i = 0;
                    for part in &held_out {
                        for ((n, _), (answer, nomination)) in
                            part.iter().zip(live(&all, part, similarity, params))
                        {
                            let r = &recordings[i];
                            i += 1;
                            assert_eq!(r.truth, *n);
                            let sim = simulate(r, all.len(), params);
                            assert_eq!(
                                (sim.answer, sim.nomination),
                                (answer, nomination),
                                "{method:?} {similarity:?} {params:?} recording {i}"
                            );
                            nominations += nomination.is_some() as usize;
                        }
                    }
                }
            }
        }
        assert!(nominations > 0, "the comparison must cover nominations");
    }

    #[test]
    fn blocks_hold_out_consecutive_recordings_of_every_condition_together() {
        let (all, _) = conditions(5);
        // Ids deliberately out of file order: block membership follows the ids.
        let ids: Vec<Vec<String>> = (0..all.len())
            .map(|_| ["x-3", "x-10", "x-1", "x-2"].map(String::from).to_vec())
            .collect();
        let held = parts(&all, &ids, Method::BlockedBound);
        // 4 trajectories in 5 blocks: blocks 0..4 get ranks 0, 1, 2, 3 (block 4 is empty).
        assert_eq!(held.len(), 4);
        for (b, file_index) in [2usize, 3, 0, 1].iter().enumerate() {
            assert_eq!(
                held[b],
                (0..4).map(|n| (n, *file_index)).collect::<Vec<_>>()
            );
        }
    }

    #[test]
    fn halves_hold_out_each_conditions_earlier_and_later_half_in_turn() {
        let (all, _) = conditions(5);
        let ids: Vec<Vec<String>> = (0..all.len())
            .map(|_| ["x-3", "x-10", "x-1", "x-2"].map(String::from).to_vec())
            .collect();
        // Id order x-1, x-2, x-3, x-10 is file order 2, 3, 0, 1: ranks 0-1 form the first
        // half, ranks 2-3 the second.
        let held = parts(&all, &ids, Method::HalvesBoundPlateau);
        assert_eq!(held.len(), 2);
        for (half, files) in [[2usize, 3], [0, 1]].iter().enumerate() {
            let want: Vec<(usize, usize)> = (0..all.len())
                .flat_map(|n| files.iter().map(move |&j| (n, j)))
                .collect();
            assert_eq!(held[half], want);
        }
        assert_eq!(parts(&all, &ids, Method::HalvesAccuracy), held);
    }

    #[test]
    fn a_target_the_held_out_halves_cannot_show_falls_back_to_the_highest_bound() {
        // 4 conditions x 4 trajectories: at most 16 held-out nominations, so the Wilson bound
        // is at most 16 / (16 + 1.645^2) = 0.855 and a target of 0.95 cannot be met.
        let (all, ids) = conditions(5);
        let base = DecisionParams::default();
        let run = |target| {
            calibrate(
                &all,
                &ids,
                Similarity::KINEMATIC_DEFAULT,
                base,
                Method::HalvesBoundPlateau,
                target,
            )
            .unwrap()
        };
        let strict = run(0.95);
        assert_eq!(strict.method, Method::HalvesBoundPlateau);
        assert_eq!(strict.trajectories, 16);
        assert_eq!(strict.target_met, Some(false));
        let scores = strict.scores.clone().unwrap();
        assert!(scores.precision_lower_bound <= 16.0 / (16.0 + WILSON_Z * WILSON_Z) + 1e-12);
        // The fallback still nominates: the setting with the highest credited bound.
        assert!(scores.nominated_fraction > 0.0, "{scores:?}");
        // A target at or below that bound is met by the same rule.
        let loose = run(scores.precision_lower_bound);
        assert_eq!(loose.target_met, Some(true));
        assert!(loose.scores.unwrap().nominated_fraction > 0.0);
    }

    #[test]
    fn wilson_bound_matches_hand_computed_values() {
        // All correct: m / (m + z^2).
        let z2 = WILSON_Z * WILSON_Z;
        assert!((wilson_lower_bound(40, 40, WILSON_Z) - 40.0 / (40.0 + z2)).abs() < 1e-12);
        assert!(wilson_lower_bound(52, 52, WILSON_Z) >= 0.95);
        assert!(wilson_lower_bound(51, 51, WILSON_Z) < 0.95);
        // 8 of 10 at z = 1.96: 0.4902 (the textbook value).
        assert!((wilson_lower_bound(8, 10, 1.96) - 0.4902).abs() < 1e-4);
        assert_eq!(wilson_lower_bound(0, 0, WILSON_Z), 0.0);
        assert_eq!(wilson_lower_bound(0, 5, WILSON_Z), 0.0);
    }

    #[test]
    fn grid_neighbours_differ_in_exactly_one_parameter_by_one_step() {
        let grid = Grid::new(DecisionParams::default());
        let differing = |a: &DecisionParams, b: &DecisionParams| {
            [
                a.sharpness != b.sharpness,
                a.warmup != b.warmup,
                a.window != b.window,
                a.theta_nom != b.theta_nom,
                a.rho_nom != b.rho_nom,
                a.theta_elim != b.theta_elim,
                a.rho_elim != b.rho_elim,
                a.revoke_below != b.revoke_below,
            ]
            .iter()
            .filter(|d| **d)
            .count()
        };
        assert!(grid.neighbours(0).is_empty());
        for i in [1, 2, 100, grid.candidates.len() - 1] {
            let ns = grid.neighbours(i);
            assert!(!ns.is_empty());
            for j in ns {
                assert_eq!(differing(&grid.candidates[i], &grid.candidates[j]), 1);
            }
        }
        // The first grid candidate sits in a corner: one neighbour per axis.
        assert_eq!(grid.neighbours(1).len(), 7);
    }

    fn scores(fraction: f64, bound: f64, accuracy: f64) -> Scores {
        Scores {
            accuracy,
            accuracy_at: BTreeMap::new(),
            mean_nomination_fraction: fraction,
            nominated_fraction: 1.0,
            nomination_precision: 1.0,
            precision_lower_bound: bound,
            revocations_per_trajectory: 0.0,
        }
    }

    #[test]
    fn the_bound_rules_take_the_earliest_setting_that_meets_the_target_and_its_plateau() {
        let grid = Grid::new(DecisionParams::default());
        let len = grid.candidates.len();
        // Everything nominates late and imprecisely, except candidate `edge` (earliest, bound
        // met, but a neighbour falls short) and `inner` (later, bound met by it and all its
        // neighbours).
        let mut all: Vec<Scores> = (0..len).map(|_| scores(0.9, 0.5, 0.5)).collect();
        let inner = 500;
        for j in grid.neighbours(inner).into_iter().chain([inner]) {
            all[j] = scores(0.5, 0.97, 0.9);
        }
        let edge = grid.neighbours(inner)[0];
        all[edge] = scores(0.3, 0.96, 0.9);
        let edge_neighbour = grid
            .neighbours(edge)
            .into_iter()
            .find(|j| *j != inner && !grid.neighbours(inner).contains(j))
            .unwrap();
        all[edge_neighbour] = scores(0.9, 0.6, 0.5);
        assert_eq!(
            choose(&grid, &all, Method::BlockedBound, 0.95),
            (edge, 0.96)
        );
        // With the plateau rule the edge is credited its weak neighbour's 0.6; the only
        // setting whose whole neighbourhood meets 0.95 is `inner` (credited the edge's 0.96).
        assert_eq!(
            choose(&grid, &all, Method::BlockedBoundPlateau, 0.95),
            (inner, 0.96)
        );
        // Nothing meets a target of 0.99: the highest bound wins, then the earliest (here
        // all equal, so the first in grid order).
        let first_best = (0..len)
            .find(|&j| all[j].precision_lower_bound == 0.97)
            .unwrap();
        assert_eq!(
            choose(&grid, &all, Method::BlockedBound, 0.99),
            (first_best, 0.97)
        );
        // The accuracy rule ignores the bound: the most accurate, then the earliest.
        assert_eq!(choose(&grid, &all, Method::BlockedAccuracy, 0.95).0, edge);
    }
}
