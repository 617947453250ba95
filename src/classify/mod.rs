//! Early classification of a live pose stream (paper section III; SPEC 6).
//!
//! For each sample `x(tau)` and every active condition `n`: the closest pose `c_j` of each
//! training trajectory ([`search`]), a similarity over those distances ([`similarity`]), the
//! probabilities `p_n(tau)` (eq. 12), and the four decision rules ([`rules`]). After
//! nomination only the nominated condition is searched, to keep the phase estimate
//! `phi = mean_j(idx_j / (T_j - 1))` current for the prediction, unless revocation is on
//! (`revoke_below > 0`): then every active condition still is.
//!
//! [`Classifier`] is the immutable, shareable part (built once per model); [`Stream`] is the
//! small per-stream state. [`calibrate`] chooses a model's decision parameters and similarity
//! from its training data. [`Classifier::update`] allocates nothing once a stream has seen its
//! first sample (the eigen-clip path of the paper similarity on an indefinite Gram matrix
//! excepted).

pub mod calibrate;
pub mod kinematics;
pub mod rules;
pub mod search;
pub mod similarity;

use serde::{Deserialize, Serialize};

use crate::geometry::PackedPose;
use crate::gp::{Hyperparameters, KernelKind};
pub use rules::{Decision, DecisionOverrides, DecisionParams, InvalidParam, Rule, RuleState};
pub use search::{Closest, TrajectoryIndex};
pub use similarity::Similarity;
use similarity::{MahalanobisScratch, mahalanobis, normalise};

/// One condition as the classifier sees it: its training trajectories and its classifier kernel.
#[derive(Debug, Clone)]
pub struct ConditionIndex {
    pub label: String,
    pub trajectories: Vec<TrajectoryIndex>,
    pub kernel: KernelKind,
    pub hyper: Hyperparameters,
}

impl ConditionIndex {
    /// Mean training trajectory length in samples.
    pub fn mean_length(&self) -> f64 {
        self.trajectories
            .iter()
            .map(|t| t.len() as f64)
            .sum::<f64>()
            / self.trajectories.len() as f64
    }
}

/// The shared, immutable part of classification for one model.
#[derive(Debug, Clone)]
pub struct Classifier {
    conditions: Vec<ConditionIndex>,
    similarity: Similarity,
    defaults: DecisionParams,
    /// Offset of each condition's first trajectory in a stream's flat `closest` array.
    offsets: Vec<usize>,
    /// Offset of each trajectory's first pose in a stream's flat DTW column array.
    pose_offsets: Vec<usize>,
}

/// What one sample produced.
#[derive(Debug, Clone, Default)]
pub struct StepOutput {
    /// Decisions of this sample, in order.
    pub decisions: Vec<Decision>,
}

/// Per-stream state: rule state, closest indices (the search hints and the phase), buffers.
#[derive(Debug, Clone)]
pub struct Stream {
    rules: RuleState,
    closest: Vec<Closest>,
    /// Per training trajectory: open-end DTW cost `min_k D[k]` (DTW similarity only).
    accumulated: Vec<f64>,
    /// Open-end DTW cost columns, one per training trajectory (DTW similarity only).
    dtw: Vec<f64>,
    probabilities: Vec<f64>,
    scores: Vec<f64>,
    /// `ln` of each active condition's score up to a common constant (no underflow), for
    /// re-running the rules offline ([`calibrate`]).
    log_scores: Vec<f64>,
    distances: Vec<f64>,
    closest_poses: Vec<PackedPose>,
    scratch: MahalanobisScratch,
    /// Recent samples and the last sample's velocity (kinematic similarity only).
    history: kinematics::History,
    velocity: [f64; 6],
    last_t: Option<f64>,
    seen: usize,
}

impl Stream {
    /// Probabilities of the last sample (0 for eliminated conditions).
    pub fn probabilities(&self) -> &[f64] {
        &self.probabilities
    }

    pub fn rules(&self) -> &RuleState {
        &self.rules
    }

    /// Samples seen (including those after nomination).
    pub fn step(&self) -> usize {
        self.seen
    }

    /// Unnormalised similarity of each condition at the last classified sample (for `paper`,
    /// `1 / d_M`); 0 for eliminated conditions.
    pub fn scores(&self) -> &[f64] {
        &self.scores
    }

    /// `ln` of the last sample's scores up to a constant shared by all conditions
    /// (`-inf` for inactive ones). Unlike [`Stream::scores`] these never underflow.
    pub fn log_scores(&self) -> &[f64] {
        &self.log_scores
    }

    pub fn nominated(&self) -> Option<usize> {
        self.rules.nominated()
    }

    /// Time of the last accepted sample.
    pub fn last_t(&self) -> Option<f64> {
        self.last_t
    }

