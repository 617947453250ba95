//! Seeded synthetic handovers shaped like the paper's experiment (section IV): one condition per
//! combination of grasp and handover orientation, 404-468 samples per trajectory at 240 Hz.
//!
//! # Conditions
//! Labels as in the paper's Fig. 1: grasp `b`ottom, `t`op, (from) `a`bove, `r`eversed; handover
//! orientation `r`ight, `d`own, `l`eft, `u`p. The paper used 10 of the 16 combinations without
//! listing them ("the remaining configurations were omitted as they were biomechanically
//! difficult"); [`LABELS`] is our guess: a bottom grasp holds the object above the hand (no `d`),
//! a top grasp below it (no `u`), a grasp from above ends palm down (`d`, `l`), a reversed grasp
//! with the forearm pronated (`u`, `d`).
//!
//! | label | final roll, pitch (deg) | final shift from [`HANDOVER_POINT`] (x, y, z cm) |
//! |---|---|---|
//! | b-r | 65, -10 | 0, -10, -2 |
//! | b-u | 0, -40 | 0, 0, 5 |
//! | b-l | -65, -10 | 0, 10, -2 |
//! | t-r | 65, 25 | 0, -10, 2 |
//! | t-d | 0, 65 | 2, 0, -6 |
//! | t-l | -65, 25 | 0, 10, 2 |
//! | a-d | 0, 95 | -1, 0, -3 |
//! | a-l | -65, 55 | -3, 10, 5 |
//! | r-u | 85, -30 | 2, 0, 7 |
//! | r-d | 85, 40 | 4, 0, -8 |
//!
//! Conditions sharing a grasp share their (nearly identical) start. At the end every pair is at
//! least 24 degrees apart in orientation and 0.3 apart in `d_mag` (t-r / r-d: 25 degrees and
//! 15 cm; b-r / t-r: 35 degrees and 4 cm), against a scatter of 3 degrees and 1.5 cm per axis.
//!
//! # Model of one trajectory
//! World frame: `x` forward from the giver towards the receiver, `y` to the giver's left, `z` up,
//! metres; the giver's right hand moves.
//! - **Start** near the giver's hip, [`START_POSITION`] and orientation [`START_RPY_DEG`], shifted
//!   by the grasp only slightly (1-2 cm, 3-6 degrees) against a per-trajectory scatter of
//!   [`START_SCATTER_M`] and [`START_SCATTER_DEG`] per axis, so the first pose says little about
//!   the condition and early classification is meaningful. The handover orientation does not
//!   affect the start at all.
//! - **End** in front of the giver at [`HANDOVER_POINT`], shifted by the handover orientation
//!   (right/left 10 cm, up 7 cm, down 8 cm) and a little by the grasp; the final orientation is
//!   `roll = roll(h) + roll(g)`, `pitch = pitch(h) + pitch(g)` (nalgebra's roll-pitch-yaw,
//!   `R = Rz(yaw) Ry(pitch) Rx(roll)`), so the conditions differ in both position and
//!   orientation. Scatter [`FINAL_SCATTER_M`], [`FINAL_SCATTER_DEG`] per axis.
//! - **Path**: minimum jerk (Flash & Hogan 1985), `s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5`,
//!   `p = p0 + (p1 - p0) s + 4 s (1 - s) via`, with a via-point offset `via` (an upward arc that
//!   leans towards the handover side, plus per-trajectory scatter) that curves the path.
//! - **Rotation** `q = slerp(q0, q1, s((tau - lag) / (1 - lag)))`, lagging the translation by
//!   `lag` in [`ROTATION_LAG`] of the duration.
//! - **Duration**: 404-468 samples (uniform) at the rate, `t_k = k / rate`.
//! - **Sensor noise**: [`NOISE_M`] per axis on position, [`NOISE_DEG`] per axis on orientation
//!   (body frame), each a first-order autoregressive process with correlation time
//!   [`NOISE_CORRELATION_S`]. Trackers filter internally and their error drifts slowly; white
//!   noise of 1 mm at 240 Hz would put ~0.3 m/s of noise on the finite-difference velocity
//!   targets (SPEC 4), more than the reach's peak speed.
//!
//! The same options (seed included) give byte-identical output.

