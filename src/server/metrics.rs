//! Counters behind `GET /metrics` (Prometheus text format 0.0.4).

use std::collections::BTreeMap;
use std::fmt::Write;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

use super::registry::Registry;

/// Process-wide counters. Request counts are keyed by method, route template and status.
#[derive(Debug, Default)]
pub struct Metrics {
    requests: Mutex<BTreeMap<(String, String, u16), u64>>,
    request_seconds: Mutex<BTreeMap<(String, String), f64>>,
    pub fits_started: AtomicU64,
    pub fits_ready: AtomicU64,
    pub fits_failed: AtomicU64,
    pub fits_rejected: AtomicU64,
    pub fits_running: AtomicU64,
    pub fits_queued: AtomicU64,
    pub sessions_active: AtomicU64,
    pub watchers_active: AtomicU64,
    pub sessions_total: AtomicU64,
    pub samples_total: AtomicU64,
}

impl Metrics {
    pub fn record_request(&self, method: &str, route: &str, status: u16, seconds: f64) {
        let mut requests = self.requests.lock().unwrap_or_else(|e| e.into_inner());
        *requests
            .entry((method.to_string(), route.to_string(), status))
            .or_default() += 1;
        drop(requests);
        let mut secs = self
            .request_seconds
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        *secs
            .entry((method.to_string(), route.to_string()))
            .or_default() += seconds;
    }

    /// The exposition text.
    pub fn render(&self, registry: &Registry) -> String {
        let mut out = String::new();
        let counter = |out: &mut String, name: &str, help: &str, kind: &str| {
            let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} {kind}");
        };
        counter(
            &mut out,
            "handover_http_requests_total",
            "HTTP requests by method, route and status.",
            "counter",
        );
        for ((method, route, status), n) in self
            .requests
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .iter()
        {
            let _ = writeln!(
                out,
                "handover_http_requests_total{{method=\"{method}\",route=\"{}\",status=\"{status}\"}} {n}",
                escape(route)
            );
        }
        counter(
            &mut out,
            "handover_http_request_seconds_total",
            "Time spent answering HTTP requests by method and route.",
            "counter",
        );
        for ((method, route), s) in self
            .request_seconds
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .iter()
        {
            let _ = writeln!(
                out,
                "handover_http_request_seconds_total{{method=\"{method}\",route=\"{}\"}} {s}",
                escape(route)
            );
        }
        counter(
            &mut out,
            "handover_fits_total",
            "Fits by outcome (started, ready, failed, rejected: queue full).",
            "counter",
        );
        for (outcome, v) in [
            ("started", &self.fits_started),
            ("ready", &self.fits_ready),
            ("failed", &self.fits_failed),
            ("rejected", &self.fits_rejected),
        ] {
            let _ = writeln!(
                out,
                "handover_fits_total{{outcome=\"{outcome}\"}} {}",
                v.load(Ordering::Relaxed)
            );
        }
        for (name, help, v) in [
            (
                "handover_fits_running",
                "Fits running now.",
                &self.fits_running,
            ),
            (
                "handover_fits_queued",
                "Fits waiting for a worker.",
                &self.fits_queued,
            ),
            (
                "handover_sessions_active",
                "Open streaming sessions.",
                &self.sessions_active,
            ),
            (
                "handover_watchers_active",
                "Open watchers of streaming sessions.",
                &self.watchers_active,
            ),
        ] {
            counter(&mut out, name, help, "gauge");
            let _ = writeln!(out, "{name} {}", v.load(Ordering::Relaxed));
        }
        for (name, help, v) in [
            (
                "handover_sessions_total",
                "Streaming sessions opened.",
                &self.sessions_total,
            ),
            (
                "handover_samples_total",
                "Pose samples classified (streams and predict requests).",
                &self.samples_total,
            ),
        ] {
            counter(&mut out, name, help, "counter");
            let _ = writeln!(out, "{name} {}", v.load(Ordering::Relaxed));
        }
        counter(
            &mut out,
            "handover_models",
            "Models in the registry by status.",
            "gauge",
        );
        for (status, n) in registry.status_counts() {
            let _ = writeln!(out, "handover_models{{status=\"{}\"}} {n}", status.name());
        }
        counter(
            &mut out,
            "handover_training_sets",
            "Training sets in the registry.",
            "gauge",
        );
        let _ = writeln!(
            out,
            "handover_training_sets {}",
            registry.training_sets().len()
        );
        counter(
            &mut out,
            "handover_skipped_files",
            "Files in the models directory not loaded at start-up.",
            "gauge",
        );
        let _ = writeln!(out, "handover_skipped_files {}", registry.skipped().len());
        counter(
            &mut out,
            "handover_model_memory_bytes",
            "Estimated resident bytes of each served model.",
            "gauge",
        );
        for entry in registry.models() {
            if entry.memory_bytes() > 0 {
                let _ = writeln!(
                    out,
                    "handover_model_memory_bytes{{model=\"{}\"}} {}",
                    escape(&entry.id()),
                    entry.memory_bytes()
                );
            }
        }
        counter(
            &mut out,
            "handover_models_memory_bytes",
            "Estimated resident bytes of all served models (the total budget counts these).",
            "gauge",
        );
        let _ = writeln!(
            out,
            "handover_models_memory_bytes {}",
            registry.memory_in_use()
        );
        counter(
            &mut out,
            "handover_models_memory_limit_bytes",
            "Total memory budget of served models (HANDOVER_MAX_MODELS_BYTES).",
            "gauge",
        );
        let _ = writeln!(
            out,
            "handover_models_memory_limit_bytes {}",
            registry.budget().total
        );
        out
    }
}

fn escape(label: &str) -> String {
    label.replace('\\', "\\\\").replace('"', "\\\"")
}
