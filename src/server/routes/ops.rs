//! Operations: liveness, readiness, Prometheus metrics, the OpenAPI document.

use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde_json::json;

use super::{AppStateRef, json};
use crate::server::problem::{Kind, Problem};

/// The contract, as served at `/openapi.yaml`.
pub const OPENAPI_YAML: &str = include_str!("../../../openapi.yaml");

/// `GET /healthz`: the process answers.
pub async fn healthz() -> Response {
    json(StatusCode::OK, &json!({ "status": "ok" }))
}

/// `GET /readyz`: the registry is loaded; lists files that were not.
pub async fn readyz(state: AppStateRef) -> Response {
    let registry = &state.registry;
    let counts: serde_json::Map<String, serde_json::Value> = registry
        .status_counts()
        .iter()
        .map(|(s, n)| (s.name().to_string(), json!(n)))
        .collect();
    json(
        StatusCode::OK,
        &json!({
            "status": "ready",
            "models": counts,
            "training_sets": registry.training_sets().len(),
            "skipped_files": registry.skipped(),
        }),
    )
}

/// `GET /metrics`: Prometheus text.
pub async fn metrics(state: AppStateRef) -> Response {
    (
        StatusCode::OK,
        [(
            header::CONTENT_TYPE,
            HeaderValue::from_static("text/plain; version=0.0.4; charset=utf-8"),
        )],
        state.metrics.render(&state.registry),
    )
        .into_response()
}

/// `GET /openapi.yaml`.
pub async fn openapi() -> Response {
    (
        StatusCode::OK,
        [(
            header::CONTENT_TYPE,
            HeaderValue::from_static("application/yaml"),
        )],
        OPENAPI_YAML,
    )
        .into_response()
}

/// Any path not in the route table.
pub async fn unrouted() -> Response {
    Problem::new(
        StatusCode::NOT_FOUND,
        Kind::NoRoute,
        "no such route (see /openapi.yaml)",
    )
    .into_response()
}
