use super::*;
use crate::dataset::TrainingSet;
use crate::geometry::{Pose, d_arc, d_mag};

fn small() -> SynthOptions {
    SynthOptions {
        seed: 7,
        conditions: 10,
        trajectories: 8,
        rate_hz: 240.0,
    }
}

fn final_poses(set: &TrainingSet) -> Vec<Vec<Pose>> {
    set.conditions
        .iter()
        .map(|c| {
            c.trajectories
                .iter()
                .map(|t| t.poses[t.len() - 1])
                .collect()
        })
        .collect()
}

fn first_poses(set: &TrainingSet) -> Vec<Vec<Pose>> {
    set.conditions
        .iter()
        .map(|c| c.trajectories.iter().map(|t| t.poses[0]).collect())
        .collect()
}

fn mean_distance(a: &[Pose], b: &[Pose], same: bool) -> f64 {
    let mut sum = 0.0;
    let mut n = 0;
    for (i, x) in a.iter().enumerate() {
        for (j, y) in b.iter().enumerate() {
            if same && i == j {
                continue;
            }
            sum += d_mag(x, y);
            n += 1;
        }
    }
    sum / n as f64
}

/// Leave-one-out 1-nearest-neighbour accuracy on one pose per trajectory.
fn one_nn_accuracy(poses: &[Vec<Pose>]) -> f64 {
    let mut right = 0usize;
    let mut total = 0;
    for (c, group) in poses.iter().enumerate() {
        for (j, x) in group.iter().enumerate() {
            let mut best = (f64::INFINITY, usize::MAX);
            for (c2, group2) in poses.iter().enumerate() {
                for (j2, y) in group2.iter().enumerate() {
                    if c2 == c && j2 == j {
                        continue;
                    }
                    let d = d_mag(x, y);
                    if d < best.0 {
                        best = (d, c2);
                    }
                }
            }
            right += usize::from(best.1 == c);
            total += 1;
        }
    }
    right as f64 / total as f64
}

#[test]
fn the_same_seed_gives_byte_identical_output_and_another_seed_does_not() {
    let a = serde_json::to_vec(&generate(&small())).unwrap();
    let b = serde_json::to_vec(&generate(&small())).unwrap();
    assert_eq!(a, b);
    let other = SynthOptions { seed: 8, ..small() };
    assert_ne!(a, serde_json::to_vec(&generate(&other)).unwrap());
}

#[test]
fn the_default_set_has_ten_labelled_conditions_of_twenty_trajectories_at_240_hz() {
    let options = SynthOptions::default();
    assert_eq!(options.check(), Ok(()));
    let doc = generate(&options);
    let labels: Vec<&str> = doc.conditions.iter().map(|c| c.label.as_str()).collect();
    assert_eq!(labels, LABELS);
    for condition in &doc.conditions {
        assert_eq!(condition.trajectories.len(), 20);
        for trajectory in &condition.trajectories {
            let n = trajectory.samples.len();
            assert!((404..=468).contains(&n), "{n} samples");
        }
    }
    let set = TrainingSet::from_doc(doc).unwrap();
    for condition in set.summary().conditions {
        approx::assert_relative_eq!(condition.median_rate_hz, 240.0, max_relative = 1e-9);
    }
}

#[test]
fn generated_sets_pass_validation_for_every_condition_count_and_rate() {
    for conditions in [1, 3, 10] {
        for rate_hz in [100.0, 240.0] {
            let options = SynthOptions {
                seed: 1,
                conditions,
                trajectories: 2,
                rate_hz,
            };
            let set = TrainingSet::from_doc(generate(&options)).unwrap();
            assert_eq!(set.conditions.len(), conditions);
            let summary = set.summary();
            approx::assert_relative_eq!(
                summary.conditions[0].median_rate_hz,
                rate_hz,
                max_relative = 1e-9
            );
        }
    }
}

#[test]
fn generated_orientations_are_unit_quaternions() {
    let doc = generate(&small());
    for sample in doc
        .conditions
        .iter()
        .flat_map(|c| &c.trajectories)
        .flat_map(|t| &t.samples)
    {
        let norm = sample.orientation.iter().map(|v| v * v).sum::<f64>().sqrt();
        approx::assert_abs_diff_eq!(norm, 1.0, epsilon = 1e-12);
    }
}

