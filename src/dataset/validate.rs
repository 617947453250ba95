//! Validation of a [`TrainingSetDoc`] into a [`TrainingSet`] (SPEC 2 and 4).
//!
//! Every problem is collected in one pass and reported together, each as a [`ValidationIssue`]
//! naming the offending field by RFC 6901 JSON pointer (and, for CSV input, by line). Rules:
//! - every number is finite, positions within [`MAX_ABS_POSITION_M`] of the origin and times
//!   within [`MAX_ABS_TIME_S`] of zero (Unix time in seconds fits), so that everything a fit
//!   computes from them stays finite and can be written back;
//! - a quaternion whose norm is within [`QUATERNION_NORM_TOLERANCE`] of 1 is normalised silently,
//!   one farther from 1 (or zero) is an error;
//! - `t` increases within a trajectory by at least [`MIN_TIME_STEP_S`] per sample;
//! - a trajectory has at least [`MIN_SAMPLES`] samples, a condition at least
//!   [`MIN_TRAJECTORIES`] trajectories, a set at least one condition;
//! - labels are non-empty and unique; trajectory ids, where given, are non-empty; ids are
//!   unique within a condition (a missing id becomes `"{label}-{index}"`); names, labels and ids
//!   are at most [`MAX_NAME_BYTES`] bytes with no control characters ([`check_name`]), since
//!   they are repeated in every stream frame and log line;
//! - sizes stay within [`Limits`].
//!
//! After validation, quaternion signs are made continuous along each trajectory
//! ([`make_continuous`]).

use std::collections::HashMap;
use std::fmt;

use nalgebra::UnitQuaternion;

use super::{Condition, ConditionDoc, TrainingSet, TrainingSetDoc, Trajectory, TrajectoryDoc};
use crate::geometry::{Pose, make_continuous};

/// Largest `| |q| - 1 |` that is normalised silently (SPEC 2).
pub const QUATERNION_NORM_TOLERANCE: f64 = 1e-3;
/// Fewest samples in a trajectory (two velocities need three poses).
pub const MIN_SAMPLES: usize = 3;
/// Fewest trajectories in a condition (the classifier's spread needs two).
pub const MIN_TRAJECTORIES: usize = 2;
/// Name given to a set whose document has none.
pub const DEFAULT_NAME: &str = "unnamed";
/// Largest `|coordinate|` of a position, in metres: a hand is never a kilometre away, and a
/// bound keeps squared distances and Gram matrices finite.
pub const MAX_ABS_POSITION_M: f64 = 1e3;
/// Largest `|t|`, in seconds: Unix time in seconds (about 1.8e9 now) fits until the year 2286.
pub const MAX_ABS_TIME_S: f64 = 1e10;
/// Smallest step between consecutive samples, in seconds (1 us, up to the rounding of `t`): the
/// fastest real logger here writes rows 2 us apart; a smaller step makes velocities overflow.
pub const MIN_TIME_STEP_S: f64 = 1e-6;
/// Longest name, label or trajectory id, in bytes of UTF-8.
pub const MAX_NAME_BYTES: usize = 200;

/// Checks a name, label or id: 1 to [`MAX_NAME_BYTES`] bytes, not only white space, no control
/// characters. The error says which rule failed.
pub fn check_name(value: &str) -> Result<(), String> {
    if value.trim().is_empty() {
        Err(format!("is empty ({value:?})"))
    } else if value.len() > MAX_NAME_BYTES {
        Err(format!(
            "has {} bytes, more than the limit of {MAX_NAME_BYTES}",
            value.len()
        ))
    } else if let Some(c) = value.chars().find(|c| c.is_control()) {
        Err(format!("contains the control character {c:?}"))
    } else {
        Ok(())
    }
}

