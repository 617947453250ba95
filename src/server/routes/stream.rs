//! `GET /v1/models/{id}/stream` (WebSocket): the upgrade and its session permit, and the
//! adapter from the socket to the transport-independent session loop
//! ([`crate::session::engine`]).

use std::sync::Arc;
use std::sync::atomic::Ordering;

use axum::extract::rejection::QueryRejection;
use axum::extract::ws::{CloseFrame, Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Path, Query};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use futures_util::{SinkExt, StreamExt};
use tokio::sync::OwnedSemaphorePermit;

use super::AppStateRef;
use super::models::find_ready;
use crate::server::AppState;
use crate::server::problem::Problem;
use crate::classify::DecisionOverrides;
use crate::session::engine::{self, Inbound, Outbound, SessionOptions};
use crate::session::protocol;

/// `GET /v1/models/{id}/stream`: 404 / 409 before the upgrade for an unknown or unready
/// model, 503 when the server holds its limit of sessions; query parameters override the
/// model's decision parameters.
pub async fn handler(
    state: AppStateRef,
    Path(id): Path<String>,
    query: Result<Query<DecisionOverrides>, QueryRejection>,
    upgrade: UpgradeRequest,
) -> Result<Response, Problem> {
    let Query(overrides) = query.map_err(Problem::from)?;
    let ready = find_ready(&state, &id)?;
    let params = ready
        .model
        .options
        .decision
        .with(&overrides)
        .map_err(|e| Problem::invalid_param("?", e))?;
    let upgrade = require_upgrade(upgrade)?;
    let permit = match session_permit(&state) {
        Ok(permit) => permit,
        Err(refused) => return Ok(refused),
    };
    let registration = state.live.register(&id, ready.model.labels(), params);
    let options = SessionOptions {
        live: Some(registration.session.clone()),
        model_id: id,
        params,
        idle_timeout: state.config.session_idle_timeout,
        refresh_steps: state.config.prediction_refresh_steps,
        max_messages_per_s: state.config.max_messages_per_s,
        rollouts: state.rollouts.clone(),
    };
    let state: Arc<AppState> = state.0.clone();
    Ok(upgrade
        .max_message_size(protocol::MAX_MESSAGE_BYTES)
        .max_frame_size(protocol::MAX_MESSAGE_BYTES)
        .max_write_buffer_size(4 * protocol::MAX_MESSAGE_BYTES)
        .on_upgrade(move |socket| async move {
            let _permit = permit;
            let _listed = registration;
            serve_socket(socket, ready, options, state).await;
        }))
}

pub(crate) type UpgradeRequest =
    Result<WebSocketUpgrade, axum::extract::ws::rejection::WebSocketUpgradeRejection>;

/// 426 for a request that is not a WebSocket upgrade.
pub(crate) fn require_upgrade(upgrade: UpgradeRequest) -> Result<WebSocketUpgrade, Problem> {
    upgrade.map_err(|e| {
        Problem::new(
            StatusCode::UPGRADE_REQUIRED,
            "websocket-required",
            format!("this route is a WebSocket: {}", e.body_text()),
        )
    })
}

/// One of the `HANDOVER_MAX_SESSIONS` permits (sessions and watchers), or the 503 to answer.
pub(crate) fn session_permit(state: &AppStateRef) -> Result<OwnedSemaphorePermit, Response> {
    state.sessions.clone().try_acquire_owned().map_err(|_| {
        let mut response = Problem::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "too-many-sessions",
            format!(
                "the server holds its limit of {} sessions and watchers (HANDOVER_MAX_SESSIONS)",
                state.config.max_sessions
            ),
        )
        .into_response();
        response
            .headers_mut()
            .insert(header::RETRY_AFTER, HeaderValue::from_static("1"));
        response
    })
}

async fn serve_socket(
    socket: WebSocket,
    model: Arc<crate::server::registry::ReadyModel>,
    options: SessionOptions,
    state: Arc<AppState>,
) {
    let metrics = &state.metrics;
    metrics.sessions_active.fetch_add(1, Ordering::Relaxed);
    metrics.sessions_total.fetch_add(1, Ordering::Relaxed);
    tracing::info!(model = %options.model_id, "session opened");
    let (sink, stream) = socket.split();
    let incoming = stream.filter_map(|m| async move {
        match m {
            Ok(Message::Text(t)) => Some(Inbound::Text(t.as_str().to_owned())),
            Ok(Message::Binary(_)) => Some(Inbound::Binary),
            Ok(Message::Close(_)) | Err(_) => Some(Inbound::Close),
            Ok(Message::Ping(_) | Message::Pong(_)) => None,
        }
    });
    let outgoing = sink.with(|o: Outbound| async move {
        Ok::<_, axum::Error>(match o {
            Outbound::Text(t) => Message::Text(t.into()),
            Outbound::Close { code, reason } => Message::Close(Some(CloseFrame {
                code,
                reason: reason.into(),
            })),
        })
    });
    let model_id = options.model_id.clone();
    engine::run(
        Box::pin(incoming),
        Box::pin(outgoing),
        model,
        options,
        metrics,
        state.shutdown.subscribe(),
    )
    .await;
    metrics.sessions_active.fetch_sub(1, Ordering::Relaxed);
    tracing::info!(model = %model_id, "session closed");
}