    #[cfg(test)]
    fn scratch_ptrs(&self) -> [usize; 4] {
        [
            self.distances.as_ptr() as usize,
            self.closest_poses.as_ptr() as usize,
            self.probabilities.as_ptr() as usize,
            self.closest.as_ptr() as usize,
        ]
    }

    /// Starts a new trajectory on the same model.
    pub fn reset(&mut self) {
        self.rules.reset();
        self.closest.iter_mut().for_each(|c| {
            *c = Closest {
                index: 0,
                distance: f64::INFINITY,
            }
        });
        self.probabilities.iter_mut().for_each(|p| *p = 0.0);
        self.log_scores
            .iter_mut()
            .for_each(|s| *s = f64::NEG_INFINITY);
        self.history.clear();
        self.velocity = [0.0; 6];
        self.last_t = None;
        self.seen = 0;
    }
}

impl Classifier {
    /// `conditions` must be non-empty, each with at least one trajectory.
    pub fn new(
        conditions: Vec<ConditionIndex>,
        similarity: Similarity,
        defaults: DecisionParams,
    ) -> Self {
        let mut conditions = conditions;
        let similarity = similarity.resolved();
        if let Similarity::Kinematic { lag_s, .. } = similarity {
            for t in conditions.iter_mut().flat_map(|c| &mut c.trajectories) {
                t.prepare_velocities(lag_s);
            }
        }
        let mut offsets = Vec::with_capacity(conditions.len());
        let mut total = 0;
        for c in &conditions {
            offsets.push(total);
            total += c.trajectories.len();
        }
        let mut pose_offsets = Vec::new();
        let mut poses = 0;
        for t in conditions.iter().flat_map(|c| &c.trajectories) {
            pose_offsets.push(poses);
            poses += t.len();
        }
        Self {
            conditions,
            similarity,
            defaults,
            offsets,
            pose_offsets,
        }
    }

    pub fn conditions(&self) -> &[ConditionIndex] {
        &self.conditions
    }

    pub fn similarity(&self) -> Similarity {
        self.similarity
    }

    pub fn defaults(&self) -> &DecisionParams {
        &self.defaults
    }

    /// Same classifier with another similarity.
    pub fn with_similarity(self, similarity: Similarity) -> Self {
        Self::new(self.conditions, similarity, self.defaults)
    }

    /// Same classifier with other default decision parameters.
    pub fn with_defaults(mut self, defaults: DecisionParams) -> Self {
        self.defaults = defaults;
        self
    }

    /// A fresh stream with the given (already validated) decision parameters.
    pub fn stream(&self, params: DecisionParams) -> Stream {
        let n = self.conditions.len();
        let total = self
            .offsets
            .last()
            .map_or(0, |o| o + self.conditions[n - 1].trajectories.len());
        let max_j = self
            .conditions
            .iter()
            .map(|c| c.trajectories.len())
            .max()
            .unwrap_or(0);
        Stream {
            rules: RuleState::new(n, params),
            closest: vec![
                Closest {
                    index: 0,
                    distance: f64::INFINITY
                };
                total
            ],
            accumulated: vec![0.0; total],
            dtw: if matches!(self.similarity, Similarity::Dtw { .. }) {
                vec![
                    0.0;
                    self.pose_offsets
                        .last()
                        .map_or(0, |o| o + self.conditions[n - 1]
                            .trajectories
                            .last()
                            .map_or(0, |t| t.len()))
                ]
            } else {
                Vec::new()
            },
            probabilities: vec![0.0; n],
            scores: vec![0.0; n],
            log_scores: vec![f64::NEG_INFINITY; n],
            distances: Vec::with_capacity(max_j),
            closest_poses: Vec::with_capacity(max_j),
            scratch: MahalanobisScratch::default(),
            history: if matches!(self.similarity, Similarity::Kinematic { .. }) {
                kinematics::History::default()
            } else {
                kinematics::History::empty()
            },
            velocity: [0.0; 6],
            last_t: None,
            seen: 0,
        }
    }

    /// Processes one sample: search, similarity, rules. Decisions go to `out` (cleared first).
    pub fn update(&self, stream: &mut Stream, pose: &PackedPose, t: f64, out: &mut Vec<Decision>) {
        out.clear();
        stream.last_t = Some(t);
        stream.seen += 1;
        if let Similarity::Kinematic { lag_s, .. } = self.similarity {
            stream.velocity = stream.history.push(pose, t, lag_s);
        }
        if let Some(n) = stream.rules.nominated()
            && !stream.rules.tracking()
        {
            self.search_condition(stream, n, pose);
            return;
        }
        for n in 0..self.conditions.len() {
            if stream.rules.active()[n] {
                self.search_condition(stream, n, pose);
            }
        }
        self.probabilities_into(stream);
        let Stream {
            rules,
            probabilities,
            ..
        } = stream;
        rules.update(probabilities, out);
    }

