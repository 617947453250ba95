//! The accept loop: every plain-HTTP connection is bounded in number and in time, so that
//! slow or silent clients cannot hold the server's file descriptors.
//!
//! - At most [`Config::max_connections`] connections are served at once; one more is accepted
//!   and closed at once (the kernel's queue does not fill up behind it).
//! - A request head must arrive within [`Config::header_read_timeout`] of the server starting
//!   to wait for it (hyper's `header_read_timeout`: a dripped or missing head is cut off).
//! - A connection without a request in progress for [`Config::keep_alive_timeout`] (before its
//!   first request or between two) is shut down gracefully.
//!
//! An upgraded connection (a WebSocket) leaves this loop's accounting when hyper hands it over;
//! streaming sessions are bounded by [`Config::max_sessions`] and their own idle timeout.
//! [`raise_open_file_limit`] lifts the soft limit on open files to the hard one at start-up.

use std::future::Future;
use std::io;
use std::pin::pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use axum::Router;
use axum::body::Body;
use hyper::body::Incoming;
use hyper_util::rt::{TokioExecutor, TokioIo, TokioTimer};
use hyper_util::server::conn::auto::Builder;
use hyper_util::service::TowerToHyperService;
use tokio::net::TcpListener;
use tokio::sync::{Semaphore, watch};
use tower::ServiceExt;

use super::Config;

/// Raises the soft limit on open files to the hard limit; returns the limit now in force.
pub fn raise_open_file_limit() -> io::Result<u64> {
    rlimit::increase_nofile_limit(u64::MAX)
}

/// What one connection's watchdog needs: requests in progress and when the last one ended.
#[derive(Debug)]
struct Activity {
    in_flight: AtomicUsize,
    /// Milliseconds after `start` at which the connection last had a request end (or opened).
    quiet_since_ms: AtomicU64,
    start: Instant,
}

impl Activity {
    fn new() -> Self {
        Self {
            in_flight: AtomicUsize::new(0),
            quiet_since_ms: AtomicU64::new(0),
            start: Instant::now(),
        }
    }

    fn now_ms(&self) -> u64 {
        u64::try_from(self.start.elapsed().as_millis()).unwrap_or(u64::MAX)
    }

    /// Whether no request has been in progress for `limit`.
    fn idle_for(&self, limit: Duration) -> bool {
        self.in_flight.load(Ordering::Acquire) == 0
            && self
                .now_ms()
                .saturating_sub(self.quiet_since_ms.load(Ordering::Acquire))
                >= u64::try_from(limit.as_millis()).unwrap_or(u64::MAX)
    }
}

/// Counts a request in progress until dropped (when its response has been produced).
struct InFlight(Arc<Activity>);

impl InFlight {
    fn new(activity: &Arc<Activity>) -> Self {
        activity.in_flight.fetch_add(1, Ordering::AcqRel);
        Self(activity.clone())
    }
}

impl Drop for InFlight {
    fn drop(&mut self) {
        self.0
            .quiet_since_ms
            .store(self.0.now_ms(), Ordering::Release);
        self.0.in_flight.fetch_sub(1, Ordering::AcqRel);
    }
}

/// Serves `app` on `listener` until `shutdown` completes, then lets open connections finish
/// their requests (graceful shutdown) and returns when all have closed.
pub async fn serve(
    listener: TcpListener,
    app: Router,
    config: &Config,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> io::Result<()> {
    let permits = Arc::new(Semaphore::new(config.max_connections));
    let (stop_tx, stop_rx) = watch::channel(false);
    let mut builder = Builder::new(TokioExecutor::new());
    builder
        .http1()
        .timer(TokioTimer::new())
        .header_read_timeout(config.header_read_timeout);
    builder.http2().enable_connect_protocol();
    let builder = Arc::new(builder);
    let keep_alive = config.keep_alive_timeout;
    let mut shutdown = pin!(shutdown);
    loop {
        let (tcp, remote) = tokio::select! {
            () = &mut shutdown => break,
            accepted = listener.accept() => match accepted {
                Ok(accepted) => accepted,
                Err(e) => {
                    // Out of file descriptors or a connection reset before accept: wait a
                    // little rather than spin.
                    tracing::warn!(error = %e, "accept failed");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
        };
        let Ok(permit) = permits.clone().try_acquire_owned() else {
            tracing::debug!(%remote, "connection limit reached; closing the new connection");
            drop(tcp);
            continue;
        };
        // Small frames at 240 Hz: Nagle's algorithm would hold replies back.
        if let Err(e) = tcp.set_nodelay(true) {
            tracing::debug!(error = %e, "cannot set TCP_NODELAY");
        }
        let activity = Arc::new(Activity::new());
        let counted = activity.clone();
        let app = app.clone();
        let service = tower::service_fn(move |request: hyper::Request<Incoming>| {
            let in_flight = InFlight::new(&counted);
            let app = app.clone();
            async move {
                let response = app.oneshot(request.map(Body::new)).await;
                drop(in_flight);
                response
            }
        });
        let service = TowerToHyperService::new(service);
        let builder = builder.clone();
        let mut stop = stop_rx.clone();
        tokio::spawn(async move {
            let _permit = permit;
            let mut conn = pin!(builder.serve_connection_with_upgrades(TokioIo::new(tcp), service));
            let mut tick = tokio::time::interval((keep_alive / 4).max(Duration::from_millis(10)));
            let mut closing = false;
            loop {
                tokio::select! {
                    result = conn.as_mut() => {
                        if let Err(e) = result {
                            tracing::trace!(error = %e, "connection ended with an error");
                        }
                        break;
                    }
                    _ = stop.wait_for(|s| *s), if !closing => {
                        conn.as_mut().graceful_shutdown();
                        closing = true;
                    }
                    _ = tick.tick(), if !closing => {
                        if activity.idle_for(keep_alive) {
                            tracing::trace!(%remote, "idle connection closed");
                            conn.as_mut().graceful_shutdown();
                            closing = true;
                        }
                    }
                }
            }
        });
    }
    drop(listener);
    stop_tx.send_replace(true);
    // Every connection task holds a permit until it ends.
    let all = u32::try_from(config.max_connections).unwrap_or(u32::MAX);
    let _ = permits.acquire_many(all).await;
    Ok(())
}