use nalgebra::{UnitQuaternion, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;

use super::{ConditionDoc, SampleDoc, TrainingSetDoc, TrajectoryDoc};

/// The 10 conditions, `"{grasp}-{handover}"`, in generation order.
pub const LABELS: [&str; 10] = [
    "b-r", "b-u", "b-l", "t-r", "t-d", "t-l", "a-d", "a-l", "r-u", "r-d",
];
/// Fewest and most samples of a trajectory (the paper's 404 to 468 time steps).
pub const SAMPLES_RANGE: (usize, usize) = (404, 468);
/// Mean start position (right hand by the hip), metres.
pub const START_POSITION: [f64; 3] = [0.18, -0.22, 0.92];
/// Mean start orientation (roll, pitch, yaw), degrees.
pub const START_RPY_DEG: [f64; 3] = [15.0, 20.0, 0.0];
/// Per-axis standard deviation of the start position, metres.
pub const START_SCATTER_M: f64 = 0.025;
/// Per-axis standard deviation of the start orientation, degrees.
pub const START_SCATTER_DEG: f64 = 6.0;
/// Mean handover point before the condition's shifts, metres.
pub const HANDOVER_POINT: [f64; 3] = [0.55, -0.05, 1.10];
/// Per-axis standard deviation of the final position, metres.
pub const FINAL_SCATTER_M: f64 = 0.015;
/// Per-axis standard deviation of the final orientation, degrees.
pub const FINAL_SCATTER_DEG: f64 = 3.0;
/// Per-axis standard deviation of the via-point offset, metres.
pub const VIA_SCATTER_M: f64 = 0.02;
/// Range of the rotation's lag behind the translation, as a fraction of the duration.
pub const ROTATION_LAG: (f64, f64) = (0.02, 0.10);
/// Per-axis standard deviation of the position noise, metres.
pub const NOISE_M: f64 = 0.001;
/// Per-axis standard deviation of the orientation noise, degrees.
pub const NOISE_DEG: f64 = 0.5;
/// Correlation time of the sensor noise, seconds: `n_k = a n_k-1 + sqrt(1 - a^2) sigma e_k`
/// with `a = exp(-dt / NOISE_CORRELATION_S)`, started from its stationary distribution.
pub const NOISE_CORRELATION_S: f64 = 0.1;

/// Options of [`generate`].
#[derive(Debug, Clone, PartialEq)]
pub struct SynthOptions {
    /// Seed of the one random stream everything is drawn from.
    pub seed: u64,
    /// How many of [`LABELS`] to generate, in order (1..=10).
    pub conditions: usize,
    /// Trajectories per condition (>= 2 for a valid set).
    pub trajectories: usize,
    /// Sample rate in Hz.
    pub rate_hz: f64,
}

impl Default for SynthOptions {
    fn default() -> Self {
        Self {
            seed: 0,
            conditions: LABELS.len(),
            trajectories: 20,
            rate_hz: 240.0,
        }
    }
}

/// Options that cannot give a valid training set.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SynthError {
    #[error("conditions must be 1 to 10, got {0}")]
    Conditions(usize),
    #[error("trajectories must be at least 2, got {0}")]
    Trajectories(usize),
    #[error("rate must be a finite number of Hz above 0, got {0}")]
    Rate(f64),
}

impl SynthOptions {
    /// Checks that the options give a valid training set.
    pub fn check(&self) -> Result<(), SynthError> {
        if !(1..=LABELS.len()).contains(&self.conditions) {
            return Err(SynthError::Conditions(self.conditions));
        }
        if self.trajectories < 2 {
            return Err(SynthError::Trajectories(self.trajectories));
        }
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0) {
            return Err(SynthError::Rate(self.rate_hz));
        }
        Ok(())
    }
}

/// Grasp: hand pose relative to the object.
#[derive(Debug, Clone, Copy)]
struct Grasp {
    /// Start shift, metres, and start tilt (roll, pitch, yaw), degrees: small on purpose.
    start_shift: [f64; 3],
    start_tilt_deg: [f64; 3],
    /// Final shift, metres, and final (roll, pitch) added, degrees.
    final_shift: [f64; 3],
    final_roll_pitch_deg: [f64; 2],
}

/// Handover orientation: where and how the object is presented.
#[derive(Debug, Clone, Copy)]
struct Handover {
    final_shift: [f64; 3],
    final_roll_pitch_deg: [f64; 2],
    /// Mean via-point offset, metres.
    via: [f64; 3],
}

