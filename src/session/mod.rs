//! Sessions: one classified pose stream on a ready model. [`Session`] holds the per-stream
//! state: per-sample validation, the classifier update (paper section III), events, and after
//! nomination the rollout of the nominated condition's GP over the phase-estimated horizon.
//! `POST /v1/models/{id}/predict` replays a partial trajectory through one; streaming
//! sessions keep one open.
//!
//! - [`protocol`]: the JSON frames of a streaming session, both ways.
//! - [`engine`]: the streaming session loop, generic over the transport.
//! - [`live`]: the open sessions, and the watcher loop that copies one session's frames.
//! - [`overload`]: how late a session's replies are, and when the server is over capacity.
//!
//! Nothing here knows HTTP: the server upgrades the connection and hands the loops a
//! `Stream` and a `Sink` ([`crate::server::routes::stream`]).

pub mod engine;
pub mod live;
pub mod overload;
pub mod protocol;

use std::collections::BTreeMap;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::classify::{Decision, DecisionParams, Event, Stream};
use crate::dataset::{SampleDoc, SampleIssue, check_sample};
use crate::final_pose::{Observed, Observer};
use crate::geometry::Pose;
use crate::model::ReadyModel;
use crate::predict::{PredictedPose, RolloutScratch, StdStride, predict_into};

/// Variances along a served rollout are computed every this many steps (each costs
/// `O(n^2)` per output; the means in between cost `O(n)`).
pub const PREDICTION_STD_STRIDE: usize = 50;

/// A pose with its time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TimedPose {
    pub t: f64,
    pub position: [f64; 3],
    pub orientation: [f64; 4],
}

/// The rollout of the nominated condition from the latest pose.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PredictionDoc {
    pub condition: String,
    /// Step (1-based sample count) and time of the pose the rollout starts from.
    pub from_step: usize,
    pub from_t: f64,
    /// Steps and seconds predicted: `(1 - phase) x` the mean training length (SPEC 6).
    pub horizon_steps: usize,
    pub horizon_s: f64,
    /// Rollout step (the condition's median training sample period), seconds.
    pub dt: f64,
    pub phase: f64,
    pub poses: Vec<PredictedPose>,
    /// The predicted final hand pose at `t = from_t + horizon_s`: the condition's final-pose
    /// regression on the observed motion ([`crate::final_pose`]) where the model has one,
    /// else the rollout's last pose (`final_pose_source` says which).
    pub final_pose: TimedPose,
    /// `"regression"` or `"rollout"`.
    pub final_pose_source: &'static str,
    /// Leave-one-out RMS error of the regression at this phase on the training set (metres,
    /// degrees); `null` for the rollout.
    pub final_position_rmse_m: Option<f64>,
    pub final_rotation_rmse_deg: Option<f64>,
    /// The rollout's last pose (the current pose when the horizon is 0).
    pub rollout_final_pose: TimedPose,
}

/// The classifier's state after the latest sample.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StateDoc {
    pub step: usize,
    pub t: Option<f64>,
    /// Probabilities of the active conditions (eq. 12), by label.
    pub probabilities: BTreeMap<String, f64>,
    pub eliminated: Vec<String>,
    pub nominated: Option<String>,
    /// Best answer now: the nominated condition, else the argmax of the integrated
    /// probabilities (eq. 13).
    pub answer: Option<String>,
    /// Phase estimate of the answer's condition.
    pub phase: Option<f64>,
}

/// A live or replayed stream on one model.
#[derive(Debug)]
pub struct Session {
    model: Arc<ReadyModel>,
    params: DecisionParams,
    stream: Stream,
    decisions: Vec<Decision>,
    last_pose: Option<Pose>,
    /// Start pose and recent velocity, for the final-pose regression.
    observer: Observer,
}

impl Session {
    /// A stream with decision parameters `params` (already validated).
    pub fn new(model: Arc<ReadyModel>, params: DecisionParams) -> Self {
        let stream = model.classifier.stream(params);
        Self {
            observer: Observer::new(model.model.final_pose_lag()),
            model,
            params,
            stream,
            decisions: Vec::new(),
            last_pose: None,
        }
    }

    pub fn params(&self) -> &DecisionParams {
        &self.params
    }

    pub fn model(&self) -> &Arc<ReadyModel> {
        &self.model
    }