/// Size limits enforced by validation. Each excess is reported as a [`ValidationIssue`] like any
/// other problem. The defaults are generous: the paper's set is 10 conditions x 20 trajectories
/// x ~470 samples (94,000 samples); the largest real file here has 540 trajectories in one
/// condition.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Most conditions in a set (default [`Limits::DEFAULT_MAX_CONDITIONS`]).
    pub max_conditions: usize,
    /// Most trajectories in one condition (default 1,000).
    pub max_trajectories_per_condition: usize,
    /// Most samples in one trajectory (default 20,000).
    pub max_samples_per_trajectory: usize,
    /// Most samples in the whole set (default 2,000,000).
    pub max_total_samples: usize,
    /// Most issues listed in one [`ValidationErrors`]; the rest are counted, not listed
    /// (default 100).
    pub max_issues: usize,
}

impl Limits {
    pub const DEFAULT_MAX_CONDITIONS: usize = 64;
    pub const DEFAULT_MAX_TRAJECTORIES_PER_CONDITION: usize = 1_000;
    pub const DEFAULT_MAX_SAMPLES_PER_TRAJECTORY: usize = 20_000;
    pub const DEFAULT_MAX_TOTAL_SAMPLES: usize = 2_000_000;
    pub const DEFAULT_MAX_ISSUES: usize = 100;
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_conditions: Self::DEFAULT_MAX_CONDITIONS,
            max_trajectories_per_condition: Self::DEFAULT_MAX_TRAJECTORIES_PER_CONDITION,
            max_samples_per_trajectory: Self::DEFAULT_MAX_SAMPLES_PER_TRAJECTORY,
            max_total_samples: Self::DEFAULT_MAX_TOTAL_SAMPLES,
            max_issues: Self::DEFAULT_MAX_ISSUES,
        }
    }
}

/// One problem in a training set.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct ValidationIssue {
    /// RFC 6901 JSON pointer of the offending field in the JSON form, e.g.
    /// `/conditions/0/trajectories/3/samples/17/orientation`. For CSV input it points into the
    /// equivalent JSON document.
    pub pointer: String,
    /// Why, with the offending value.
    pub message: String,
    /// 1-based line of the offending row, for CSV input.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub line: Option<u64>,
}

impl fmt::Display for ValidationIssue {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.line {
            Some(line) => write!(f, "line {line} ({}): {}", self.pointer, self.message),
            None => write!(f, "{}: {}", self.pointer, self.message),
        }
    }
}

/// Every problem found in a training set, in document order.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub struct ValidationErrors {
    /// The issues, at most [`Limits::max_issues`] of them.
    pub issues: Vec<ValidationIssue>,
    /// Issues found beyond those listed.
    pub omitted: usize,
}

impl ValidationErrors {
    /// Number of issues found, listed or not.
    pub fn total(&self) -> usize {
        self.issues.len() + self.omitted
    }
}

impl fmt::Display for ValidationErrors {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let total = self.total();
        write!(
            f,
            "invalid training set: {total} issue{}",
            if total == 1 { "" } else { "s" }
        )?;
        for issue in &self.issues {
            write!(f, "\n  {issue}")?;
        }
        if self.omitted > 0 {
            write!(f, "\n  ... and {} more", self.omitted)?;
        }
        Ok(())
    }
}

/// Where an issue is, structurally; turned into a JSON pointer (and a CSV line) at the end.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Loc {
    /// `/conditions`
    Conditions,
    /// `/conditions/c/label`
    Label(usize),
    /// `/conditions/c/trajectories`
    Trajectories(usize),
    /// `/conditions/c/trajectories/j/id`
    Id(usize, usize),
    /// `/conditions/c/trajectories/j/samples`
    Samples(usize, usize),
    /// `/conditions/c/trajectories/j/samples/s/<field>`
    Sample(usize, usize, usize, Field),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Field {
    T,
    Position(Option<usize>),
    Orientation(Option<usize>),
}

impl Loc {
    pub(crate) fn pointer(&self) -> String {
        match *self {
            Loc::Conditions => "/conditions".to_owned(),
            Loc::Label(c) => format!("/conditions/{c}/label"),
            Loc::Trajectories(c) => format!("/conditions/{c}/trajectories"),
            Loc::Id(c, j) => format!("/conditions/{c}/trajectories/{j}/id"),
            Loc::Samples(c, j) => format!("/conditions/{c}/trajectories/{j}/samples"),
            Loc::Sample(c, j, s, field) => {
                let field = match field {
                    Field::T => "t".to_owned(),
                    Field::Position(None) => "position".to_owned(),
                    Field::Position(Some(k)) => format!("position/{k}"),
                    Field::Orientation(None) => "orientation".to_owned(),
                    Field::Orientation(Some(k)) => format!("orientation/{k}"),
                };
                format!("/conditions/{c}/trajectories/{j}/samples/{s}/{field}")
            }
        }
    }
}

