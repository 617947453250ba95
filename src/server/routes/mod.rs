//! The route table and what every handler shares: body parsing into problems, content types,
//! and the middleware stack (request ids, tracing, metrics, problem bodies for every error,
//! compression, optional CORS, timeout, body limit, panic catching).
//!
//! [`table`] is the one list of every route: method, path and handler; the router is built
//! from it and a test compares it with `openapi.yaml`.

pub mod models;
pub mod ops;
pub mod predict;
pub mod rosbridge;
pub mod stream;
pub mod training_sets;

use std::sync::Arc;
use std::time::Instant;

use axum::Router;
use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::{FromRequest, MatchedPath, Request, State};
use axum::handler::Handler;
use axum::http::{HeaderMap, HeaderValue, Method, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::MethodRouter;
use serde::de::DeserializeOwned;
use tokio::sync::OwnedSemaphorePermit;
use tower::ServiceBuilder;
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::compression::CompressionLayer;
use tower_http::cors::{AllowOrigin, CorsLayer};
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::timeout::TimeoutLayer;
use tower_http::trace::{DefaultOnResponse, TraceLayer};
use tracing::Level;

use super::AppState;
use super::guard::{announced_length, announced_too_large};
use super::problem::{Kind, Problem, problem_fallback};
use crate::cancel::Cancel;

/// Shared state as handlers take it.
pub type AppStateRef = State<Arc<AppState>>;

/// One route: method, path (axum syntax, as in openapi.yaml) and handler.
#[derive(Debug)]
pub struct Route {
    pub method: &'static str,
    pub path: &'static str,
    handler: MethodRouter<Arc<AppState>>,
}

fn get<H, T>(path: &'static str, handler: H) -> Route
where
    H: Handler<T, Arc<AppState>>,
    T: 'static,
{
    let handler = axum::routing::get(handler);
    Route {
        method: "GET",
        path,
        handler,
    }
}

fn post<H, T>(path: &'static str, handler: H) -> Route
where
    H: Handler<T, Arc<AppState>>,
    T: 'static,
{
    let handler = axum::routing::post(handler);
    Route {
        method: "POST",
        path,
        handler,
    }
}

fn delete<H, T>(path: &'static str, handler: H) -> Route
where
    H: Handler<T, Arc<AppState>>,
    T: 'static,
{
    let handler = axum::routing::delete(handler);
    Route {
        method: "DELETE",
        path,
        handler,
    }
}

/// Every route, each once; the router is built from it and a test compares it with
/// `openapi.yaml`.
pub fn table() -> Vec<Route> {
    vec![
        get("/healthz", ops::healthz),
        get("/readyz", ops::readyz),
        get("/metrics", ops::metrics),
        get("/openapi.yaml", ops::openapi),
        post("/v1/training-sets", training_sets::create),
        get("/v1/training-sets", training_sets::list),
        get("/v1/training-sets/{id}", training_sets::get),
        get(
            "/v1/training-sets/{id}/trajectories/{index}",
            training_sets::trajectory,
        ),
        delete("/v1/training-sets/{id}", training_sets::delete),
        post("/v1/models", models::create),
        get("/v1/models", models::list),
        post("/v1/models/import", models::import),
        get("/v1/models/{id}", models::get),
        delete("/v1/models/{id}", models::delete),
        get("/v1/models/{id}/export", models::export),
        post("/v1/models/{id}/evaluate", predict::evaluate),
        post("/v1/models/{id}/predict", predict::predict),
        get("/v1/models/{id}/stream", stream::handler),
        get("/v1/sessions", stream::list),
        get("/v1/sessions/{id}/watch", stream::watch),
        get("/rosbridge", rosbridge::handler),
        get("/view", crate::server::view::page),
        get("/view/view.js", crate::server::view::script),
    ]
}

/// The application with its middleware.
pub fn router(state: Arc<AppState>) -> Router {
    with_middleware(state, table())
}

/// The `--rosbridge-addr` listener's application: the rosbridge endpoint at `/`, where
/// rosbridge clients connect by default, with the same middleware (authentication included).
pub fn rosbridge_router(state: Arc<AppState>) -> Router {
    with_middleware(state, vec![get("/", rosbridge::handler)])
}

fn with_middleware(state: Arc<AppState>, table: Vec<Route>) -> Router {
    // One method router per path, merged from the table's rows of that path.
    let mut paths: std::collections::BTreeMap<&str, MethodRouter<Arc<AppState>>> =
        std::collections::BTreeMap::new();
    for route in table {
        let merged = match paths.remove(route.path) {
            None => route.handler,
            Some(existing) => existing.merge(route.handler),
        };
        paths.insert(route.path, merged);
    }
    let mut router = Router::new();
    for (path, methods) in paths {
        router = router.route(path, methods);
    }
    let config = &state.config;
    let cors = (!config.cors_origins.is_empty()).then(|| {
        let origins: Vec<HeaderValue> = config
            .cors_origins
            .iter()
            .filter_map(|o| HeaderValue::from_str(o).ok())
            .collect();
        let allow = if config.cors_origins.iter().any(|o| o == "*") {
            AllowOrigin::any()
        } else {
            AllowOrigin::list(origins)
        };
        CorsLayer::new()
            .allow_origin(allow)
            .allow_methods([Method::GET, Method::POST, Method::DELETE])
            .allow_headers([header::CONTENT_TYPE, header::AUTHORIZATION])
    });
    // Innermost first: every `layer` call wraps what is above it.
    router
        .fallback(ops::unrouted)
        .layer(axum::extract::DefaultBodyLimit::max(config.max_body_bytes))
        .layer(TimeoutLayer::with_status_code(
            StatusCode::REQUEST_TIMEOUT,
            config.request_timeout,
        ))
        .layer(CatchPanicLayer::custom(|panic: Box<dyn std::any::Any + Send>| {
            let message = panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_default();
            Problem::internal(format!("the handler panicked: {message}")).into_response()
        }))
        // Inside compression, which would encode the body it rewrites; outside panic catching.
        .layer(middleware::from_fn(crate::server::problem::log_server_errors))
        .layer(CompressionLayer::new())
        .layer(middleware::from_fn_with_state(
            state.clone(),
            crate::server::auth::require,
        ))
        // Outside authentication: preflights are answered without a token, and a browser can
        // read a 401.
        .layer(ServiceBuilder::new().option_layer(cors))
        .layer(middleware::map_response(problem_fallback))
        .layer(middleware::from_fn_with_state(
            state.clone(),
            crate::server::drain::unread_bodies,
        ))
        // Before anything reads the body or looks at a token.
        .layer(middleware::from_fn_with_state(
            state.clone(),
            crate::server::guard::check,
        ))
        .layer(middleware::from_fn_with_state(state.clone(), track))
        .layer(PropagateRequestIdLayer::x_request_id())
        .layer(
            TraceLayer::new_for_http()
                .make_span_with(|request: &Request| {
                    let id = request
                        .headers()
                        .get("x-request-id")
                        .and_then(|v| v.to_str().ok())
                        .unwrap_or("-");
                    tracing::info_span!("request", method = %request.method(), uri = %request.uri().path(), id)
                })
                .on_response(DefaultOnResponse::new().level(Level::INFO)),
        )
        .layer(SetRequestIdLayer::x_request_id(MakeRequestUuid))
        .with_state(state)
}

/// Counts every request by method, route template and status.
async fn track(State(state): AppStateRef, request: Request, next: Next) -> Response {
    // Only standard methods become label values, so that clients cannot grow the series.
    let method = match *request.method() {
        Method::GET
        | Method::POST
        | Method::DELETE
        | Method::PUT
        | Method::PATCH
        | Method::HEAD
        | Method::OPTIONS => request.method().as_str().to_owned(),
        _ => "other".to_owned(),
    };
    let route = request
        .extensions()
        .get::<MatchedPath>()
        .map_or_else(|| "unmatched".to_owned(), |p| p.as_str().to_owned());
    let start = Instant::now();
    let response = next.run(request).await;
    state.metrics.record_request(
        &method,
        &route,
        response.status().as_u16(),
        start.elapsed().as_secs_f64(),
    );
    response
}

/// Bodies larger than this (or of unannounced length) are read only with one of the
/// `compute_slots` body permits ([`AppState::large_bodies`]) and parsed on the blocking pool.
pub const LARGE_BODY_BYTES: usize = 256 * 1024;

/// A request body read into memory. A large one holds a body permit for as long as this value
/// lives: move it into the blocking work that reads it, so that the permit is given back only
/// when that work has returned and at most `compute_slots` large bodies are in memory at once.
#[derive(Debug)]
pub struct RequestBody {
    pub bytes: Bytes,
    _permit: Option<OwnedSemaphorePermit>,
}

impl RequestBody {
    pub fn is_large(&self) -> bool {
        self.bytes.len() > LARGE_BODY_BYTES
    }
}

/// Reads the body of `request` (at most [`Config::max_body_bytes`](super::Config), 413
/// beyond), first waiting for a body permit if it announces more than [`LARGE_BODY_BYTES`] or
/// no length at all.
pub async fn read_body(state: &AppState, request: Request) -> Result<RequestBody, Problem> {
    let announced = announced_length(request.headers());
    let limit = state.config.max_body_bytes;
    if let Some(length) = announced
        && length > limit as u64
    {
        // Answered before any of it is read: a client that announced it and stalls still
        // gets the 413 (the rest is drained while the answer goes out, `drain`).
        return Err(announced_too_large(length, limit));
    }
    let large = match announced {
        Some(n) => n > LARGE_BODY_BYTES as u64,
        None => !axum::body::HttpBody::is_end_stream(request.body()),
    };
    let permit = if large {
        let permit = state
            .large_bodies
            .clone()
            .acquire_owned()
            .await
            .map_err(|_| Problem::internal("the server is shutting down"))?;
        Some(permit)
    } else {
        None
    };
    let raw = Bytes::from_request(request, &()).await;
    Ok(RequestBody {
        bytes: body(raw, limit)?,
        _permit: permit,
    })
}

/// Parses a JSON body: a large one on the blocking pool, so that the async workers keep
/// answering (`/healthz` among them) while it is parsed.
pub async fn parse_json_body<T: DeserializeOwned + Send + 'static>(
    body: RequestBody,
) -> Result<T, Problem> {
    if !body.is_large() {
        return parse_json(&body.bytes);
    }
    tokio::task::spawn_blocking(move || parse_json(&body.bytes))
        .await
        .map_err(|e| Problem::internal(format!("parsing the body failed: {e}")))?
}

/// The request body, or a problem naming the limit it broke.
pub fn body(body: Result<Bytes, BytesRejection>, limit: usize) -> Result<Bytes, Problem> {
    body.map_err(|e| {
        if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
            Problem::new(
                StatusCode::PAYLOAD_TOO_LARGE,
                Kind::TooLarge,
                format!(
                    "request body exceeds the limit of {limit} bytes (HANDOVER_MAX_BODY_BYTES)"
                ),
            )
        } else {
            Problem::new(e.status(), Kind::Body, e.body_text())
        }
    })
}

/// The media type of the request without parameters, lower-case.
pub fn media_type(headers: &HeaderMap) -> Option<String> {
    let value = headers.get(header::CONTENT_TYPE)?.to_str().ok()?;
    Some(
        value
            .split(';')
            .next()
            .unwrap_or("")
            .trim()
            .to_ascii_lowercase(),
    )
}

/// Refuses any media type but `expected` with 415.
pub fn require_media_type(headers: &HeaderMap, expected: &[&str]) -> Result<String, Problem> {
    match media_type(headers) {
        Some(m) if expected.contains(&m.as_str()) => Ok(m),
        found => Err(Problem::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            Kind::UnsupportedMediaType,
            format!(
                "Content-Type must be {}, got {}",
                expected.join(" or "),
                found.map_or("none".to_string(), |m| format!("{m:?}"))
            ),
        )),
    }
}

/// Parses a JSON body; a failure names the JSON pointer it happened at.
pub fn parse_json<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, Problem> {
    let mut de = serde_json::Deserializer::from_slice(bytes);
    let value =
        serde_path_to_error::deserialize(&mut de).map_err(|e| Problem::malformed_json(&e))?;
    de.end().map_err(|e| {
        Problem::new(
            StatusCode::BAD_REQUEST,
            Kind::MalformedJson,
            format!("trailing characters after the JSON value: {e}"),
        )
    })?;
    Ok(value)
}

/// A JSON response with a status.
pub fn json<T: serde::Serialize>(status: StatusCode, value: &T) -> Response {
    match serde_json::to_vec(value) {
        Ok(bytes) => (
            status,
            [(
                header::CONTENT_TYPE,
                HeaderValue::from_static("application/json"),
            )],
            bytes,
        )
            .into_response(),
        Err(e) => Problem::internal(format!("cannot encode the response: {e}")).into_response(),
    }
}

/// Runs CPU-heavy work on the blocking pool, at most `compute_slots` at a time.
///
/// The slot is held by the blocking work itself, so it is given back only when the work has
/// returned, not when the request's future goes away. A request dropped by its timeout or by
/// its client disconnecting cancels the token `work` receives; `work` checks it at its
/// boundaries ([`crate::cancel`]) and returns early.
pub async fn compute<T: Send + 'static>(
    state: &AppState,
    work: impl FnOnce(&Cancel) -> T + Send + 'static,
) -> Result<T, Problem> {
    let permit = state
        .compute
        .clone()
        .acquire_owned()
        .await
        .map_err(|_| Problem::internal("the server is shutting down"))?;
    let cancel = Cancel::new();
    let _cancel_if_dropped = cancel.cancel_on_drop();
    tokio::task::spawn_blocking(move || {
        let _permit = permit;
        work(&cancel)
    })
    .await
    .map_err(|e| Problem::internal(format!("the computation failed: {e}")))
}

/// What a request answers when its work was cancelled: only its own timeout or its client
/// going away cancels it, so this answer is never read by anyone waiting for it.
pub fn cancelled() -> Problem {
    Problem::new(
        StatusCode::REQUEST_TIMEOUT,
        Kind::Timeout,
        "the request was cancelled before its work finished".to_string(),
    )
}

/// Runs blocking file work on the blocking pool.
pub async fn blocking<T: Send + 'static>(
    work: impl FnOnce() -> std::io::Result<T> + Send + 'static,
) -> Result<T, Problem> {
    tokio::task::spawn_blocking(work)
        .await
        .map_err(|e| Problem::internal(format!("the models directory task failed: {e}")))?
        .map_err(|e| Problem::internal(format!("models directory: {e}")))
}