    fn search_condition(&self, stream: &mut Stream, n: usize, pose: &PackedPose) {
        let base = self.offsets[n];
        let dtw = matches!(self.similarity, Similarity::Dtw { .. }) && stream.rules.tracking();
        for (j, traj) in self.conditions[n].trajectories.iter().enumerate() {
            if dtw {
                let start = self.pose_offsets[base + j];
                let column = &mut stream.dtw[start..start + traj.len()];
                let (closest, cost) = dtw_step(column, traj.poses(), pose, stream.seen == 1);
                stream.closest[base + j] = closest;
                stream.accumulated[base + j] = cost;
            } else {
                let previous = stream.closest[base + j];
                let hint = if previous.distance < f64::INFINITY || j == 0 {
                    previous.index
                } else {
                    // Not searched yet in this stream: the same phase as the condition's
                    // previous trajectory is a far better start than pose 0.
                    let before = &self.conditions[n].trajectories[j - 1];
                    let phase = stream.closest[base + j - 1].index as f64
                        / (before.len().max(2) - 1) as f64;
                    (phase * (traj.len() - 1) as f64).round() as usize
                };
                stream.closest[base + j] = traj.closest(pose, hint);
            }
        }
    }

    /// Similarity scores of the active conditions, normalised (eq. 12).
    fn probabilities_into(&self, stream: &mut Stream) {
        let active = stream.rules.active();
        let n_cond = self.conditions.len();
        let mut min_nearest = f64::INFINITY;
        for (n, &is_active) in active.iter().enumerate().take(n_cond) {
            if !is_active {
                stream.probabilities[n] = 0.0;
                stream.log_scores[n] = f64::NEG_INFINITY;
                continue;
            }
            let base = self.offsets[n];
            let cond = &self.conditions[n];
            let closest = &stream.closest[base..base + cond.trajectories.len()];
            let nearest = match self.similarity {
                Similarity::Dtw { .. } => {
                    let acc = &stream.accumulated[base..base + cond.trajectories.len()];
                    acc.iter().copied().fold(f64::INFINITY, f64::min) / stream.seen as f64
                }
                Similarity::Kinematic { weight_s, .. } => closest
                    .iter()
                    .zip(&cond.trajectories)
                    .map(|(c, traj)| {
                        c.distance
                            + weight_s
                                * kinematics::velocity_distance(
                                    &stream.velocity,
                                    &traj.velocities()[c.index],
                                )
                    })
                    .fold(f64::INFINITY, f64::min),
                _ => closest
                    .iter()
                    .map(|c| c.distance)
                    .fold(f64::INFINITY, f64::min),
            };
            min_nearest = min_nearest.min(nearest);
            stream.probabilities[n] = match self.similarity {
                Similarity::Paper => {
                    stream.distances.clear();
                    stream.closest_poses.clear();
                    for (c, traj) in closest.iter().zip(&cond.trajectories) {
                        stream.distances.push(c.distance);
                        stream.closest_poses.push(traj.poses()[c.index]);
                    }
                    let d_m = mahalanobis(
                        &stream.distances,
                        &stream.closest_poses,
                        cond.kernel,
                        &cond.hyper,
                        &mut stream.scratch,
                    );
                    inverse(d_m)
                }
                Similarity::Nearest | Similarity::Kinematic { .. } | Similarity::Auto => {
                    inverse(nearest)
                }
                // Shifted below by the smallest nearest distance so that exp cannot underflow.
                Similarity::Softmax { .. } | Similarity::Dtw { .. } => nearest,
            };
            stream.log_scores[n] = match self.similarity {
                Similarity::Softmax { temperature } | Similarity::Dtw { temperature } => {
                    -nearest / temperature
                }
                _ => stream.probabilities[n].ln(),
            };
        }
        if let Similarity::Softmax { temperature } | Similarity::Dtw { temperature } =
            self.similarity
        {
            for (p, _) in stream
                .probabilities
                .iter_mut()
                .zip(active)
                .filter(|(_, a)| **a)
            {
                *p = (-(*p - min_nearest) / temperature).exp();
            }
        }
        stream.scores.copy_from_slice(&stream.probabilities);
        let sharpness = stream.rules.params().sharpness;
        // Exactly 1 is the paper's rule, which needs no sharpening pass.
        if sharpness.total_cmp(&1.0).is_ne() {
            sharpen(
                &stream.log_scores,
                active,
                sharpness,
                &mut stream.probabilities,
            );
        }
        normalise(&mut stream.probabilities, active);
    }

    /// Phase of condition `n` in this stream: `phi = mean_j(idx_j / (T_j - 1))` (SPEC 6).
    pub fn phase(&self, stream: &Stream, n: usize) -> f64 {
        let base = self.offsets[n];
        let cond = &self.conditions[n];
        let sum: f64 = cond
            .trajectories
            .iter()
            .enumerate()
            .map(|(j, t)| stream.closest[base + j].index as f64 / (t.len().max(2) - 1) as f64)
            .sum();
        sum / cond.trajectories.len() as f64
    }