/// Maps a structural location to a source line (CSV input); `None` where there is none.
pub(crate) trait LineOf {
    fn line_of(&self, loc: &Loc) -> Option<u64>;
}

/// JSON input: issues carry a pointer only.
pub(crate) struct NoLines;

impl LineOf for NoLines {
    fn line_of(&self, _: &Loc) -> Option<u64> {
        None
    }
}

/// Collects issues, listing at most `max` of them.
struct Issues<'a> {
    issues: Vec<ValidationIssue>,
    omitted: usize,
    max: usize,
    lines: &'a dyn LineOf,
}

impl Issues<'_> {
    fn push(&mut self, loc: Loc, message: String) {
        if self.issues.len() < self.max {
            self.issues.push(ValidationIssue {
                pointer: loc.pointer(),
                message,
                line: self.lines.line_of(&loc),
            });
        } else {
            self.omitted += 1;
        }
    }

    fn is_empty(&self) -> bool {
        self.issues.is_empty() && self.omitted == 0
    }
}

const AXES: [&str; 3] = ["x", "y", "z"];
const QUAT_PARTS: [&str; 4] = ["w", "x", "y", "z"];

pub(crate) fn validate(
    doc: TrainingSetDoc,
    limits: &Limits,
    lines: &dyn LineOf,
) -> Result<TrainingSet, ValidationErrors> {
    let mut issues = Issues {
        issues: Vec::new(),
        omitted: 0,
        max: limits.max_issues,
        lines,
    };

    if doc.conditions.is_empty() {
        issues.push(
            Loc::Conditions,
            "a training set needs at least one condition, found none".to_owned(),
        );
    }
    if doc.conditions.len() > limits.max_conditions {
        issues.push(
            Loc::Conditions,
            format!(
                "{} conditions exceed the limit of {}",
                doc.conditions.len(),
                limits.max_conditions
            ),
        );
    }
    let total: usize = doc
        .conditions
        .iter()
        .flat_map(|c| &c.trajectories)
        .map(|t| t.samples.len())
        .sum();
    if total > limits.max_total_samples {
        issues.push(
            Loc::Conditions,
            format!(
                "{total} samples in all exceed the limit of {}",
                limits.max_total_samples
            ),
        );
    }

    let mut first_with_label: HashMap<&str, usize> = HashMap::new();
    for (c, condition) in doc.conditions.iter().enumerate() {
        let label = condition.label.as_str();
        if let Err(why) = check_name(label) {
            issues.push(Loc::Label(c), format!("condition label {why}"));
        } else if let Some(&first) = first_with_label.get(label) {
            issues.push(
                Loc::Label(c),
                format!("label {label:?} is already used by condition {first}"),
            );
        } else {
            first_with_label.insert(label, c);
        }
        check_condition(c, condition, limits, &mut issues);
    }

    if !issues.is_empty() {
        return Err(ValidationErrors {
            issues: issues.issues,
            omitted: issues.omitted,
        });
    }
    Ok(build(doc))
}

fn check_condition(c: usize, condition: &ConditionDoc, limits: &Limits, issues: &mut Issues<'_>) {
    let n = condition.trajectories.len();
    if n < MIN_TRAJECTORIES {
        issues.push(
            Loc::Trajectories(c),
            format!(
                "condition {:?} has {n} trajector{}, needs at least {MIN_TRAJECTORIES}",
                condition.label,
                if n == 1 { "y" } else { "ies" }
            ),
        );
    }
    if n > limits.max_trajectories_per_condition {
        issues.push(
            Loc::Trajectories(c),
            format!(
                "condition {:?} has {n} trajectories, more than the limit of {}",
                condition.label, limits.max_trajectories_per_condition
            ),
        );
    }

    let mut first_with_id: HashMap<String, usize> = HashMap::new();
    for (j, trajectory) in condition.trajectories.iter().enumerate() {
        if let Some(id) = &trajectory.id
            && let Err(why) = check_name(id)
        {
            let hint = if id.trim().is_empty() {
                "; omit it to get a default"
            } else {
                ""
            };
            issues.push(Loc::Id(c, j), format!("trajectory id {why}{hint}"));
        }
        let id = trajectory_id(&condition.label, j, trajectory);
        if let Some(&first) = first_with_id.get(&id) {
            issues.push(
                Loc::Id(c, j),
                format!("trajectory id {id:?} is already used by trajectory {first}"),
            );
        } else {
            first_with_id.insert(id, j);
        }
        check_trajectory(c, j, trajectory, limits, issues);
    }
}

