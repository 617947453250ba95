//! GP benchmarks (plain `std::time`, no harness): `cargo bench --bench gp [-- SECTION...]`
//! with sections `gram`, `cholesky`, `predict`, `rollout`, `fit`, `sweep` (default: all but
//! `sweep`).
//!
//! Data: `handover synth --seed 0 --trajectories 15` (the product's generator), the paper's
//! scale: 10 conditions x 15 trajectories x 404-468 samples at 240 Hz.

use std::time::{Duration, Instant};

use handover::dataset::synth::{SynthOptions, generate};
use handover::dataset::{Condition, TrainingSet};
use handover::geometry::{PackedPose, Pose, rollout_step};
use handover::gp::cholesky::cholesky_with_jitter;
use handover::gp::gram::gram_matrix;
use handover::gp::kernel::{PaperKernel, ProductKernel};
use handover::gp::{
    FitOptions, Hyperparameters, KernelKind, Subsample, fit_condition, fit_conditions,
};

const RATE: f64 = 240.0;

/// The product's seeded synthetic generator (`handover synth`) at the paper's scale.
fn synthetic(conditions: usize, trajectories: usize, seed: u64) -> TrainingSet {
    let doc = generate(&SynthOptions {
        seed,
        conditions,
        trajectories,
        rate_hz: RATE,
    });
    TrainingSet::from_doc(doc).expect("the generator's output validates")
}

fn all_inputs(c: &Condition) -> Vec<PackedPose> {
    c.trajectories
        .iter()
        .flat_map(|t| t.poses[..t.poses.len() - 1].iter().map(Pose::packed))
        .collect()
}

/// Median wall time of `reps` runs of `f`.
fn time<T>(reps: usize, mut f: impl FnMut() -> T) -> Duration {
    let mut times: Vec<Duration> = (0..reps)
        .map(|_| {
            let t0 = Instant::now();
            std::hint::black_box(f());
            t0.elapsed()
        })
        .collect();
    times.sort();
    times[times.len() / 2]
}

fn report(name: &str, d: Duration) {
    println!("{name:<48} {:>12.3} ms", d.as_secs_f64() * 1e3);
}

fn hyper() -> Hyperparameters {
    Hyperparameters {
        sigma_f: 0.5,
        length_rot: 0.3,
        length_pos: 0.3,
        sigma_n: 0.05,
    }
}

fn bench_gram(set: &TrainingSet) {
    let xs: Vec<PackedPose> = all_inputs(&set.conditions[0])
        .into_iter()
        .step_by(6)
        .take(1000)
        .collect();
    assert_eq!(xs.len(), 1000);
    report(
        "gram n=1000 paper (rayon)",
        time(7, || gram_matrix(&PaperKernel, &hyper(), &xs, 0.0025)),
    );
    report(
        "gram n=1000 product (rayon)",
        time(7, || gram_matrix(&ProductKernel, &hyper(), &xs, 0.0025)),
    );
}

fn bench_cholesky(set: &TrainingSet) {
    let xs: Vec<PackedPose> = all_inputs(&set.conditions[0])
        .into_iter()
        .step_by(6)
        .take(1000)
        .collect();
    let k = gram_matrix(&ProductKernel, &hyper(), &xs, 0.0025);
    report(
        "cholesky n=1000 (faer, 1 thread)",
        time(7, || cholesky_with_jitter(k.as_ref(), faer::Par::Seq)),
    );
    report(
        "cholesky n=1000 (faer, rayon)",
        time(7, || cholesky_with_jitter(k.as_ref(), faer::Par::rayon(0))),
    );
}

fn fitted(set: &TrainingSet, opts: &FitOptions) -> Option<handover::gp::ConditionGp> {
    let c = &set.conditions[3];
    match fit_condition(&c.label, c, opts) {
        Ok(gp) => Some(gp),
        Err(e) => {
            println!("{:?} kernel: {e}", opts.kernel);
            None
        }
    }
}

fn bench_predict(set: &TrainingSet) {
    for kernel in [KernelKind::Paper, KernelKind::Product, KernelKind::Chordal] {
        let opts = FitOptions {
            kernel,
            ..FitOptions::default()
        };
        let Some(gp) = fitted(set, &opts) else {
            continue;
        };
        let kernel = gp.kernel;
        let x = set.conditions[3].trajectories[0].poses[100].packed();
        let mut scratch = gp.scratch();
        let mut mean = [0.0; 6];
        let mut out = handover::gp::Prediction::default();
        let reps = 2000;
        let d = time(5, || {
            for _ in 0..reps {
                gp.predict_mean_into(std::hint::black_box(&x), &mut scratch, &mut mean);
            }
        });
        report(
            &format!(
                "predict_mean_into n={} {kernel:?} (per pose)",
                gp.points_used
            ),
            d / reps as u32,
        );
        let d = time(5, || {
            for _ in 0..200 {
                gp.predict_into(std::hint::black_box(&x), &mut scratch, &mut out);
            }
        });
        report(
            &format!("predict_into n={} {kernel:?} (per pose)", gp.points_used),
            d / 200,
        );
    }
}

