//! Classifier benchmarks (plain `std::time`, no harness): `cargo bench --bench classify
//! [-- SECTION...]` with sections `update` and `search` (default: both).
//!
//! Data: the synthetic generator at the paper's scale, 10 conditions x 15 training trajectories
//! x 404-468 samples at 240 Hz (seed 0), and held-out trajectories of another seed (3 per
//! condition) streamed sample by sample.
//!
//! - `update`: wall time of each [`Classifier::update`] call, median and p99, per similarity,
//!   once with the default decision parameters (conditions are eliminated and one nominated
//!   along the stream, as in use) and once with the rules held off (`warmup` past the end, so
//!   every condition is searched at every sample: the worst case).
//! - `search`: the closest-pose search alone over all 150 training trajectories per sample,
//!   with the previous sample's answers as hints, without hints, and by brute force (checked
//!   equal).
//!
//! Run without `--bench` (as `cargo test --all-targets` does) it streams only two held-out
//! trajectories, as a quick check that it works.

use std::time::{Duration, Instant};

use handover::classify::{Classifier, ConditionIndex, DecisionParams, Similarity};
use handover::dataset::TrainingSet;
use handover::dataset::synth::{SynthOptions, generate};
use handover::geometry::PackedPose;
use handover::gp::{Hyperparameters, KernelKind};

const RATE: f64 = 240.0;

fn set(seed: u64, trajectories: usize) -> TrainingSet {
    TrainingSet::from_doc(generate(&SynthOptions {
        seed,
        conditions: 10,
        trajectories,
        rate_hz: RATE,
    }))
    .expect("synthetic set is valid")
}

fn hyper() -> Hyperparameters {
    Hyperparameters {
        sigma_f: 0.5,
        length_rot: 0.3,
        length_pos: 0.3,
        sigma_n: 0.05,
    }
}

fn indexes(set: &TrainingSet) -> Vec<ConditionIndex> {
    set.conditions
        .iter()
        .map(|c| ConditionIndex::from_condition(c, KernelKind::Paper, hyper()))
        .collect()
}

/// A held-out trajectory as the stream sees it: packed poses and time stamps.
struct Held {
    poses: Vec<PackedPose>,
    t: Vec<f64>,
}

fn held_out(set: &TrainingSet) -> Vec<Held> {
    set.conditions
        .iter()
        .flat_map(|c| &c.trajectories)
        .map(|tr| Held {
            poses: tr.poses.iter().map(|p| p.packed()).collect(),
            t: tr.t.clone(),
        })
        .collect()
}

/// Median and p99 of `times`, in microseconds.
fn summary(times: &mut [Duration]) -> (f64, f64) {
    times.sort();
    let at = |q: f64| {
        let k = ((times.len() - 1) as f64 * q).round() as usize;
        times[k].as_secs_f64() * 1e6
    };
    (at(0.5), at(0.99))
}

fn report(name: &str, times: &mut [Duration]) {
    let (median, p99) = summary(times);
    println!(
        "{name:<44} median {median:>9.2} us   p99 {p99:>9.2} us   ({} samples)",
        times.len()
    );
}

fn bench_update(training: &TrainingSet, held: &[Held]) {
    let similarities = [
        Similarity::Nearest,
        Similarity::KINEMATIC_DEFAULT,
        Similarity::Softmax { temperature: 0.02 },
        Similarity::Paper,
    ];
    for similarity in similarities {
        let classifier = Classifier::new(indexes(training), similarity, DecisionParams::default());
        for (mode, params) in [
            ("rules on", DecisionParams::default()),
            (
                "all active",
                DecisionParams {
                    warmup: usize::MAX,
                    ..DecisionParams::default()
                },
            ),
        ] {
            let mut times = Vec::new();
            let mut out = Vec::with_capacity(16);
            let mut searched = 0usize;
            for h in held {
                let mut stream = classifier.stream(params);
                for (pose, &t) in h.poses.iter().zip(&h.t) {
                    searched += match stream.nominated() {
                        Some(_) => 1,
                        None => stream.rules().active().iter().filter(|a| **a).count(),
                    };
                    let t0 = Instant::now();
                    classifier.update(&mut stream, std::hint::black_box(pose), t, &mut out);
                    times.push(t0.elapsed());
                }
            }
            let mean_active = searched as f64 / times.len() as f64;
            report(
                &format!(
                    "update {} ({mode}, {mean_active:.1} cond.)",
                    similarity.name()
                ),
                &mut times,
            );
        }
    }
}

fn bench_search(training: &TrainingSet, held: &[Held]) {
    let conditions = indexes(training);
    let trajectories: Vec<_> = conditions.iter().flat_map(|c| &c.trajectories).collect();
    let mut hinted = Vec::new();
    let mut cold = Vec::new();
    let mut brute = Vec::new();
    let mut hints = vec![0usize; trajectories.len()];
    let mut sink = 0.0;
    for h in held {
        hints.iter_mut().for_each(|x| *x = 0);
        for (k, pose) in h.poses.iter().enumerate() {
            let t0 = Instant::now();
            for (traj, hint) in trajectories.iter().zip(hints.iter_mut()) {
                let found = traj.closest(pose, *hint);
                *hint = found.index;
                sink += found.distance;
            }
            hinted.push(t0.elapsed());
            let t0 = Instant::now();
            for traj in &trajectories {
                sink += traj.closest(pose, 0).distance;
            }
            cold.push(t0.elapsed());
            if k % 8 == 0 {
                let t0 = Instant::now();
                for traj in &trajectories {
                    sink += traj.closest_brute_force(pose).distance;
                }
                brute.push(t0.elapsed());
                for (traj, hint) in trajectories.iter().zip(&hints) {
                    assert_eq!(traj.closest(pose, *hint), traj.closest_brute_force(pose));
                }
            }
        }
    }
    std::hint::black_box(sink);
    let n = trajectories.len();
    report(
        &format!("search {n} trajectories, previous as hint"),
        &mut hinted,
    );
    report(&format!("search {n} trajectories, hint 0"), &mut cold);
    report(&format!("search {n} trajectories, brute force"), &mut brute);
}

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with('-'))
        .collect();
    let want = |s: &str| args.is_empty() || args.iter().any(|a| a == s);
    // `cargo test --all-targets` runs bench binaries without `--bench`: a quick check then.
    let quick = !std::env::args().any(|a| a == "--bench");
    let training = set(0, 15);
    let mut held = held_out(&set(1, 3));
    if quick {
        held.truncate(2);
    }
    let poses: usize = training
        .conditions
        .iter()
        .flat_map(|c| &c.trajectories)
        .map(|t| t.poses.len())
        .sum();
    println!(
        "training: {} conditions x {} trajectories, {poses} poses; held out: {} trajectories, {} samples",
        training.conditions.len(),
        training.conditions[0].trajectories.len(),
        held.len(),
        held.iter().map(|h| h.poses.len()).sum::<usize>()
    );
    if want("update") {
        bench_update(&training, &held);
    }
    if want("search") {
        bench_search(&training, &held);
    }
}