fn grasp(code: char) -> Grasp {
    match code {
        // Bottom: hand under the object, wrist slightly extended.
        'b' => Grasp {
            start_shift: [0.0, 0.0, -0.01],
            start_tilt_deg: [0.0, -3.0, 0.0],
            final_shift: [0.0, 0.0, -0.02],
            final_roll_pitch_deg: [0.0, -10.0],
        },
        // Top: hand over the upper part, wrist flexed.
        't' => Grasp {
            start_shift: [0.0, 0.0, 0.01],
            start_tilt_deg: [0.0, 3.0, 0.0],
            final_shift: [0.0, 0.0, 0.02],
            final_roll_pitch_deg: [0.0, 25.0],
        },
        // From above: palm down over the object, strongly flexed, hand higher.
        'a' => Grasp {
            start_shift: [0.0, 0.01, 0.015],
            start_tilt_deg: [0.0, 6.0, 0.0],
            final_shift: [-0.03, 0.0, 0.05],
            final_roll_pitch_deg: [0.0, 55.0],
        },
        // Reversed: forearm pronated, thumb towards the body.
        _ => Grasp {
            start_shift: [0.01, -0.01, 0.0],
            start_tilt_deg: [6.0, 0.0, 0.0],
            final_shift: [0.02, 0.0, 0.0],
            final_roll_pitch_deg: [85.0, 0.0],
        },
    }
}

fn handover(code: char) -> Handover {
    match code {
        'r' => Handover {
            final_shift: [0.0, -0.10, 0.0],
            final_roll_pitch_deg: [65.0, 0.0],
            via: [0.0, -0.03, 0.04],
        },
        'd' => Handover {
            final_shift: [0.02, 0.0, -0.08],
            final_roll_pitch_deg: [0.0, 40.0],
            via: [0.0, 0.0, 0.06],
        },
        'l' => Handover {
            final_shift: [0.0, 0.10, 0.0],
            final_roll_pitch_deg: [-65.0, 0.0],
            via: [0.0, 0.03, 0.04],
        },
        // Up.
        _ => Handover {
            final_shift: [0.0, 0.0, 0.07],
            final_roll_pitch_deg: [0.0, -30.0],
            via: [0.0, 0.0, 0.02],
        },
    }
}

/// The nominal (noise-free) shape of one condition.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Nominal {
    pub start_position: Vector3<f64>,
    pub start_orientation: UnitQuaternion<f64>,
    pub final_position: Vector3<f64>,
    pub final_orientation: UnitQuaternion<f64>,
    pub via: Vector3<f64>,
}

fn rpy_deg(roll: f64, pitch: f64, yaw: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_euler_angles(roll.to_radians(), pitch.to_radians(), yaw.to_radians())
}

fn add(a: [f64; 3], b: [f64; 3]) -> Vector3<f64> {
    Vector3::from(a) + Vector3::from(b)
}

/// The nominal shape of condition `label` (`"{grasp}-{handover}"`).
pub(crate) fn nominal(label: &str) -> Nominal {
    let mut codes = label.chars().filter(|c| *c != '-');
    let g = grasp(codes.next().unwrap_or('b'));
    let h = handover(codes.next().unwrap_or('u'));
    let [r0, p0, y0] = START_RPY_DEG;
    let [rt, pt, yt] = g.start_tilt_deg;
    Nominal {
        start_position: add(START_POSITION, g.start_shift),
        start_orientation: rpy_deg(r0 + rt, p0 + pt, y0 + yt),
        final_position: add(HANDOVER_POINT, h.final_shift) + Vector3::from(g.final_shift),
        final_orientation: rpy_deg(
            h.final_roll_pitch_deg[0] + g.final_roll_pitch_deg[0],
            h.final_roll_pitch_deg[1] + g.final_roll_pitch_deg[1],
            0.0,
        ),
        via: Vector3::from(h.via),
    }
}

/// Minimum-jerk time scaling (Flash & Hogan 1985): `s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5`,
/// `tau` clamped to `[0, 1]`.
pub fn minimum_jerk(tau: f64) -> f64 {
    let tau = tau.clamp(0.0, 1.0);
    tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
}

/// Generates the training set described in the module docs. Options outside
/// [`SynthOptions::check`] are clamped: at most 10 conditions, and a rate that is not a positive
/// finite number is taken as 240 Hz.
pub fn generate(options: &SynthOptions) -> TrainingSetDoc {
    let rate = if options.rate_hz.is_finite() && options.rate_hz > 0.0 {
        options.rate_hz
    } else {
        240.0
    };
    let mut rng = StdRng::seed_from_u64(options.seed);
    let conditions = LABELS
        .iter()
        .take(options.conditions)
        .map(|label| {
            let shape = nominal(label);
            ConditionDoc {
                label: (*label).to_owned(),
                trajectories: (0..options.trajectories)
                    .map(|j| TrajectoryDoc {
                        id: Some(format!("{label}-{j:03}")),
                        samples: trajectory(&shape, rate, &mut rng),
                    })
                    .collect(),
            }
        })
        .collect();
    TrainingSetDoc {
        name: Some(format!("synthetic-handovers-seed-{}", options.seed)),
        source: Some("handover synth (minimum-jerk reaches, seeded)".to_owned()),
        note: Some(format!(
            "seed {}, {} conditions x {} trajectories, {} Hz, {}-{} samples each",
            options.seed,
            options.conditions.min(LABELS.len()),
            options.trajectories,
            rate,
            SAMPLES_RANGE.0,
            SAMPLES_RANGE.1
        )),
        conditions,
    }
}