fn bench_rollout(set: &TrainingSet) {
    for kernel in [KernelKind::Paper, KernelKind::Product, KernelKind::Chordal] {
        let opts = FitOptions {
            kernel,
            ..FitOptions::default()
        };
        let Some(gp) = fitted(set, &opts) else {
            continue;
        };
        let start = set.conditions[3].trajectories[0].poses[50];
        let mut scratch = gp.scratch();
        let d = time(21, || {
            let mut pose = start;
            let mut v = [0.0; 6];
            for _ in 0..250 {
                gp.predict_mean_into(&pose.packed(), &mut scratch, &mut v);
                pose = rollout_step(&pose, &v, gp.dt);
            }
            pose
        });
        report(
            &format!("rollout 250 steps mean n={} {kernel:?}", gp.points_used),
            d,
        );
    }
}

fn bench_fit(set: &TrainingSet) {
    for kernel in [KernelKind::Auto, KernelKind::Product, KernelKind::Chordal] {
        let opts = FitOptions {
            kernel,
            ..FitOptions::default()
        };
        let t0 = Instant::now();
        let models = fit_conditions(set, &opts, &|_| {}).expect("synthetic set fits");
        let d = t0.elapsed();
        let kinds: Vec<_> = models.iter().map(|m| m.kernel).collect();
        report(
            &format!(
                "fit 10x15 set, {kernel:?} -> {:?}..., n={}/{}",
                kinds[0], models[0].points_used, models[0].points_total
            ),
            d,
        );
    }
}

/// Held-out one-step velocity RMSE and cost against model size (chooses `max_points`).
fn sweep(set: &TrainingSet) {
    let held_out = synthetic(10, 3, 77);
    for kernel in [KernelKind::Product, KernelKind::Paper] {
        for subsample in [Subsample::Stride, Subsample::FarthestPoint] {
            for max_points in [200, 400, 800, 1200] {
                let opts = FitOptions {
                    kernel,
                    max_points: Some(max_points),
                    subsample,
                    ..FitOptions::default()
                };
                let t0 = Instant::now();
                let c = &set.conditions[3];
                let gp = match fit_condition(&c.label, c, &opts) {
                    Ok(gp) => gp,
                    Err(e) => {
                        println!("sweep {kernel:?} {subsample:?} max_points={max_points}: {e}");
                        continue;
                    }
                };
                let fit_time = t0.elapsed();
                let mut se = [0.0; 6];
                let mut count = 0usize;
                let mut scratch = gp.scratch();
                let mut mean = [0.0; 6];
                for traj in &held_out.conditions[3].trajectories {
                    let v = handover::geometry::velocity_targets(&traj.t, &traj.poses)
                        .expect("targets");
                    for (p, target) in traj.poses.iter().zip(&v.values).step_by(5) {
                        gp.predict_mean_into(&p.packed(), &mut scratch, &mut mean);
                        for o in 0..6 {
                            se[o] += (mean[o] - target[o]).powi(2);
                        }
                        count += 1;
                    }
                }
                let rmse: Vec<String> = se
                    .iter()
                    .map(|s| format!("{:.4}", (s / count as f64).sqrt()))
                    .collect();
                println!(
                    "sweep {kernel:?} {subsample:?} max_points={max_points}: fit {:.2} s, rmse [{}]",
                    fit_time.as_secs_f64(),
                    rmse.join(", ")
                );
            }
        }
    }
}

fn main() {
    // `cargo test --all-targets` runs bench binaries too, without `--bench`: nothing to do then.
    if !std::env::args().any(|a| a == "--bench") {
        return;
    }
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with('-'))
        .collect();
    let want = |s: &str| {
        if args.is_empty() {
            s != "sweep"
        } else {
            args.iter().any(|a| a == s)
        }
    };
    let set = synthetic(10, 15, 0);
    let inputs: usize = set.conditions.iter().map(|c| all_inputs(c).len()).sum();
    println!(
        "synthetic set: {} conditions x {} trajectories, {} GP inputs ({} per condition), {} threads",
        set.conditions.len(),
        set.conditions[0].trajectories.len(),
        inputs,
        inputs / set.conditions.len(),
        rayon::current_num_threads()
    );
    if want("gram") {
        bench_gram(&set);
    }
    if want("cholesky") {
        bench_cholesky(&set);
    }
    if want("predict") {
        bench_predict(&set);
    }
    if want("rollout") {
        bench_rollout(&set);
    }
    if want("fit") {
        bench_fit(&set);
    }
    if want("sweep") {
        sweep(&set);
    }
}
