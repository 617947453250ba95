//! The fit worker pool: a bounded queue and a fixed number of worker threads, off the async
//! runtime. A fit uses rayon inside (one GP per condition in parallel); `workers` bounds how
//! many fits run at once, `queue` how many wait. A full queue is refused, never blocked on.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::Ordering;
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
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

/// The queue was full; the job is handed back.
#[derive(Debug)]
pub struct QueueFull(pub FitJob);

/// Handle to the workers.
#[derive(Debug)]
pub struct FitPool {
    sender: SyncSender<FitJob>,
    queue: usize,
    metrics: Arc<Metrics>,
}

impl FitPool {
    /// Starts `workers` threads (at least 1) sharing a queue of `queue` waiting fits.
    pub fn start(
        workers: usize,
        queue: usize,
        registry: Arc<Registry>,
        metrics: Arc<Metrics>,
    ) -> Self {
        let (sender, receiver) = sync_channel::<FitJob>(queue);
        let receiver = Arc::new(Mutex::new(receiver));
        for w in 0..workers.max(1) {
            let receiver = receiver.clone();
            let registry = registry.clone();
            let metrics = metrics.clone();
            let spawned = thread::Builder::new()
                .name(format!("fit-{w}"))
                .spawn(move || worker(&receiver, &registry, &metrics));
            if let Err(e) = spawned {
                tracing::error!(error = %e, "cannot start a fit worker");
            }
        }
        Self {
            sender,
            queue,
            metrics,
        }
    }

    /// Longest queue of waiting fits.
    pub fn capacity(&self) -> usize {
        self.queue
    }

    /// Queues a fit, or hands it back when `queue` fits are already waiting.
    pub fn submit(&self, job: FitJob) -> Result<(), QueueFull> {
        self.metrics.fits_queued.fetch_add(1, Ordering::Relaxed);
        match self.sender.try_send(job) {
            Ok(()) => Ok(()),
            Err(TrySendError::Full(job) | TrySendError::Disconnected(job)) => {
                self.metrics.fits_queued.fetch_sub(1, Ordering::Relaxed);
                self.metrics.fits_rejected.fetch_add(1, Ordering::Relaxed);
                Err(QueueFull(job))
            }
        }
    }
}

fn worker(receiver: &Mutex<Receiver<FitJob>>, registry: &Registry, metrics: &Metrics) {
    loop {
        let job = {
            let receiver = receiver.lock().unwrap_or_else(|e| e.into_inner());
            match receiver.recv() {
                Ok(job) => job,
                Err(_) => return,
            }
        };
        metrics.fits_queued.fetch_sub(1, Ordering::Relaxed);
        if job.entry.is_deleted() {
            continue;
        }
        metrics.fits_running.fetch_add(1, Ordering::Relaxed);
        metrics.fits_started.fetch_add(1, Ordering::Relaxed);
        run(&job, registry, metrics);
        metrics.fits_running.fetch_sub(1, Ordering::Relaxed);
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
    let outcome = catch_unwind(AssertUnwindSafe(|| {
        Model::fit(
            &job.set.set,
            &record.name,
            record.options.clone(),
            &progress,
        )
    }));
    let seconds = start.elapsed().as_secs_f64();
    let error = match outcome {
        Ok(Ok(model)) => match registry.finish_fit(entry, model) {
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