    /// Samples accepted so far.
    pub fn step(&self) -> usize {
        self.stream.step()
    }

    pub fn last_t(&self) -> Option<f64> {
        self.stream.last_t()
    }

    pub fn nominated(&self) -> Option<usize> {
        self.stream.nominated()
    }

    /// Validates and classifies one sample. On success the sample's decisions are in
    /// [`Session::events`]; a refused sample changes nothing.
    pub fn push(&mut self, sample: &SampleDoc) -> Result<(), Vec<SampleIssue>> {
        let pose = check_sample(sample, self.stream.last_t())?;
        let packed = pose.packed();
        self.model
            .classifier
            .update(&mut self.stream, &packed, sample.t, &mut self.decisions);
        self.observer.push(&packed, sample.t);
        self.last_pose = Some(pose);
        Ok(())
    }

    /// The last sample's probabilities and which conditions are active.
    pub fn probabilities(&self) -> (&[f64], &[bool]) {
        (self.stream.probabilities(), self.stream.rules().active())
    }

    /// Whether the last sample nominated a condition.
    pub fn just_nominated(&self) -> bool {
        self.decisions
            .iter()
            .any(|d| matches!(d, Decision::Nominated { .. }))
    }

    /// The last sample's decisions as events.
    pub fn events(&self) -> impl Iterator<Item = Event> + '_ {
        self.decisions
            .iter()
            .map(|d| self.model.classifier.event(&self.stream, d))
    }

    /// Starts a new trajectory on the same model.
    pub fn reset(&mut self) {
        self.stream.reset();
        self.decisions.clear();
        self.last_pose = None;
        self.observer.reset();
    }

    pub fn state(&self) -> StateDoc {
        let classifier = &self.model.classifier;
        let labels = classifier.conditions().iter().map(|c| c.label.clone());
        let active = self.stream.rules().active();
        let mut probabilities = BTreeMap::new();
        let mut eliminated = Vec::new();
        for ((label, &p), &is_active) in labels.zip(self.stream.probabilities()).zip(active) {
            if is_active {
                probabilities.insert(label, p);
            } else {
                eliminated.push(label);
            }
        }
        let label = |n: usize| classifier.conditions()[n].label.clone();
        let seen = self.stream.step() > 0;
        let answer = seen.then(|| self.stream.rules().answer());
        StateDoc {
            step: self.stream.step(),
            t: self.stream.last_t(),
            probabilities,
            eliminated,
            nominated: self.stream.nominated().map(label),
            answer: answer.map(label),
            phase: answer.map(|n| classifier.phase(&self.stream, n)),
        }
    }

    /// Rolls the nominated condition's GP out from the latest pose; `None` before nomination.
    pub fn prediction(&self) -> Option<PredictionDoc> {
        self.prediction_job().map(PredictionJob::run)
    }

    /// What a rollout from the latest pose needs, owned, so that it can run elsewhere (a
    /// streaming session runs it on the blocking pool and goes on classifying).
    pub fn prediction_job(&self) -> Option<PredictionJob> {
        let condition = self.stream.nominated()?;
        let phase = self.model.classifier.phase(&self.stream, condition);
        Some(PredictionJob {
            observed: self.observer.observed(phase),
            model: self.model.clone(),
            condition,
            pose: self.last_pose?,
            from_t: self.stream.last_t()?,
            from_step: self.stream.step(),
            horizon: self.model.classifier.horizon(&self.stream, condition),
            phase,
        })
    }
}

/// A rollout to compute: condition, start pose and time, horizon.
#[derive(Debug, Clone)]
pub struct PredictionJob {
    pub model: Arc<ReadyModel>,
    pub condition: usize,
    pub pose: Pose,
    pub from_t: f64,
    pub from_step: usize,
    pub horizon: usize,
    pub phase: f64,
    /// What the final-pose regression needs.
    pub observed: Option<Observed>,
}

