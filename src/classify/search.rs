//! Exact closest-pose search in one training trajectory (SPEC 6, step 1).
//!
//! The paper takes, for every training trajectory `j`, the pose `c_j` closest to the observed
//! pose by `d_mag` "of an arbitrary time stamp". Brute force is `T` evaluations of `d_mag` per
//! trajectory and sample; at paper scale (150 trajectories x ~440 poses) that is ~66,000
//! `arccos` per sample. [`TrajectoryIndex::closest`] returns the *same* pose with far fewer:
//!
//! - the trajectory is cut into blocks of [`BLOCK`] consecutive poses, each with a bounding ball
//!   on positions (centre, radius) and on orientations (centre quaternion, radius in `d_arc`);
//! - because `d_mag = d_arc + |dp|` is a sum of two metrics, the triangle inequality gives the
//!   lower bound `max(0, |p - c_p| - r_p) + max(0, d_arc(q, c_q) - r_q)` for every pose of a
//!   block, and blocks whose bound cannot beat the best pose so far are skipped;
//! - within a block, `|dp| >= best` rejects a pose before its `arccos` is computed;
//! - the search starts from a caller-supplied hint (the previous sample's answer), so that the
//!   first upper bound is already tight in a stream.
//!
//! Ties are broken towards the smaller index, exactly as a forward brute-force scan with strict
//! `<` does, so the result is identical to [`TrajectoryIndex::closest_brute_force`].

use crate::geometry::{PackedPose, d_arc_raw, d_mag_packed};

/// Poses per block. Measured on synthetic paper-like trajectories; 8-16 are all close.
pub const BLOCK: usize = 12;

#[derive(Debug, Clone)]
struct Block {
    start: usize,
    end: usize,
    centre: PackedPose,
    radius_pos: f64,
    radius_rot: f64,
}

/// One training trajectory prepared for closest-pose queries.
#[derive(Debug, Clone)]
pub struct TrajectoryIndex {
    poses: Vec<PackedPose>,
    blocks: Vec<Block>,
    /// Time stamps of the poses (seconds).
    times: Vec<f64>,
    /// Lagged velocity of every pose for the kinematic similarity (see
    /// [`TrajectoryIndex::prepare_velocities`]; zeros until then).
    velocities: Vec<[f64; 6]>,
}

/// The closest pose of a trajectory: its index and `d_mag` to the query.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Closest {
    pub index: usize,
    pub distance: f64,
}

impl Closest {
    /// Is `(distance, index)` strictly better than `self` in the brute-force order?
    #[inline]
    fn improved_by(&self, distance: f64, index: usize) -> bool {
        distance < self.distance || (distance <= self.distance && index < self.index)
    }
}

impl TrajectoryIndex {
    /// Builds the index; `poses` must be non-empty and sign-continuous.
    pub fn new(poses: Vec<PackedPose>) -> Self {
        let blocks = poses
            .chunks(BLOCK)
            .enumerate()
            .map(|(b, chunk)| {
                let centre = chunk[chunk.len() / 2];
                let (mut radius_pos, mut radius_rot) = (0.0f64, 0.0f64);
                for p in chunk {
                    let (rot, pos) = crate::geometry::d_parts_packed(&centre, p);
                    radius_pos = radius_pos.max(pos);
                    radius_rot = radius_rot.max(rot);
                }
                // Round-off margin so that the bound stays a bound.
                Block {
                    start: b * BLOCK,
                    end: b * BLOCK + chunk.len(),
                    centre,
                    radius_pos: radius_pos * (1.0 + 1e-12) + 1e-12,
                    radius_rot: radius_rot * (1.0 + 1e-12) + 1e-12,
                }
            })
            .collect();
        let n = poses.len();
        Self {
            poses,
            blocks,
            times: (0..n).map(|k| k as f64).collect(),
            velocities: vec![[0.0; 6]; n],
        }
    }

    /// An index with the poses' time stamps (`t.len() == poses.len()`, increasing); without
    /// them ([`TrajectoryIndex::new`]) the poses are taken to be one second apart.
    pub fn with_times(poses: Vec<PackedPose>, t: Vec<f64>) -> Self {
        debug_assert_eq!(poses.len(), t.len());
        Self {
            times: t,
            ..Self::new(poses)
        }
    }

    /// Computes each pose's velocity over `lag` seconds ([`super::kinematics`]).
    pub fn prepare_velocities(&mut self, lag: f64) {
        self.velocities = super::kinematics::trajectory_velocities(&self.poses, &self.times, lag);
    }

    /// Time stamps of the poses.
    pub fn times(&self) -> &[f64] {
        &self.times
    }