#[test]
fn final_poses_of_different_conditions_are_far_apart_compared_with_their_spread() {
    let set = TrainingSet::from_doc(generate(&small())).unwrap();
    let finals = final_poses(&set);
    let within = finals
        .iter()
        .map(|f| mean_distance(f, f, true))
        .fold(0.0, f64::max);
    let mut between = f64::INFINITY;
    for a in 0..finals.len() {
        for b in a + 1..finals.len() {
            between = between.min(mean_distance(&finals[a], &finals[b], false));
        }
    }
    assert!(
        between > 2.0 * within,
        "closest conditions {between:.3} apart, widest spread {within:.3}"
    );
    assert!(one_nn_accuracy(&finals) > 0.95);
}

#[test]
fn start_poses_of_different_conditions_overlap() {
    let options = SynthOptions {
        trajectories: 20,
        ..small()
    };
    let set = TrainingSet::from_doc(generate(&options)).unwrap();
    let accuracy = one_nn_accuracy(&first_poses(&set));
    assert!(
        accuracy < 0.4,
        "first-pose 1-NN is right {accuracy:.2} of the time"
    );
}

#[test]
fn a_reach_starts_and_ends_at_rest_and_is_monotone_in_minimum_jerk_time() {
    approx::assert_abs_diff_eq!(minimum_jerk(0.0), 0.0);
    approx::assert_abs_diff_eq!(minimum_jerk(1.0), 1.0);
    approx::assert_abs_diff_eq!(minimum_jerk(0.5), 0.5);
    let mut last = 0.0;
    for k in 1..=100 {
        let s = minimum_jerk(f64::from(k) / 100.0);
        assert!(s >= last);
        last = s;
    }
}

#[test]
fn no_nominal_reach_rotates_near_half_a_turn() {
    // slerp's shortest path flips direction near 180 degrees; keep well away from it.
    for label in LABELS {
        let shape = nominal(label);
        let angle = 2.0 * d_arc(&shape.start_orientation, &shape.final_orientation);
        assert!(angle.to_degrees() < 140.0, "{label}: {angle}");
    }
}

#[test]
fn options_that_cannot_give_a_valid_set_are_rejected() {
    let base = SynthOptions::default();
    for (options, want) in [
        (
            SynthOptions {
                conditions: 0,
                ..base.clone()
            },
            SynthError::Conditions(0),
        ),
        (
            SynthOptions {
                conditions: 11,
                ..base.clone()
            },
            SynthError::Conditions(11),
        ),
        (
            SynthOptions {
                trajectories: 1,
                ..base.clone()
            },
            SynthError::Trajectories(1),
        ),
    ] {
        assert_eq!(options.check(), Err(want));
    }
    let bad_rate = SynthOptions {
        rate_hz: 0.0,
        ..base
    };
    assert!(matches!(bad_rate.check(), Err(SynthError::Rate(_))));
}

#[test]
fn sensor_noise_has_the_stated_size_and_drifts_slowly() {
    let mut rng = StdRng::seed_from_u64(5);
    let reach = Reach::draw(&nominal("b-l"), &mut rng);
    let samples = reach.sample(240.0, &mut rng);
    let last = (samples.len() - 1) as f64;
    let residuals: Vec<Vector3<f64>> = samples
        .iter()
        .enumerate()
        .map(|(k, s)| Vector3::from(s.position) - reach.pose_at(k as f64 / last).0)
        .collect();
    let rms = |v: &[Vector3<f64>]| {
        (v.iter().map(|r| r.norm_squared()).sum::<f64>() / (3 * v.len()) as f64).sqrt()
    };
    let per_axis = rms(&residuals);
    assert!((0.0005..0.002).contains(&per_axis), "{per_axis}");
    let steps: Vec<Vector3<f64>> = residuals.windows(2).map(|w| w[1] - w[0]).collect();
    let per_step = rms(&steps);
    assert!(per_step < 0.4 * per_axis, "{per_step} vs {per_axis}");
}

