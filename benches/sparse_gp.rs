//! Exact against sparse GP prediction (plain `std::time`, no harness):
//! `cargo bench --bench sparse_gp -- SECTION [--data FILE] [--model FILE]` with sections
//!
//! - `rollout`: 250-step rollouts at the paper's scale (`handover synth --seed 1
//!   --trajectories 15`: 10 conditions x 15 trajectories x ~440 poses at 240 Hz), exact
//!   800-point GP against sparse predictors of `m` inducing poses, with variances every 50
//!   steps (as served) and every step; medians of 21 runs over 5 start poses. Also the fit
//!   time of the exact GPs and of the sparse predictors, and the bytes each condition's GP
//!   keeps ([`handover::gp::ConditionGp::resident_bytes`]).
//! - `accuracy`: held-out one-step velocity RMSE and final-pose errors ([`evaluate`]) of the
//!   exact GP and of sparse variants built from the same fit (same hyperparameters, same
//!   classifier, so the same nominations), on the paper-scale synthetic set or `--data FILE`.
//!   Split by id order: the first 60 % of each condition's trajectories train, the rest test.
//!   The DTW-1NN classifier of the same split is reported beside it. The decision thresholds
//!   are the built-in defaults, or with `--calibrate` the default calibration's choice on the
//!   training part (sets where the defaults nominate nothing have no post-nomination errors).
//! - `rss --model FILE`: `VmRSS` of this process before and after reading a model file and
//!   building its classifier (what a server holds per model).

use std::time::{Duration, Instant};

use handover::classify::Similarity;
use handover::dataset::synth::{SynthOptions, generate};
use handover::dataset::{Condition, TrainingSet, load_training_set};
use handover::evaluate::report::{Report, evaluate};
use handover::gp::fit::{condition_data, with_sparse};
use handover::gp::{ConditionGp, FitOptions, SparseMethod, SparseOptions, fit_conditions};
use handover::model::{Model, ModelOptions};
use handover::predict::{RolloutScratch, StdStride, rollout_into};

/// The paper-scale synthetic set, `handover synth --seed 1 --trajectories 15`.
fn paper_scale() -> TrainingSet {
    let doc = generate(&SynthOptions {
        seed: 1,
        trajectories: 15,
        ..SynthOptions::default()
    });
    TrainingSet::from_doc(doc).expect("the generator's output validates")
}

