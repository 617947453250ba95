//! # handover
//!
//! Anticipates a human handing an object to a robot: one Gaussian process per handover
//! *condition* learned from recorded 6D hand trajectories (Lang, Endo, Dunkley, Hirche,
//! *Object Handover Prediction using Gaussian Processes clustered with Trajectory
//! Classification*), an early classifier over a live pose stream, and a rollout of the
//! nominated condition's GP that predicts the rest of the motion and the final hand pose.
//!
//! # Layout
//! - [`geometry`]: poses, dual quaternions, `d_arc` / `d_mag`, tangent space, rollout step.
//! - [`dataset`]: training sets (JSON and CSV), validation naming every bad sample, the seeded
//!   synthetic generator.
//! - [`gp`]: kernels, Gram matrices, Cholesky with jitter, marginal likelihood, fitting and
//!   prediction, one GP per condition and output.
//! - [`classify`]: the streaming classifier: closest-pose search, similarities, decision rules.
//! - [`evaluate`]: replay of held-out trajectories, SPEC 7 metrics, seeded folds.
//! - [`model`]: a fitted model (GPs, classifier index, options), versioned on disk, and
//!   [`model::ReadyModel`], a model with its classifier built.
//! - [`predict`]: the rollout of the nominated condition's GP (the predicted trajectory) and the
//!   predicted final pose: the one prediction the service serves and [`evaluate`] measures.
//! - [`final_pose`]: the predicted final hand pose, a per-condition, per-phase regression on the
//!   observed motion.
//! - [`session`]: one classified stream on a ready model, the streaming loop and its protocol,
//!   the open sessions and their watchers; generic over the transport, no HTTP.
//! - [`rosbridge`]: the rosbridge v2 protocol (ROS topics and messages) translated onto
//!   streaming sessions, generic over the transport like [`session`].
//! - [`server`]: the HTTP service: settings, route table and handlers (the WebSocket upgrades
//!   included), registry on disk, fit workers, problems, metrics.
//! - [`cli`]: the `handover` command line, one file per subcommand.
//! - [`cancel`]: cooperative cancellation of fits, model rebuilds and evaluations.
//!
//! The maths knows nothing of the network; [`session`] sits on it and knows nothing of HTTP
//! or storage; [`server`] and [`cli`] sit on top.

pub mod cancel;
pub mod classify;
pub mod cli;
pub mod dataset;
pub mod evaluate;
pub mod final_pose;
pub mod geometry;
pub mod gp;
pub mod model;
pub mod predict;
pub mod rosbridge;
pub mod server;
pub mod session;
