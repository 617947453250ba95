use super::*;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// A minimum-jerk straight reach from `p0` to `p1` over `n` samples at 100 Hz, rotating
/// about z from `a0` to `a1` radians.
fn reach(p0: [f64; 3], p1: [f64; 3], a0: f64, a1: f64, n: usize) -> (Vec<PackedPose>, Vec<f64>) {
    let s = |tau: f64| tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau));
    let poses = (0..n)
        .map(|k| {
            let si = s(k as f64 / (n - 1) as f64);
            let a = a0 + (a1 - a0) * si;
            let (sin, cos) = (0.5 * a).sin_cos();
            let p: [f64; 3] = std::array::from_fn(|i| p0[i] + (p1[i] - p0[i]) * si);
            [cos, 0.0, 0.0, sin, p[0], p[1], p[2]]
        })
        .collect();
    (poses, (0..n).map(|k| k as f64 / 100.0).collect())
}

struct Family {
    poses: Vec<Vec<PackedPose>>,
    times: Vec<Vec<f64>>,
}

/// Reaches towards `[0.5, 0, 1]` from scattered starts; ends scattered by `end_scatter`.
fn family(seed: u64, count: usize, end_scatter: f64) -> Family {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut g = |s: f64| {
        if s > 0.0 {
            rng.random_range(-s..s)
        } else {
            0.0
        }
    };
    let mut poses = Vec::new();
    let mut times = Vec::new();
    for _ in 0..count {
        let p0 = [g(0.05), g(0.05), 0.8 + g(0.05)];
        let p1 = [0.5 + g(end_scatter), g(end_scatter), 1.0 + g(end_scatter)];
        let (a0, a1) = (g(0.2), 1.0 + g(0.3));
        let (p, t) = reach(p0, p1, a0, a1, 120);
        poses.push(p);
        times.push(t);
    }
    Family { poses, times }
}

fn dist(a: [f64; 3], b: &PackedPose) -> f64 {
    ((a[0] - b[4]).powi(2) + (a[1] - b[5]).powi(2) + (a[2] - b[6]).powi(2)).sqrt()
}

/// Observation of sample `k` of a trajectory with its phase taken as `k / (T - 1)`.
fn observe(poses: &[PackedPose], t: &[f64], k: usize, lag: f64) -> Observed {
    let v = trajectory_velocities(poses, t, lag);
    observed_at(poses, t, &v, k, k as f64 / (poses.len() - 1) as f64)
}

#[test]
fn half_way_through_a_straight_reach_its_end_is_read_off_the_motion() {
    let train = family(1, 12, 0.04);
    let est = FinalPoseEstimator::fit(&train.poses, &train.times, DEFAULT_LAG_S).unwrap();
    let test = family(2, 6, 0.04);
    let (mut err, mut mean_err) = (0.0, 0.0);
    for (p, t) in test.poses.iter().zip(&test.times) {
        let pred = est.predict(&observe(p, t, 60, DEFAULT_LAG_S));
        let truth = p[p.len() - 1];
        err += dist(pred.position, &truth);
        mean_err += dist([0.5, 0.0, 1.0], &truth);
        // The rotation about z is recovered too (the final angles scatter by +-0.3 rad).
        let angle = |q: [f64; 4]| 2.0 * q[3].atan2(q[0]);
        assert!(
            (angle(pred.orientation) - angle([truth[0], truth[1], truth[2], truth[3]])).abs()
                < 0.03,
            "{pred:?} against {truth:?}"
        );
    }
    // The ends scatter by +-4 cm per axis; half way, the start and the current pose and
    // velocity say where this reach is heading, to within the phase bin's width.
    assert!(
        mean_err / 6.0 > 0.02,
        "the ends do vary: {} m",
        mean_err / 6.0
    );
    assert!(
        err < 0.15 * mean_err,
        "mean error {} m against {} m for the mean end",
        err / 6.0,
        mean_err / 6.0
    );
}

#[test]
fn an_end_unrelated_to_the_motion_is_predicted_by_the_condition_mean() {
    // Every reach aims at the same point; then the end is displaced at random at the last
    // sample, so nothing observed before says where it goes.
    let mut train = family(3, 15, 0.0);
    let mut rng = StdRng::seed_from_u64(9);
    for p in &mut train.poses {
        let last = p.len() - 1;
        for a in 4..7 {
            p[last][a] += rng.random_range(-0.03..0.03);
        }
    }
    let est = FinalPoseEstimator::fit(&train.poses, &train.times, DEFAULT_LAG_S).unwrap();
    let mid = &est.bins[PHASE_BINS / 2].position;
    let mean: Vec<f64> = (0..3)
        .map(|a| {
            train
                .poses
                .iter()
                .map(|p| p[p.len() - 1][4 + a])
                .sum::<f64>()
                / 15.0
        })
        .collect();
    let pred = est.predict(&observe(
        &train.poses[0],
        &train.times[0],
        60,
        DEFAULT_LAG_S,
    ));
    for a in 0..3 {
        assert!(
            (pred.position[a] - mean[a]).abs() < 0.01,
            "{pred:?} against the mean {mean:?} ({mid:?})"
        );
    }
    // The leave-one-out error reports the scatter it cannot explain.
    assert!(mid.loo_rmse > 0.015 && mid.loo_rmse < 0.05, "{mid:?}");
}

#[test]
fn the_streamed_observation_equals_the_recorded_one() {
    let f = family(4, 1, 0.02);
    let (p, t) = (&f.poses[0], &f.times[0]);
    let v = trajectory_velocities(p, t, DEFAULT_LAG_S);
    let mut observer = Observer::new(DEFAULT_LAG_S);
    assert!(observer.observed(0.0).is_none());
    for k in 0..p.len() {
        observer.push(&p[k], t[k]);
        assert_eq!(observer.observed(0.3), Some(observed_at(p, t, &v, k, 0.3)));
    }
    observer.reset();
    assert!(observer.observed(0.0).is_none());
}

#[test]
fn an_estimator_reads_back_from_json_to_the_same_predictions() {
    let train = family(5, 5, 0.03);
    let est = FinalPoseEstimator::fit(&train.poses, &train.times, DEFAULT_LAG_S).unwrap();
    let back: FinalPoseEstimator =
        serde_json::from_str(&serde_json::to_string(&est).unwrap()).unwrap();
    let o = observe(&train.poses[1], &train.times[1], 40, DEFAULT_LAG_S);
    assert_eq!(back.predict(&o), est.predict(&o));
    assert_eq!(est.bins.len(), PHASE_BINS);
}

#[test]
fn fewer_than_two_trajectories_give_no_estimator() {
    let f = family(6, 1, 0.02);
    assert!(FinalPoseEstimator::fit(&f.poses, &f.times, DEFAULT_LAG_S).is_none());
}
