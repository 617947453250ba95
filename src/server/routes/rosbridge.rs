//! `GET /rosbridge` (and `/` on the `--rosbridge-addr` listener): a WebSocket speaking the
//! rosbridge v2 protocol ([`crate::rosbridge`]). The connection holds one of the
//! `HANDOVER_MAX_SESSIONS` permits, whatever number of models it publishes to, and obeys the
//! session idle timeout, rate limit and shutdown.

use std::sync::Arc;
use std::sync::atomic::Ordering;

use axum::extract::ws::WebSocket;
use axum::response::Response;

use super::AppStateRef;
use super::models::find_ready;
use super::stream::{
    READ_BUFFER_BYTES, READ_LIMIT_BYTES, UpgradeRequest, await_close_reply, require_upgrade,
    session_permit, split,
};
use crate::rosbridge::{self, Bridge};
use crate::server::AppState;
use crate::server::problem::Problem;
use crate::session::protocol::MAX_MESSAGE_BYTES;

/// `GET /rosbridge`: 426 without an upgrade, 503 at the session limit.
pub async fn handler(state: AppStateRef, upgrade: UpgradeRequest) -> Result<Response, Problem> {
    let upgrade = require_upgrade(upgrade)?;
    let permit = match session_permit(&state) {
        Ok(permit) => permit,
        Err(refused) => return Ok(refused),
    };
    let state: Arc<AppState> = state.0.clone();
    Ok(upgrade
        .read_buffer_size(READ_BUFFER_BYTES)
        .max_message_size(READ_LIMIT_BYTES)
        .max_frame_size(READ_LIMIT_BYTES)
        .max_write_buffer_size(4 * MAX_MESSAGE_BYTES)
        .on_upgrade(move |socket| async move {
            let _permit = permit;
            serve_socket(socket, state).await;
        }))
}

async fn serve_socket(socket: WebSocket, state: Arc<AppState>) {
    let metrics = &state.metrics;
    metrics.sessions_active.fetch_add(1, Ordering::Relaxed);
    metrics.sessions_total.fetch_add(1, Ordering::Relaxed);
    tracing::info!("rosbridge connection opened");
    let lookup = state.clone();
    let bridge = Bridge {
        find_model: Box::new(move |id| {
            find_ready(&axum::extract::State(lookup.clone()), id).map_err(|p| p.detail)
        }),
        idle_timeout: state.config.session_idle_timeout,
        refresh_steps: state.config.prediction_refresh_steps,
        max_messages_per_s: state.config.max_messages_per_s,
        rollouts: state.rollouts.clone(),
        samples_total: &metrics.samples_total,
    };
    let (mut incoming, mut outgoing, too_big) = split(socket);
    rosbridge::run(
        &mut incoming,
        &mut outgoing,
        &bridge,
        state.shutdown.subscribe(),
    )
    .await;
    too_big.close(&mut outgoing).await;
    await_close_reply(&mut incoming).await;
    metrics.sessions_active.fetch_sub(1, Ordering::Relaxed);
    tracing::info!("rosbridge connection closed");
}