impl PredictionJob {
    /// The rollout (SPEC 4 step, SPEC 6 horizon); costs a few milliseconds at paper scale.
    pub fn run(self) -> PredictionDoc {
        let condition = &self.model.model.conditions[self.condition];
        let gp = &condition.gp;
        let mut scratch = RolloutScratch::new(gp);
        let mut poses = Vec::with_capacity(self.horizon);
        let outlook = predict_into(
            condition,
            &self.pose,
            self.from_t,
            self.horizon,
            self.observed.as_ref(),
            StdStride(PREDICTION_STD_STRIDE),
            &mut scratch,
            &mut poses,
        );
        let end = outlook.rollout_end;
        let t_end = end.t;
        let rollout_final_pose = TimedPose {
            t: end.t,
            position: end.position,
            orientation: end.orientation,
        };
        let regression = outlook.regression;
        let (final_pose, final_pose_source) = match &regression {
            Some(f) => (
                TimedPose {
                    t: t_end,
                    position: f.position,
                    orientation: f.orientation,
                },
                "regression",
            ),
            None => (rollout_final_pose, "rollout"),
        };
        PredictionDoc {
            condition: condition.label.clone(),
            from_step: self.from_step,
            from_t: self.from_t,
            horizon_steps: self.horizon,
            horizon_s: self.horizon as f64 * gp.dt,
            dt: gp.dt,
            phase: self.phase,
            poses,
            final_pose,
            final_pose_source,
            final_position_rmse_m: regression.map(|f| f.position_rmse_m),
            final_rotation_rmse_deg: regression.map(|f| f.rotation_rmse_deg),
            rollout_final_pose,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::TrainingSet;
    use crate::dataset::synth::{SynthOptions, generate};
    use crate::evaluate::report::Recorded;
    use crate::gp::FitOptions;
    use crate::model::{Model, ModelOptions};
    use crate::predict::RolloutScratch;

    /// A session fed a recorded trajectory serves, at nomination and at every later step, the
    /// prediction the evaluation measures for the same samples.
    #[test]
    fn the_session_serves_the_prediction_the_evaluation_measures() {
        let doc = generate(&SynthOptions {
            seed: 11,
            conditions: 3,
            trajectories: 3,
            rate_hz: 60.0,
        });
        let set = TrainingSet::from_doc(doc).expect("valid");
        let options = ModelOptions {
            fit: FitOptions {
                max_points: Some(60),
                hyper_points: Some(30),
                starts: 1,
                max_iter: 10,
                ..FitOptions::default()
            },
            calibrate: false,
            ..ModelOptions::default()
        };
        let model = Model::fit(&set, "t", options, &|_| {}).expect("fit");
        assert!(
            model.conditions.iter().all(|c| c.final_pose.is_some()),
            "the regression is what is compared"
        );
        let ready = Arc::new(ReadyModel::new(model));
        let traj = &set.conditions[1].trajectories[0];
        let packed: Vec<_> = traj.poses.iter().map(Pose::packed).collect();
        let recorded = Recorded::new(&ready.model, &traj.poses, &packed, &traj.t);
        let mut session = Session::new(ready.clone(), ready.model.options.decision);
        let (mut compared, mut scratch, mut out) = (0, None, Vec::new());
        for (k, (pose, &t)) in traj.poses.iter().zip(&traj.t).enumerate() {
            let sample = SampleDoc {
                t,
                position: pose.position_array(),
                orientation: pose.orientation_array(),
            };
            session.push(&sample).expect("valid sample");
            let Some(job) = session.prediction_job() else {
                continue;
            };
            let (condition, horizon, phase) = (job.condition, job.horizon, job.phase);
            let served = job.run();
            let condition = &ready.model.conditions[condition];
            let scratch = scratch.get_or_insert_with(|| RolloutScratch::new(&condition.gp));
            let measured = recorded.prediction(condition, k, horizon, phase, scratch, &mut out);
            assert_eq!(served.final_pose_source, "regression");
            let final_pose = measured.final_pose();
            let rolled = measured.rollout_end;
            let close = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-12);
            assert!(
                close(&served.final_pose.position, final_pose.position.as_slice()),
                "step {k}: {:?} vs {:?}",
                served.final_pose.position,
                final_pose.position
            );
            assert!(close(
                &served.final_pose.orientation,
                &final_pose.orientation_array()
            ));
            assert!(close(&served.rollout_final_pose.position, &rolled.position));
            assert!((served.rollout_final_pose.t - rolled.t).abs() < 1e-12);
            assert_eq!(served.horizon_steps, out.len());
            compared += 1;
        }
        assert!(compared > 5, "nominated after too few samples: {compared}");
    }
}
