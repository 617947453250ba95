//! The fit worker pool: a bounded queue and a fixed number of worker threads, off the async
//! runtime. A fit uses rayon inside (one GP per condition in parallel); `workers` bounds how
//! many fits run at once, `queue` how many wait. A full queue is refused, never blocked on.
//!
//! A place is taken ([`FitPool::reserve`]) before the model's record is written, so that a
//! refused fit leaves nothing on disk.
//!
//! A fit runs with its model's cancellation token ([`ModelEntry::cancel`]): deleting the
//! model or shutting down stops it at its next boundary ([`crate::cancel`]), and a cancelled
//! fit writes nothing.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::sync::{Arc, Mutex};
use std::thread;
use std::time::Instant;

use super::metrics::Metrics;
use super::registry::{ModelEntry, Registry, Status, StoredSet};
use crate::model::Model;

/// One fit to run.
#[derive(Debug)]
pub struct FitJob {
    pub entry: Arc<ModelEntry>,
    pub set: Arc<StoredSet>,
}

/// Every worker is busy and `queue` fits are already waiting.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct QueueFull;

/// Handle to the workers.
#[derive(Debug)]
pub struct FitPool {
    sender: Sender<FitJob>,
    queue: usize,
    workers: usize,
    /// Fits reserved, waiting or running; at most `workers + queue`.
    outstanding: Arc<AtomicUsize>,
    registry: Arc<Registry>,
    metrics: Arc<Metrics>,
}

/// A place for one fit, held from before its record is written until it is submitted; a
/// place that is dropped unused is given back.
#[derive(Debug)]
pub struct FitPlace<'a> {
    pool: &'a FitPool,
    submitted: bool,
}

impl FitPlace<'_> {
    /// Queues the fit in the place taken for it.
    pub fn submit(mut self, job: FitJob) {
        self.submitted = true;
        let pool = self.pool;
        pool.metrics.fits_queued.fetch_add(1, Ordering::Relaxed);
        if let Err(unsent) = pool.sender.send(job) {
            // Only when no worker thread could be started.
            pool.metrics.fits_queued.fetch_sub(1, Ordering::Relaxed);
            pool.outstanding.fetch_sub(1, Ordering::AcqRel);
            tracing::error!("no fit worker is running; the fit is not run");
            let error = Some("internal error: no fit worker is running".to_string());
            if let Err(e) = pool
                .registry
                .set_status(&unsent.0.entry, Status::Failed, error)
            {
                tracing::error!(error = %e, "cannot record the failure");
            }
        }
    }
}

impl Drop for FitPlace<'_> {
    fn drop(&mut self) {
        if !self.submitted {
            self.pool.outstanding.fetch_sub(1, Ordering::AcqRel);
        }
    }
}

impl FitPool {
    /// Starts `workers` threads (at least 1) sharing a queue of `queue` waiting fits.
    pub fn start(
        workers: usize,
        queue: usize,
        registry: Arc<Registry>,
        metrics: Arc<Metrics>,
    ) -> Self {
        // Unbounded: `outstanding` bounds it.
        let (sender, receiver) = channel::<FitJob>();
        let receiver = Arc::new(Mutex::new(receiver));
        let outstanding = Arc::new(AtomicUsize::new(0));
        let workers = workers.max(1);
        for w in 0..workers {
            let receiver = receiver.clone();
            let registry = registry.clone();
            let metrics = metrics.clone();
            let outstanding = outstanding.clone();
            let spawned = thread::Builder::new()
                .name(format!("fit-{w}"))
                .spawn(move || worker(&receiver, &registry, &metrics, &outstanding));
            if let Err(e) = spawned {
                tracing::error!(error = %e, "cannot start a fit worker");
            }
        }
        Self {
            sender,
            queue,
            workers,
            outstanding,
            registry,
            metrics,
        }
    }