fn check_trajectory(
    c: usize,
    j: usize,
    trajectory: &TrajectoryDoc,
    limits: &Limits,
    issues: &mut Issues<'_>,
) {
    let n = trajectory.samples.len();
    if n < MIN_SAMPLES {
        issues.push(
            Loc::Samples(c, j),
            format!("trajectory has {n} samples, needs at least {MIN_SAMPLES}"),
        );
    }
    if n > limits.max_samples_per_trajectory {
        issues.push(
            Loc::Samples(c, j),
            format!(
                "trajectory has {n} samples, more than the limit of {}",
                limits.max_samples_per_trajectory
            ),
        );
    }

    for (s, sample) in trajectory.samples.iter().enumerate() {
        let previous = s.checked_sub(1).map(|p| trajectory.samples[p].t);
        if let Err(message) = check_t(sample.t, previous, Some(s)) {
            issues.push(Loc::Sample(c, j, s, Field::T), message);
        }
        for (k, &v) in sample.position.iter().enumerate() {
            if let Err(message) = check_coordinate(k, v) {
                issues.push(Loc::Sample(c, j, s, Field::Position(Some(k))), message);
            }
        }
        let mut finite = true;
        for (k, v) in sample.orientation.iter().enumerate() {
            if !v.is_finite() {
                finite = false;
                issues.push(
                    Loc::Sample(c, j, s, Field::Orientation(Some(k))),
                    format!("orientation {} is not a finite number ({v})", QUAT_PARTS[k]),
                );
            }
        }
        if finite {
            let norm = norm4(&sample.orientation);
            if (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
                issues.push(
                    Loc::Sample(c, j, s, Field::Orientation(None)),
                    format!(
                        "orientation {:?} has norm {norm}, not within \
                         {QUATERNION_NORM_TOLERANCE} of 1",
                        sample.orientation
                    ),
                );
            }
        }
    }
}

/// `t` of a sample: finite, within [`MAX_ABS_TIME_S`], and at least [`MIN_TIME_STEP_S`] after
/// the previous sample's `t` (when that one was valid itself). `index` is the sample's place in
/// its trajectory, named in the message; a streamed sample has none.
fn check_t(t: f64, previous: Option<f64>, index: Option<usize>) -> Result<(), String> {
    if !t.is_finite() {
        return Err(format!("t is not a finite number ({t})"));
    }
    if t.abs() > MAX_ABS_TIME_S {
        return Err(format!(
            "t = {t} s is outside the supported span of +-{MAX_ABS_TIME_S:e} s"
        ));
    }
    let Some(p) = previous.filter(|p| p.is_finite() && p.abs() <= MAX_ABS_TIME_S) else {
        return Ok(());
    };
    // "At least 1 us" up to the rounding of the two times (a few ulps: 0.2 us at Unix time).
    let rounding = 2.0 * f64::EPSILON * t.abs().max(p.abs()) + 1e-12;
    if t > p && t - p >= MIN_TIME_STEP_S - rounding {
        return Ok(());
    }
    let why = if t <= p {
        "t must be strictly increasing"
    } else {
        "t must increase by at least 1 us per sample"
    };
    Err(match index {
        Some(s) => format!(
            "{why}: sample {s} has t = {t} s, not after sample {} at t = {p} s",
            s.saturating_sub(1)
        ),
        None => format!("{why}: t = {t} s is not after the previous sample's t = {p} s"),
    })
}