#[test]
fn the_documented_table_matches_the_nominal_final_poses() {
    let table = [
        ("b-r", 65.0, -10.0, [0.0, -10.0, -2.0]),
        ("b-u", 0.0, -40.0, [0.0, 0.0, 5.0]),
        ("b-l", -65.0, -10.0, [0.0, 10.0, -2.0]),
        ("t-r", 65.0, 25.0, [0.0, -10.0, 2.0]),
        ("t-d", 0.0, 65.0, [2.0, 0.0, -6.0]),
        ("t-l", -65.0, 25.0, [0.0, 10.0, 2.0]),
        ("a-d", 0.0, 95.0, [-1.0, 0.0, -3.0]),
        ("a-l", -65.0, 55.0, [-3.0, 10.0, 5.0]),
        ("r-u", 85.0, -30.0, [2.0, 0.0, 7.0]),
        ("r-d", 85.0, 40.0, [4.0, 0.0, -8.0]),
    ];
    for (label, roll, pitch, shift_cm) in table {
        let shape = nominal(label);
        let want = rpy_deg(roll, pitch, 0.0);
        assert!(d_arc(&shape.final_orientation, &want) < 1e-9, "{label}");
        let shift = shape.final_position - Vector3::from(HANDOVER_POINT);
        for k in 0..3 {
            approx::assert_abs_diff_eq!(shift[k] * 100.0, shift_cm[k], epsilon = 1e-9);
        }
    }
}

#[test]
fn every_pair_of_conditions_ends_at_least_24_degrees_and_0_3_in_d_mag_apart() {
    for (i, a) in LABELS.iter().enumerate() {
        for b in &LABELS[i + 1..] {
            let (na, nb) = (nominal(a), nominal(b));
            let angle = 2.0 * d_arc(&na.final_orientation, &nb.final_orientation);
            assert!(angle.to_degrees() > 24.0, "{a} {b}: {angle}");
            let pa = Pose {
                position: na.final_position,
                orientation: na.final_orientation,
            };
            let pb = Pose {
                position: nb.final_position,
                orientation: nb.final_orientation,
            };
            assert!(d_mag(&pa, &pb) > 0.3, "{a} {b}");
        }
    }
}

/// Leave-one-out: the condition holding the pose closest (any time step) to the pose observed
/// after fraction `f` of each trajectory.
fn closest_pose_accuracy(set: &TrainingSet, f: f64) -> f64 {
    let mut right = 0usize;
    let mut total = 0usize;
    for (c, condition) in set.conditions.iter().enumerate() {
        for (j, trajectory) in condition.trajectories.iter().enumerate() {
            let k = ((f * trajectory.len() as f64).ceil() as usize).clamp(1, trajectory.len()) - 1;
            let x = &trajectory.poses[k];
            let mut best = (f64::INFINITY, usize::MAX);
            for (c2, other) in set.conditions.iter().enumerate() {
                for (j2, t2) in other.trajectories.iter().enumerate() {
                    if (c2, j2) == (c, j) {
                        continue;
                    }
                    for y in &t2.poses {
                        let d = d_mag(x, y);
                        if d < best.0 {
                            best = (d, c2);
                        }
                    }
                }
            }
            right += usize::from(best.1 == c);
            total += 1;
        }
    }
    right as f64 / total as f64
}

#[test]
fn the_condition_becomes_clear_only_as_the_reach_unfolds() {
    let set = TrainingSet::from_doc(generate(&small())).unwrap();
    let accuracy: Vec<f64> = [0.0, 0.2, 0.4, 0.6, 1.0]
        .iter()
        .map(|&f| closest_pose_accuracy(&set, f))
        .collect();
    // Seed 7 measured: 0.19, 0.16, 0.71, 0.99, 1.00 (chance 0.10).
    assert!(accuracy[0] < 0.4, "{accuracy:?}");
    assert!(accuracy[2] > accuracy[0] + 0.2, "{accuracy:?}");
    assert!(accuracy[4] > 0.9, "{accuracy:?}");
}