    /// Rollout horizon for condition `n`: `round((1 - phi) * mean_j T_j)` steps.
    pub fn horizon(&self, stream: &Stream, n: usize) -> usize {
        ((1.0 - self.phase(stream, n)) * self.conditions[n].mean_length())
            .round()
            .max(0.0) as usize
    }

    /// Closest training pose of trajectory `j` of condition `n` in this stream.
    pub fn closest(&self, stream: &Stream, n: usize, j: usize) -> Closest {
        stream.closest[self.offsets[n] + j]
    }
}

/// One column of open-end DTW (Sakoe & Chiba 1978, with a free end): `D[k] = d_k +
/// min(D'[k], D'[k-1], D[k-1])` where `D'` is the previous sample's column, in place. Returns the
/// closest pose (first minimum, as brute force) and `min_k D[k]`.
pub(crate) fn dtw_step(
    column: &mut [f64],
    poses: &[PackedPose],
    pose: &PackedPose,
    first: bool,
) -> (Closest, f64) {
    let mut closest = Closest {
        index: 0,
        distance: f64::INFINITY,
    };
    let mut best = f64::INFINITY;
    let mut prev_diag = f64::INFINITY; // D'[k-1]
    let mut below = f64::INFINITY; // D[k-1]
    for (k, p) in poses.iter().enumerate() {
        let d = crate::geometry::d_mag_packed(pose, p);
        if d < closest.distance {
            closest = Closest {
                index: k,
                distance: d,
            };
        }
        let up = column[k]; // D'[k]
        let value = if first {
            if k == 0 { d } else { d + below }
        } else {
            d + up.min(prev_diag).min(below)
        };
        prev_diag = up;
        below = value;
        column[k] = value;
        best = best.min(value);
    }
    (closest, best)
}

/// `p_n = exp(s (ln score_n - max ln score))` over the active conditions (before
/// normalising); an infinite log-score (distance zero) keeps all the mass.
pub fn sharpen(log_scores: &[f64], active: &[bool], s: f64, out: &mut [f64]) {
    let top = (0..log_scores.len())
        .filter(|&i| active[i])
        .map(|i| log_scores[i])
        .fold(f64::NEG_INFINITY, f64::max);
    for (i, p) in out.iter_mut().enumerate() {
        *p = if !active[i] {
            0.0
        } else if top == f64::INFINITY {
            if log_scores[i] == f64::INFINITY {
                f64::INFINITY
            } else {
                0.0
            }
        } else {
            (s * (log_scores[i] - top)).exp()
        };
    }
}

/// `1 / d` with `d = 0` mapped to `+inf` (normalise gives such ties all the mass).
fn inverse(d: f64) -> f64 {
    if d > 0.0 { 1.0 / d } else { f64::INFINITY }
}

/// A decision as reported to clients: label, rule, step and time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Event {
    #[serde(rename = "type")]
    pub kind: EventKind,
    pub condition: String,
    pub rule: Rule,
    pub step: usize,
    pub t: f64,
    /// Phase estimate of the condition at the event (nominations; eliminations report it too).
    pub phase: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EventKind {
    Eliminated,
    Nominated,
    /// A nomination withdrawn by the revocation rule; the condition may be nominated again.
    Revoked,
}

impl Classifier {
    /// Turns a raw decision of `stream`'s last sample into a reportable [`Event`].
    pub fn event(&self, stream: &Stream, d: &Decision) -> Event {
        let (kind, condition, rule) = match *d {
            Decision::Eliminated { condition, rule } => (EventKind::Eliminated, condition, rule),
            Decision::Nominated { condition, rule } => (EventKind::Nominated, condition, rule),
            Decision::Revoked { condition, rule } => (EventKind::Revoked, condition, rule),
        };
        Event {
            kind,
            condition: self.conditions[condition].label.clone(),
            rule,
            step: stream.seen,
            t: stream.last_t.unwrap_or(0.0),
            phase: self.phase(stream, condition),
        }
    }
}

#[cfg(test)]
mod tests;

impl ConditionIndex {
    /// Indexes the training trajectories of a validated condition.
    pub fn from_condition(
        condition: &crate::dataset::Condition,
        kernel: KernelKind,
        hyper: Hyperparameters,
    ) -> Self {
        Self {
            label: condition.label.clone(),
            trajectories: condition
                .trajectories
                .iter()
                .map(|t| {
                    TrajectoryIndex::with_times(
                        t.poses.iter().map(|p| p.packed()).collect(),
                        t.t.clone(),
                    )
                })
                .collect(),
            kernel,
            hyper,
        }
    }
}