/// Median wall time of `reps` runs of `f`.
fn median<T>(reps: usize, mut f: impl FnMut() -> T) -> Duration {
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

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

const INDUCING: [usize; 5] = [50, 100, 150, 200, 300];

/// `gp` with a sparse predictor built on `condition`'s inputs.
fn sparse_of(
    gp: &ConditionGp,
    condition: &Condition,
    fit: &FitOptions,
    opts: &SparseOptions,
) -> ConditionGp {
    let data =
        condition_data(&condition.label, condition, fit.dedup, fit.resample_hz).expect("targets");
    let sparse = with_sparse(gp.clone(), &data, opts).expect("sparse predictor");
    assert!(sparse.sparse().is_some(), "{}", sparse.kernel_reason);
    sparse
}

fn rollout_section() {
    let set = paper_scale();
    let exact_opts = FitOptions {
        sparse: None,
        ..FitOptions::default()
    };
    let t0 = Instant::now();
    let gps = fit_conditions(&set, &exact_opts, &|_| {}).expect("fits");
    let exact_fit = t0.elapsed();
    println!(
        "fit exact GPs, 10 conditions, n={}/{}: {:.1} s",
        gps[0].points_used,
        gps[0].points_total,
        exact_fit.as_secs_f64()
    );
    let c = 3;
    let condition = &set.conditions[c];
    let starts: Vec<_> = condition.trajectories[..5]
        .iter()
        .map(|t| t.poses[t.poses.len() / 5])
        .collect();
    let mut out = Vec::with_capacity(250);
    let mut run = |gp: &ConditionGp, stride: usize| {
        let mut scratch = RolloutScratch::new(gp);
        let per_start: Vec<f64> = starts
            .iter()
            .map(|start| {
                ms(median(21, || {
                    rollout_into(
                        gp,
                        start,
                        0.0,
                        250,
                        StdStride(stride),
                        &mut scratch,
                        &mut out,
                    );
                    out.len()
                }))
            })
            .collect();
        let mut sorted = per_start.clone();
        sorted.sort_by(f64::total_cmp);
        sorted[sorted.len() / 2]
    };
    let bytes = |gp: &ConditionGp| gp.resident_bytes() as f64 / 1e6;
    println!(
        "{:<28} {:>14} {:>14} {:>14} {:>12}",
        "predictor", "std every 50", "std every 1", "mean only", "MB kept"
    );
    let exact = &gps[c];
    println!(
        "{:<28} {:>11.3} ms {:>11.3} ms {:>11.3} ms {:>12.2}",
        format!("exact n={}", exact.points_used),
        run(exact, 50),
        run(exact, 1),
        run(exact, 0),
        bytes(exact)
    );
    for method in [SparseMethod::Vfe, SparseMethod::Fitc] {
        for m in INDUCING {
            let opts = SparseOptions {
                method,
                inducing: m,
                ..SparseOptions::default()
            };
            let t0 = Instant::now();
            let gp = sparse_of(exact, condition, &exact_opts, &opts);
            let build = t0.elapsed();
            println!(
                "{:<28} {:>11.3} ms {:>11.3} ms {:>11.3} ms {:>12.2}   (built in {:.2} s on n={})",
                format!("{method:?} m={m}"),
                run(&gp, 50),
                run(&gp, 1),
                run(&gp, 0),
                bytes(&gp),
                build.as_secs_f64(),
                gp.sparse().map_or(0, |s| s.training_points())
            );
        }
    }
    // The default sparse predictor for every condition: what a fit adds to the exact fit.
    let t0 = Instant::now();
    let sparse: Vec<ConditionGp> = gps
        .iter()
        .zip(&set.conditions)
        .map(|(gp, c)| sparse_of(gp, c, &exact_opts, &SparseOptions::default()))
        .collect();
    println!(
        "default sparse predictors, 10 conditions: built in {:.1} s (exact fit {:.1} s); \
         kept per condition: exact {:.2} MB, sparse {:.2} MB (mean of 10)",
        t0.elapsed().as_secs_f64(),
        exact_fit.as_secs_f64(),
        gps.iter().map(bytes).sum::<f64>() / 10.0,
        sparse.iter().map(bytes).sum::<f64>() / 10.0
    );
}

/// Trajectories sorted by id; the first 60 % of each condition train, the rest test.
fn split_by_id(set: &TrainingSet) -> (TrainingSet, TrainingSet) {
    let mut train = Vec::new();
    let mut test = Vec::new();
    for c in &set.conditions {
        let mut trajs = c.trajectories.clone();
        trajs.sort_by(|a, b| a.id.cmp(&b.id));
        let cut = (trajs.len() * 6).div_ceil(10).clamp(2, trajs.len() - 1);
        let te = trajs.split_off(cut);
        train.push(Condition {
            label: c.label.clone(),
            trajectories: trajs,
        });
        test.push(Condition {
            label: c.label.clone(),
            trajectories: te,
        });
    }
    let named = |suffix: &str, conditions| TrainingSet {
        name: format!("{}-{suffix}", set.name),
        conditions,
    };
    (named("train", train), named("test", test))
}

fn opt(x: Option<f64>) -> String {
    x.map_or("-".into(), |v| format!("{v:.5}"))
}

fn print_row(name: &str, r: &Report) {
    println!(
        "{:<18} {:>10} {:>12} {:>12} {:>12} {:>9.3}",
        name,
        opt(r.velocity_rmse_dmag),
        opt(r.final_position_error_m),
        opt(r.rollout_final_position_error_m),
        opt(r.rollout_final_rotation_error_deg),
        r.accuracy
    );
}

fn accuracy_section(data: Option<&str>, calibrate: bool) {
    let (set, fit) = match data {
        None => (paper_scale(), FitOptions::default()),
        Some(path) => {
            let mut set = load_training_set(path).expect("training set");
            // The ipromps recordings' Kinect ran at ~30 Hz (RESULTS.md, kinematic-resampled).
            let ipromps = path.contains("ipromps");
            if ipromps {
                set.dedup_repeated();
            }
            let fit = FitOptions {
                dedup: ipromps,
                resample_hz: ipromps.then_some(30.0),
                ..FitOptions::default()
            };
            (set, fit)
        }
    };
    let (train, test) = split_by_id(&set);
    let count = |s: &TrainingSet| {
        s.conditions
            .iter()
            .map(|c| c.trajectories.len())
            .sum::<usize>()
    };
    println!(
        "{}: {} conditions, {} train / {} test trajectories (first 60 % by id), dedup {} resample {:?}",
        set.name,
        set.conditions.len(),
        count(&train),
        count(&test),
        fit.dedup,
        fit.resample_hz
    );
    let options = ModelOptions {
        fit: FitOptions {
            sparse: None,
            ..fit.clone()
        },
        // Thresholds do not depend on the predictor: with `--calibrate` they are chosen once,
        // on the exact fit, and every predictor is scored with them.
        calibrate,
        ..ModelOptions::default()
    };
    let t0 = Instant::now();
    let exact = Model::fit(&train, &train.name, options, &|_| {}).expect("fits");
    println!("exact fit {:.1} s", t0.elapsed().as_secs_f64());
    println!(
        "{:<18} {:>10} {:>12} {:>12} {:>12} {:>9}",
        "predictor", "vel. RMSE", "final pos m", "rollout m", "rollout deg", "accuracy"
    );
    let params = exact.options.decision;
    let r = evaluate(&exact, &test, params, false).expect("evaluates");
    print_row(
        &format!("exact n={}", exact.conditions[0].gp.points_used),
        &r,
    );
    let mut variants = Vec::new();
    for m in INDUCING {
        variants.push((SparseMethod::Vfe, m));
    }
    variants.push((SparseMethod::Fitc, 150));
    variants.push((SparseMethod::Fitc, 300));
    for (method, m) in variants {
        let opts = SparseOptions {
            method,
            inducing: m,
            ..SparseOptions::default()
        };
        let mut model = exact.clone();
        for (cm, c) in model.conditions.iter_mut().zip(&train.conditions) {
            cm.gp = sparse_of(&cm.gp, c, &options_fit(&exact), &opts);
        }
        let r = evaluate(&model, &test, params, false).expect("evaluates");
        print_row(&format!("{method:?} m={m}"), &r);
    }
    let mut dtw = exact.clone();
    dtw.options.similarity = Similarity::Dtw { temperature: 0.05 };
    let r = evaluate(&dtw, &test, params, false).expect("evaluates");
    println!(
        "DTW-1NN (same split, same thresholds): final accuracy {:.3}, {}",
        r.accuracy,
        r.accuracy_at
            .iter()
            .map(|(k, v)| format!("@{k} {v:.2}"))
            .collect::<Vec<_>>()
            .join(" ")
    );
}

fn options_fit(model: &Model) -> FitOptions {
    model.options.fit.clone()
}

fn vm_rss_kb() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

fn rss_section(model_path: &str) {
    let before = vm_rss_kb().unwrap_or(0);
    let bytes = std::fs::read(model_path).expect("model file");
    let model = Model::from_json(&bytes).expect("model");
    drop(bytes);
    let classifier = model.classifier();
    let after = vm_rss_kb().unwrap_or(0);
    let n = model.conditions.len().max(1);
    let kept: usize = model.conditions.iter().map(|c| c.gp.resident_bytes()).sum();
    println!(
        "{model_path}: {n} conditions, sparse {}, VmRSS {:.1} MB -> {:.1} MB: {:.2} MB per \
         condition (model and classifier); GP buffers {:.2} MB per condition",
        model.conditions.iter().all(|c| c.gp.sparse().is_some()),
        before as f64 / 1e3,
        after as f64 / 1e3,
        (after - before) as f64 / 1e3 / n as f64,
        kept as f64 / 1e6 / n as f64
    );
    std::hint::black_box(&classifier);
}

fn main() {
    // `cargo test --all-targets` runs bench binaries too, without `--bench`: nothing to do then.
    if !std::env::args().any(|a| a == "--bench") {
        return;
    }
    let args: Vec<String> = std::env::args().skip(1).collect();
    let value = |flag: &str| {
        args.iter()
            .position(|a| a == flag)
            .and_then(|i| args.get(i + 1))
            .map(String::as_str)
    };
    let sections: Vec<&str> = args
        .iter()
        .map(String::as_str)
        .filter(|a| ["rollout", "accuracy", "rss"].contains(a))
        .collect();
    println!("{} rayon threads", rayon::current_num_threads());
    for s in sections {
        match s {
            "rollout" => rollout_section(),
            "accuracy" => {
                accuracy_section(value("--data"), args.iter().any(|a| a == "--calibrate"))
            }
            "rss" => rss_section(value("--model").expect("rss needs --model FILE")),
            _ => unreachable!(),
        }
    }
}