/// `sigma` times a standard normal 3-vector.
fn gauss_vector(rng: &mut StdRng, sigma: f64) -> Vector3<f64> {
    let mut draw = || -> f64 { rng.sample::<f64, _>(StandardNormal) * sigma };
    Vector3::new(draw(), draw(), draw())
}

/// A random rotation with `sigma_deg` per axis (rotation vector).
fn gauss_rotation(rng: &mut StdRng, sigma_deg: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_scaled_axis(gauss_vector(rng, sigma_deg.to_radians()))
}

/// One noise-free reach, drawn from a condition's [`Nominal`] shape.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Reach {
    pub samples: usize,
    pub p0: Vector3<f64>,
    pub q0: UnitQuaternion<f64>,
    pub p1: Vector3<f64>,
    pub q1: UnitQuaternion<f64>,
    pub via: Vector3<f64>,
    pub lag: f64,
}

impl Reach {
    /// Draws the human-like variation of one repetition.
    pub(crate) fn draw(shape: &Nominal, rng: &mut StdRng) -> Self {
        Self {
            samples: rng.random_range(SAMPLES_RANGE.0..=SAMPLES_RANGE.1),
            p0: shape.start_position + gauss_vector(rng, START_SCATTER_M),
            q0: shape.start_orientation * gauss_rotation(rng, START_SCATTER_DEG),
            p1: shape.final_position + gauss_vector(rng, FINAL_SCATTER_M),
            q1: shape.final_orientation * gauss_rotation(rng, FINAL_SCATTER_DEG),
            via: shape.via + gauss_vector(rng, VIA_SCATTER_M),
            lag: rng.random_range(ROTATION_LAG.0..ROTATION_LAG.1),
        }
    }

    /// The noise-free pose at normalised time `tau` in `[0, 1]`.
    pub(crate) fn pose_at(&self, tau: f64) -> (Vector3<f64>, UnitQuaternion<f64>) {
        let s = minimum_jerk(tau);
        let s_rot = minimum_jerk((tau - self.lag) / (1.0 - self.lag));
        let position = self.p0 + (self.p1 - self.p0) * s + self.via * (4.0 * s * (1.0 - s));
        let orientation = self.q0.try_slerp(&self.q1, s_rot, 1e-9).unwrap_or(self.q1);
        (position, orientation)
    }

    /// The reach sampled at `rate` Hz with sensor noise.
    pub(crate) fn sample(&self, rate: f64, rng: &mut StdRng) -> Vec<SampleDoc> {
        // AR(1) sensor noise, the same physical process at any rate.
        let a = (-1.0 / (rate * NOISE_CORRELATION_S)).exp();
        let innovation = (1.0 - a * a).sqrt();
        let mut noise_p = gauss_vector(rng, NOISE_M);
        let mut noise_r = gauss_vector(rng, NOISE_DEG.to_radians());

        let last = (self.samples - 1) as f64;
        (0..self.samples)
            .map(|k| {
                if k > 0 {
                    noise_p = noise_p * a + gauss_vector(rng, innovation * NOISE_M);
                    noise_r = noise_r * a + gauss_vector(rng, innovation * NOISE_DEG.to_radians());
                }
                let (position, orientation) = self.pose_at(k as f64 / last);
                let position = position + noise_p;
                let orientation = orientation * UnitQuaternion::from_scaled_axis(noise_r);
                let q = orientation.quaternion();
                SampleDoc {
                    t: k as f64 / rate,
                    position: position.into(),
                    orientation: [q.w, q.i, q.j, q.k],
                }
            })
            .collect()
    }
}

fn trajectory(shape: &Nominal, rate: f64, rng: &mut StdRng) -> Vec<SampleDoc> {
    Reach::draw(shape, rng).sample(rate, rng)
}

#[cfg(test)]
mod tests;