    /// Velocities of the poses (zeros before [`TrajectoryIndex::prepare_velocities`]).
    pub fn velocities(&self) -> &[[f64; 6]] {
        &self.velocities
    }

    /// The poses, in time order.
    pub fn poses(&self) -> &[PackedPose] {
        &self.poses
    }

    /// Number of poses.
    pub fn len(&self) -> usize {
        self.poses.len()
    }

    /// Always false: an index holds at least one pose.
    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// Exact closest pose to `query`, starting from `hint` (any index; out of range is clamped).
    pub fn closest(&self, query: &PackedPose, hint: usize) -> Closest {
        let hint = hint.min(self.poses.len() - 1);
        let mut best = Closest {
            index: hint,
            distance: d_mag_packed(query, &self.poses[hint]),
        };
        let qq = [query[0], query[1], query[2], query[3]];
        for block in &self.blocks {
            let c = &block.centre;
            let (dx, dy, dz) = (query[4] - c[4], query[5] - c[5], query[6] - c[6]);
            let lb_pos = ((dx * dx + dy * dy + dz * dz).sqrt() - block.radius_pos).max(0.0);
            // `>` not `>=`: a pose at exactly the best distance with a smaller index still wins.
            if lb_pos > best.distance {
                continue;
            }
            let lb_rot = (d_arc_raw(qq, [c[0], c[1], c[2], c[3]]) - block.radius_rot).max(0.0);
            if lb_pos + lb_rot > best.distance {
                continue;
            }
            for index in block.start..block.end {
                let p = &self.poses[index];
                let (dx, dy, dz) = (query[4] - p[4], query[5] - p[5], query[6] - p[6]);
                if (dx * dx + dy * dy + dz * dz).sqrt() > best.distance {
                    continue;
                }
                let distance = d_mag_packed(query, p);
                if best.improved_by(distance, index) {
                    best = Closest { index, distance };
                }
            }
        }
        best
    }

    /// Reference: a forward scan over every pose, strict `<`.
    pub fn closest_brute_force(&self, query: &PackedPose) -> Closest {
        let mut best = Closest {
            index: 0,
            distance: f64::INFINITY,
        };
        for (index, p) in self.poses.iter().enumerate() {
            let distance = d_mag_packed(query, p);
            if distance < best.distance {
                best = Closest { index, distance };
            }
        }
        best
    }
}

#[cfg(test)]
#[allow(clippy::float_cmp)] // exact equality is the property under test
mod tests {
    use super::*;
    use crate::geometry::Pose;
    use nalgebra::{UnitQuaternion, Vector3};
    use proptest::prelude::*;

    fn wiggly_trajectory(n: usize, phase: f64) -> Vec<PackedPose> {
        (0..n)
            .map(|k| {
                let s = k as f64 / n as f64;
                Pose {
                    position: Vector3::new(s, (7.0 * s + phase).sin() * 0.2, (3.0 * s).cos() * 0.1),
                    orientation: UnitQuaternion::from_euler_angles(
                        s * 2.0,
                        phase - s,
                        (5.0 * s).sin(),
                    ),
                }
                .packed()
            })
            .collect()
    }

    proptest! {
        #[test]
        fn closest_equals_brute_force(
            n in 1usize..300, phase in -1.0f64..1.0, hint in 0usize..400,
            x in -0.5f64..1.5, y in -0.5f64..0.5, z in -0.5f64..0.5,
            r in -2.0f64..2.0, pch in -2.0f64..2.0, yaw in -2.0f64..2.0,
        ) {
            let index = TrajectoryIndex::new(wiggly_trajectory(n, phase));
            let query = Pose { position: Vector3::new(x, y, z), orientation: UnitQuaternion::from_euler_angles(r, pch, yaw) }.packed();
            prop_assert_eq!(index.closest(&query, hint), index.closest_brute_force(&query));
        }

        #[test]
        fn closest_equals_brute_force_on_the_trajectory_itself(n in 2usize..200, k in 0usize..200, hint in 0usize..200) {
            let poses = wiggly_trajectory(n, 0.3);
            let query = poses[k % n];
            let index = TrajectoryIndex::new(poses);
            let found = index.closest(&query, hint);
            prop_assert_eq!(found, index.closest_brute_force(&query));
            prop_assert_eq!(found.distance, 0.0);
        }
    }

    #[test]
    fn ties_go_to_the_smaller_index_like_brute_force() {
        let p = Pose::identity().packed();
        let index = TrajectoryIndex::new(vec![p; 40]);
        assert_eq!(index.closest(&p, 33).index, 0);
    }
}
