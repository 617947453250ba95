//! Velocities for the [`Similarity::Kinematic`](super::Similarity::Kinematic) similarity.
//!
//! The velocity of pose `k` is the backward difference to the last pose at least `lag` seconds
//! earlier (the first pose of the trajectory while fewer than `lag` seconds have passed; zero
//! for the first pose): `w = [axis-angle(q_k q_i^-1) / 2, p_k - p_i] / (t_k - t_i)`, half
//! angles as in `d_arc`, so that `|w_rot| + |w_trans|` has the units of `d_mag` per second.
//! Training trajectories and the live stream use the same rule, so irregular time stamps and
//! repeated samples (slow trackers logged fast) are smoothed alike.

use nalgebra::{Quaternion, UnitQuaternion};

use crate::geometry::PackedPose;

/// Velocity between two packed poses `dt` seconds apart (see the module docs).
pub fn velocity(from: &PackedPose, to: &PackedPose, dt: f64) -> [f64; 6] {
    if dt <= 0.0 || !dt.is_finite() {
        return [0.0; 6];
    }
    let q = |a: &PackedPose| UnitQuaternion::new_unchecked(Quaternion::new(a[0], a[1], a[2], a[3]));
    let r = (q(to) * q(from).inverse()).scaled_axis() * (0.5 / dt);
    [
        r[0],
        r[1],
        r[2],
        (to[4] - from[4]) / dt,
        (to[5] - from[5]) / dt,
        (to[6] - from[6]) / dt,
    ]
}

/// `|a_rot - b_rot| + |a_trans - b_trans|`.
pub fn velocity_distance(a: &[f64; 6], b: &[f64; 6]) -> f64 {
    let n = |i: usize| {
        let (x, y, z) = (a[i] - b[i], a[i + 1] - b[i + 1], a[i + 2] - b[i + 2]);
        (x * x + y * y + z * z).sqrt()
    };
    n(0) + n(3)
}

/// Lagged velocities of a whole trajectory.
pub fn trajectory_velocities(poses: &[PackedPose], t: &[f64], lag: f64) -> Vec<[f64; 6]> {
    let mut out = Vec::with_capacity(poses.len());
    let mut i = 0;
    for k in 0..poses.len() {
        // Advance `i` to the last index with t_k - t_i >= lag.
        while i + 1 < k && t[k] - t[i + 1] >= lag {
            i += 1;
        }
        out.push(if k == 0 {
            [0.0; 6]
        } else {
            velocity(&poses[i], &poses[k], t[k] - t[i])
        });
    }
    out
}

/// The recent samples of a stream, in a fixed ring (no allocation after creation).
#[derive(Debug, Clone)]
pub struct History {
    poses: Vec<PackedPose>,
    times: Vec<f64>,
    /// Samples pushed so far.
    pushed: usize,
}

/// Samples a stream keeps for its velocity: 0.5 s at 1 kHz.
pub const HISTORY: usize = 512;

impl Default for History {
    fn default() -> Self {
        Self {
            poses: vec![[0.0; 7]; HISTORY],
            times: vec![0.0; HISTORY],
            pushed: 0,
        }
    }
}

impl History {
    /// A history that keeps nothing (streams of other similarities).
    pub fn empty() -> Self {
        Self {
            poses: Vec::new(),
            times: Vec::new(),
            pushed: 0,
        }
    }

    pub fn clear(&mut self) {
        self.pushed = 0;
    }

    /// Adds a sample and returns its lagged velocity (the oldest kept sample stands in when
    /// the ring spans less than `lag`).
    pub fn push(&mut self, pose: &PackedPose, t: f64, lag: f64) -> [f64; 6] {
        let k = self.pushed;
        self.poses[k % HISTORY] = *pose;
        self.times[k % HISTORY] = t;
        self.pushed += 1;
        if k == 0 {
            return [0.0; 6];
        }
        let oldest = k.saturating_sub(HISTORY - 1);
        // Same rule as `trajectory_velocities`: the last i < k with t_k - t_i >= lag, else the
        // first available.
        let mut i = oldest;
        let mut j = k - 1;
        while j > oldest {
            if t - self.times[j % HISTORY] >= lag {
                i = j;
                break;
            }
            j -= 1;
        }
        velocity(&self.poses[i % HISTORY], pose, t - self.times[i % HISTORY])
    }
}

#[cfg(test)]
#[allow(clippy::float_cmp)] // exact equality is the property under test
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn pose(k: usize) -> PackedPose {
        let a = 0.01 * k as f64;
        let (s, c) = (0.5 * a).sin_cos();
        [c, 0.0, 0.0, s, 0.3 * a, 0.1 * a * a, 1.0]
    }

    #[test]
    fn a_constant_motion_has_its_velocity_in_half_angles_and_metres_per_second() {
        // 0.01 rad of rotation about z and 3 mm of x per sample at 100 Hz.
        let poses: Vec<PackedPose> = (0..50)
            .map(|k| {
                let mut p = pose(k);
                p[5] = 0.0;
                p
            })
            .collect();
        let t: Vec<f64> = (0..50).map(|k| k as f64 / 100.0).collect();
        let v = trajectory_velocities(&poses, &t, 0.1);
        approx::assert_relative_eq!(v[30][2], 0.5, max_relative = 1e-9);
        approx::assert_relative_eq!(v[30][3], 0.3, max_relative = 1e-9);
        assert_eq!(v[0], [0.0; 6]);
    }

    proptest! {
        /// The stream's ring gives exactly the velocities of the whole-trajectory rule, also
        /// once it has wrapped and for irregular time stamps.
        #[test]
        fn the_streamed_velocity_equals_the_training_rule(
            gaps in proptest::collection::vec(1e-4..0.02f64, 1..900),
            lag in 0.001..0.3f64,
        ) {
            let mut t = vec![0.0];
            for g in &gaps {
                t.push(t[t.len() - 1] + g);
            }
            let poses: Vec<PackedPose> = (0..t.len()).map(pose).collect();
            let expected = trajectory_velocities(&poses, &t, lag);
            let mut history = History::default();
            for (k, (p, &tk)) in poses.iter().zip(&t).enumerate() {
                let got = history.push(p, tk, lag);
                // Beyond the ring's span the oldest kept sample stands in.
                let span_ok = k < HISTORY || t[k] - t[k + 1 - HISTORY] >= lag;
                if span_ok {
                    prop_assert_eq!(got, expected[k], "sample {}", k);
                }
            }
        }
    }
}