    /// Longest queue of waiting fits.
    pub fn capacity(&self) -> usize {
        self.queue
    }

    /// A place for one more fit, unless every worker is busy and `queue` fits already wait.
    pub fn reserve(&self) -> Result<FitPlace<'_>, QueueFull> {
        let limit = self.workers + self.queue;
        let taken = self
            .outstanding
            .fetch_update(Ordering::AcqRel, Ordering::Acquire, |n| {
                (n < limit).then_some(n + 1)
            });
        match taken {
            Ok(_) => Ok(FitPlace {
                pool: self,
                submitted: false,
            }),
            Err(_) => {
                self.metrics.fits_rejected.fetch_add(1, Ordering::Relaxed);
                Err(QueueFull)
            }
        }
    }
}

fn worker(
    receiver: &Mutex<Receiver<FitJob>>,
    registry: &Registry,
    metrics: &Metrics,
    outstanding: &AtomicUsize,
) {
    loop {
        let job = {
            let receiver = receiver.lock().unwrap_or_else(|e| e.into_inner());
            match receiver.recv() {
                Ok(job) => job,
                Err(_) => return,
            }
        };
        metrics.fits_queued.fetch_sub(1, Ordering::Relaxed);
        if !job.entry.is_deleted() {
            metrics.fits_running.fetch_add(1, Ordering::Relaxed);
            metrics.fits_started.fetch_add(1, Ordering::Relaxed);
            run(&job, registry, metrics);
            metrics.fits_running.fetch_sub(1, Ordering::Relaxed);
        }
        outstanding.fetch_sub(1, Ordering::AcqRel);
    }
}

fn run(job: &FitJob, registry: &Registry, metrics: &Metrics) {
    let entry = &job.entry;
    let record = entry.record();
    let id = record.id.clone();
    if let Err(e) = registry.set_status(entry, Status::Fitting, None) {
        tracing::error!(model = %id, error = %e, "cannot record the fit's start");
    }
    tracing::info!(model = %id, training_set = %job.set.id, "fit started");
    let start = Instant::now();
    let last_logged = Mutex::new(0.0_f64);
    let progress = |p: f64| {
        entry.set_progress(p);
        let mut last = last_logged.lock().unwrap_or_else(|e| e.into_inner());
        if p - *last >= 0.25 {
            *last = p;
            tracing::info!(model = %id, progress = format!("{:.0}%", 100.0 * p), "fitting");
        }
    };
    let cancel = entry.cancel();
    let outcome = catch_unwind(AssertUnwindSafe(|| {
        Model::fit_until(
            &job.set.set,
            &record.name,
            record.options.clone(),
            &progress,
            cancel,
        )
    }));
    let seconds = start.elapsed().as_secs_f64();
    let error = match outcome {
        Ok(Err(e)) if e.is_cancelled() => {
            tracing::info!(model = %id, seconds, "fit cancelled (deleted or shutting down)");
            return;
        }
        // The read back in `finish_fit` rebuilds the factors: it stops on the same token.
        Ok(Ok(model)) => match cancel.scope(|| registry.finish_fit(entry, model)) {
            Ok(true) => {
                metrics.fits_ready.fetch_add(1, Ordering::Relaxed);
                tracing::info!(model = %id, seconds, "fit ready");
                return;
            }
            Ok(false) => {
                tracing::info!(model = %id, "fit finished after delete or shutdown; discarded");
                return;
            }
            Err(e) => format!("cannot store the fitted model: {e}"),
        },
        Ok(Err(e)) => e.to_string(),
        Err(_) => "internal error: the fit panicked".to_string(),
    };
    metrics.fits_failed.fetch_add(1, Ordering::Relaxed);
    tracing::warn!(model = %id, seconds, %error, "fit failed");
    if let Err(e) = registry.set_status(entry, Status::Failed, Some(error)) {
        tracing::error!(model = %id, error = %e, "cannot record the failure");
    }
}
