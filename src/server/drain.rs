//! Reads what a handler left of a request body while the response goes out.
//!
//! Many answers are decided before the body is needed: a 401, a 404 for an unknown model, a
//! 415, a 413 at the size limit. If the server then closes a socket that still holds unread
//! request bytes, the kernel resets the connection, and a client still uploading can lose the
//! answer (`IncompleteMessage` in hyper, "connection reset" in curl). So every request body is
//! shared with this middleware: once the handler has answered, the response is returned at
//! once and a task discards the remainder (at most twice
//! [`Config::max_body_bytes`](super::Config::max_body_bytes): a larger announced body is
//! refused unread in [`super::guard`]; for at most [`DRAIN_TIMEOUT`]) while hyper writes it. A client that announced a body and then stalls
//! gets its answer without waiting for the drain.

use std::pin::Pin;
use std::sync::{Arc, Mutex, PoisonError};
use std::task::{Context, Poll};
use std::time::Duration;

use axum::body::{Body, Bytes, HttpBody};
use axum::extract::{Request, State};
use axum::middleware::Next;
use axum::response::Response;
use futures_util::StreamExt;
use http_body::{Frame, SizeHint};

use super::AppState;

/// How long the rest of an unread body may take before the connection is given up.
pub const DRAIN_TIMEOUT: Duration = Duration::from_secs(5);

/// A request body the handler and the middleware both hold.
struct SharedBody(Arc<Mutex<Body>>);

impl SharedBody {
    fn lock(&self) -> std::sync::MutexGuard<'_, Body> {
        self.0.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

impl HttpBody for SharedBody {
    type Data = Bytes;
    type Error = axum::Error;

    fn poll_frame(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, axum::Error>>> {
        Pin::new(&mut *self.lock()).poll_frame(cx)
    }

    fn is_end_stream(&self) -> bool {
        self.lock().is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.lock().size_hint()
    }
}

/// The middleware.
pub async fn unread_bodies(
    State(state): State<Arc<AppState>>,
    request: Request,
    next: Next,
) -> Response {
    let (parts, body) = request.into_parts();
    if body.is_end_stream() {
        return next.run(Request::from_parts(parts, body)).await;
    }
    let shared = Arc::new(Mutex::new(body));
    let request = Request::from_parts(parts, Body::new(SharedBody(shared.clone())));
    let response = next.run(request).await;
    let rest = std::mem::take(&mut *shared.lock().unwrap_or_else(PoisonError::into_inner));
    if !rest.is_end_stream() {
        // The connection keeps reading the body into `rest` while it writes the response.
        tokio::spawn(discard(rest, 2 * state.config.max_body_bytes));
    }
    response
}

/// Reads and drops at most `limit` bytes of `body`, for at most [`DRAIN_TIMEOUT`].
async fn discard(body: Body, limit: usize) {
    let mut stream = body.into_data_stream();
    let read = async {
        let mut seen = 0usize;
        while let Some(Ok(chunk)) = stream.next().await {
            seen += chunk.len();
            if seen > limit {
                break;
            }
        }
    };
    let _ = tokio::time::timeout(DRAIN_TIMEOUT, read).await;
}