/// Coordinate `k` of a position: finite and within [`MAX_ABS_POSITION_M`].
fn check_coordinate(k: usize, v: f64) -> Result<(), String> {
    if !v.is_finite() {
        Err(format!("position {} is not a finite number ({v})", AXES[k]))
    } else if v.abs() > MAX_ABS_POSITION_M {
        Err(format!(
            "position {} = {v} m is farther than {MAX_ABS_POSITION_M} m from the origin",
            AXES[k]
        ))
    } else {
        Ok(())
    }
}

fn norm4(q: &[f64; 4]) -> f64 {
    q.iter().map(|v| v * v).sum::<f64>().sqrt()
}

/// The id of trajectory `index` of condition `label`: its own, or `"{label}-{index}"`.
pub(crate) fn trajectory_id(label: &str, index: usize, trajectory: &TrajectoryDoc) -> String {
    match &trajectory.id {
        Some(id) => id.clone(),
        None => format!("{label}-{index}"),
    }
}

/// Builds the validated set from a document that passed every check.
fn build(doc: TrainingSetDoc) -> TrainingSet {
    let conditions = doc
        .conditions
        .into_iter()
        .map(|condition| {
            let trajectories = condition
                .trajectories
                .iter()
                .enumerate()
                .map(|(j, trajectory)| {
                    let id = trajectory_id(&condition.label, j, trajectory);
                    let t = trajectory.samples.iter().map(|s| s.t).collect();
                    let mut orientations: Vec<UnitQuaternion<f64>> = trajectory
                        .samples
                        .iter()
                        .map(|s| Pose::from_arrays(s.position, s.orientation).orientation)
                        .collect();
                    make_continuous(&mut orientations);
                    let poses = trajectory
                        .samples
                        .iter()
                        .zip(orientations)
                        .map(|(s, orientation)| Pose {
                            position: s.position.into(),
                            orientation,
                        })
                        .collect();
                    Trajectory { id, t, poses }
                })
                .collect();
            Condition {
                label: condition.label,
                trajectories,
            }
        })
        .collect();
    TrainingSet {
        name: doc.name.unwrap_or_else(|| DEFAULT_NAME.to_owned()),
        conditions,
    }
}

/// One problem of a single streamed sample: the field below the sample (`"t"`,
/// `"position/1"`, `"orientation"`, ...) and why.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct SampleIssue {
    pub field: String,
    pub message: String,
}

/// Checks one sample of a live stream by the same rules as a training trajectory (finite
/// numbers within the physical ranges, unit quaternion within [`QUATERNION_NORM_TOLERANCE`],
/// `t` at least [`MIN_TIME_STEP_S`] after `previous_t`) and
/// returns its pose with the quaternion normalised. Every problem of the sample is listed.
pub fn check_sample(
    sample: &super::SampleDoc,
    previous_t: Option<f64>,
) -> Result<Pose, Vec<SampleIssue>> {
    let mut issues = Vec::new();
    if let Err(message) = check_t(sample.t, previous_t, None) {
        issues.push(SampleIssue {
            field: "t".into(),
            message,
        });
    }
    for (k, &v) in sample.position.iter().enumerate() {
        if let Err(message) = check_coordinate(k, v) {
            issues.push(SampleIssue {
                field: format!("position/{k}"),
                message,
            });
        }
    }
    let mut finite = true;
    for (k, v) in sample.orientation.iter().enumerate() {
        if !v.is_finite() {
            finite = false;
            issues.push(SampleIssue {
                field: format!("orientation/{k}"),
                message: format!("orientation {} is not a finite number ({v})", QUAT_PARTS[k]),
            });
        }
    }
    if finite {
        let norm = norm4(&sample.orientation);
        if (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
            issues.push(SampleIssue {
                field: "orientation".into(),
                message: format!(
                    "orientation {:?} has norm {norm}, not within {QUATERNION_NORM_TOLERANCE} of 1",
                    sample.orientation
                ),
            });
        }
    }
    if issues.is_empty() {
        Ok(Pose::from_arrays(sample.position, sample.orientation))
    } else {
        Err(issues)
    }
}
