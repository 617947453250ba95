//! The WebSocket routes: `GET /v1/models/{id}/stream` (a streaming session) and
//! `GET /v1/sessions/{id}/watch` (a watcher), each an upgrade with a session permit and an
//! adapter from the socket to a transport-independent loop ([`crate::session::engine::run`],
//! [`crate::session::live::run_watcher`]); and `GET /v1/sessions`, the open sessions.
//!
//! Every upgraded connection holds one of the `HANDOVER_MAX_SESSIONS` permits until its loop
//! has sent its close frame, so that shutdown can wait for all of them ([`crate::server`]).
//!
//! A message or frame over [`protocol::MAX_MESSAGE_BYTES`] ends the loop as a close would, and
//! the adapter then sends the close 1009 ([`TooBig::close`]): the loops never see the error.
//!
//! A new session is also refused (503 `overloaded`) while the server is over capacity: while
//! one in ten open sessions has replies later than `HANDOVER_MAX_REPLY_LAG_MS`
//! ([`crate::session::overload`]).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use axum::extract::rejection::QueryRejection;
use axum::extract::ws::{CloseFrame, Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Path, Query};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use futures_util::{Sink, SinkExt, Stream, StreamExt};
use serde::Serialize;
use tokio::sync::OwnedSemaphorePermit;

use super::models::find_ready;
use super::{AppStateRef, json};
use crate::classify::DecisionOverrides;
use crate::server::AppState;
use crate::server::problem::{Kind, Problem};
use crate::server::registry::files::now;
use crate::session::engine::{self, Inbound, Outbound, SessionOptions};
use crate::session::live::{self, LiveSession};
use crate::session::overload::{LagPolicy, OVER_CAPACITY_ONE_IN, OverCapacity};
use crate::session::protocol;

/// `GET /v1/models/{id}/stream`: 404 / 409 before the upgrade for an unknown or unready
/// model, 503 when the server holds its limit of sessions or is over capacity; query
/// parameters override the model's decision parameters.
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
    if let Some(refused) = over_capacity(&state) {
        return Ok(refused);
    }
    let permit = match session_permit(&state) {
        Ok(permit) => permit,
        Err(refused) => return Ok(refused),
    };
    let registration = state
        .live
        .register(&id, now(), ready.model.labels(), params);
    let options = SessionOptions {
        live: Some(registration.session.clone()),
        model_id: id,
        params,
        idle_timeout: state.config.session_idle_timeout,
        refresh_steps: state.config.prediction_refresh_steps,
        max_messages_per_s: state.config.max_messages_per_s,
        rollouts: state.rollouts.clone(),
        lag: LagPolicy::new(state.config.max_reply_lag),
        capacity: Some(state.capacity.clone()),
    };
    let state: Arc<AppState> = state.0.clone();
    Ok(upgrade
        .read_buffer_size(READ_BUFFER_BYTES)
        .max_message_size(READ_LIMIT_BYTES)
        .max_frame_size(READ_LIMIT_BYTES)
        .max_write_buffer_size(4 * protocol::MAX_MESSAGE_BYTES)
        .on_upgrade(move |socket| async move {
            let _permit = permit;
            let _listed = registration;
            serve_socket(socket, ready, options, state).await;
        }))
}

/// Bytes read from the socket at a time. The WebSocket codec zero-fills this much before
/// every read (tungstenite's default, 128 KiB, was half the server's per-sample instructions);
/// a sample is ~130 bytes, and a larger message still arrives whole over several reads.
pub(super) const READ_BUFFER_BYTES: usize = 8 * 1024;

/// The largest message or frame the codec reads whole: twice the protocol's limit. A message
/// over [`protocol::MAX_MESSAGE_BYTES`] but within this is read to its end and then answered
/// with 1009, so the close frame is not lost to a reset of a socket left holding unread bytes;
/// above this the codec stops reading at the frame header and the 1009 is sent all the same,
/// best effort.
pub(super) const READ_LIMIT_BYTES: usize = 2 * protocol::MAX_MESSAGE_BYTES;

pub(super) type UpgradeRequest =
    Result<WebSocketUpgrade, axum::extract::ws::rejection::WebSocketUpgradeRejection>;

/// 426 for a request that is not a WebSocket upgrade.
pub(super) fn require_upgrade(upgrade: UpgradeRequest) -> Result<WebSocketUpgrade, Problem> {
    upgrade.map_err(|e| {
        Problem::new(
            StatusCode::UPGRADE_REQUIRED,
            Kind::WebsocketRequired,
            format!("this route is a WebSocket: {}", e.body_text()),
        )
    })
}

/// One of the `HANDOVER_MAX_SESSIONS` permits (sessions and watchers), or the 503 to answer.
pub(super) fn session_permit(state: &AppStateRef) -> Result<OwnedSemaphorePermit, Response> {
    state.sessions.clone().try_acquire_owned().map_err(|_| {
        let detail = format!(
            "the server holds its limit of {} sessions and watchers (HANDOVER_MAX_SESSIONS)",
            state.config.max_sessions
        );
        let mut response = Problem::new(
            StatusCode::SERVICE_UNAVAILABLE,
            Kind::TooManySessions,
            detail.clone(),
        )
        .with_cause(detail)
        .into_response();
        response
            .headers_mut()
            .insert(header::RETRY_AFTER, HeaderValue::from_static("1"));
        response
    })
}

/// The 503 to answer while the server is over capacity.
fn over_capacity(state: &AppStateRef) -> Option<Response> {
    let OverCapacity { open, lagging } = state.capacity.over()?;
    let detail = format!(
        "the server is over capacity: {lagging} of its {open} open sessions have replies more \
         than {} ms late (HANDOVER_MAX_REPLY_LAG_MS; refused while one in {OVER_CAPACITY_ONE_IN} lags)",
        state.config.max_reply_lag.as_millis()
    );
    let mut response =
        Problem::new(StatusCode::SERVICE_UNAVAILABLE, Kind::Overloaded, detail).into_response();
    response
        .headers_mut()
        .insert(header::RETRY_AFTER, HeaderValue::from_static("1"));
    Some(response)
}

/// Set when the client sent a message over the size limit; the stream then ended.
#[derive(Debug, Clone, Default)]
pub(super) struct TooBig(Arc<AtomicBool>);

impl TooBig {
    /// After the loop has returned: the close 1009, if a message was over the limit.
    pub(super) async fn close<O: Sink<Outbound> + Unpin>(&self, outgoing: &mut O) {
        if self.0.load(Ordering::Relaxed) {
            let reason = format!(
                "a message or frame is larger than {} bytes",
                protocol::MAX_MESSAGE_BYTES
            );
            let close = Outbound::Close {
                code: protocol::close::TOO_BIG,
                reason,
            };
            let _ = tokio::time::timeout(CLOSE_SEND_TIMEOUT, outgoing.send(close)).await;
        }
    }
}

/// After a loop has sent its close frame (and [`TooBig::close`] its 1009): reads and drops
/// what the client still sends until its close reply, an error or [`CLOSE_REPLY_WAIT`]. A
/// socket closed with unread bytes in it is reset, and a reset loses the close frame on the
/// client's side (it sees 1006 instead of 4429, 1009 or 1001); RFC 6455 7.1.1 has the server
/// close TCP after the client's close, too.
pub(super) async fn await_close_reply<I: Stream<Item = Inbound> + Unpin>(incoming: &mut I) {
    let _ = tokio::time::timeout(CLOSE_REPLY_WAIT, async {
        while let Some(item) = incoming.next().await {
            if matches!(item, Inbound::Close) {
                break;
            }
        }
    })
    .await;
}

/// Longest a client's close reply is waited for.
const CLOSE_REPLY_WAIT: std::time::Duration = std::time::Duration::from_secs(1);

/// Longest the 1009 close may take to go out to a client that does not read.
const CLOSE_SEND_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(2);

/// Whether a read error is a message or frame over the configured size.
fn too_big(error: axum::Error) -> bool {
    use tokio_tungstenite::tungstenite::Error;
    matches!(
        error.into_inner().downcast_ref::<Error>(),
        Some(Error::Capacity(_))
    )
}

/// A socket as the loops take it: a stream of [`Inbound`] and a sink of [`Outbound`] frames,
/// and the flag of a message over the size limit (the stream ends with [`Inbound::Close`]
/// there; send [`TooBig::close`] when the loop has returned).
pub(super) fn split(
    socket: WebSocket,
) -> (
    impl Stream<Item = Inbound> + Unpin,
    impl Sink<Outbound> + Unpin,
    TooBig,
) {
    let (sink, stream) = socket.split();
    let flag = TooBig::default();
    let seen = flag.clone();
    let incoming = stream.filter_map(move |m| {
        let seen = seen.clone();
        async move {
            match m {
                Ok(Message::Text(t)) if t.len() > protocol::MAX_MESSAGE_BYTES => {
                    seen.0.store(true, Ordering::Relaxed);
                    Some(Inbound::Close)
                }
                Ok(Message::Binary(b)) if b.len() > protocol::MAX_MESSAGE_BYTES => {
                    seen.0.store(true, Ordering::Relaxed);
                    Some(Inbound::Close)
                }
                Ok(Message::Text(t)) => Some(Inbound::Text(t.as_str().to_owned())),
                Ok(Message::Binary(_)) => Some(Inbound::Binary),
                Ok(Message::Close(_)) => Some(Inbound::Close),
                Err(e) => {
                    if too_big(e) {
                        seen.0.store(true, Ordering::Relaxed);
                    }
                    Some(Inbound::Close)
                }
                Ok(Message::Ping(_) | Message::Pong(_)) => None,
            }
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
    (Box::pin(incoming), Box::pin(outgoing), flag)
}

async fn serve_socket(
    socket: WebSocket,
    model: Arc<crate::model::ReadyModel>,
    options: SessionOptions,
    state: Arc<AppState>,
) {
    let metrics = &state.metrics;
    metrics.sessions_active.fetch_add(1, Ordering::Relaxed);
    metrics.sessions_total.fetch_add(1, Ordering::Relaxed);
    tracing::info!(model = %options.model_id, "session opened");
    let (mut incoming, mut outgoing, too_big) = split(socket);
    let model_id = options.model_id.clone();
    engine::run(
        &mut incoming,
        &mut outgoing,
        model,
        options,
        &metrics.samples_total,
        state.shutdown.subscribe(),
    )
    .await;
    too_big.close(&mut outgoing).await;
    await_close_reply(&mut incoming).await;
    metrics.sessions_active.fetch_sub(1, Ordering::Relaxed);
    tracing::info!(model = %model_id, "session closed");
}

/// A session in `GET /v1/sessions`.
#[derive(Debug, Serialize)]
struct SessionResource<'a> {
    id: &'a str,
    model: &'a str,
    opened_at: &'a str,
    samples: usize,
    watchers: usize,
    links: Links,
}

#[derive(Debug, Serialize)]
struct Links {
    watch: String,
    model: String,
}

impl<'a> From<&'a LiveSession> for SessionResource<'a> {
    fn from(s: &'a LiveSession) -> Self {
        Self {
            id: &s.id,
            model: &s.model,
            opened_at: &s.opened_at,
            samples: s.samples.load(Ordering::Relaxed),
            watchers: s.watchers(),
            links: Links {
                watch: format!("/v1/sessions/{}/watch", s.id),
                model: format!("/v1/models/{}", s.model),
            },
        }
    }
}

/// `GET /v1/sessions`.
pub async fn list(state: AppStateRef) -> Response {
    let open = state.live.list();
    let items: Vec<SessionResource<'_>> = open.iter().map(|s| s.as_ref().into()).collect();
    json(StatusCode::OK, &serde_json::json!({ "items": items }))
}

/// `GET /v1/sessions/{id}/watch`: 404 for a session that is not open, 503 at the session limit.
pub async fn watch(
    state: AppStateRef,
    Path(id): Path<String>,
    upgrade: UpgradeRequest,
) -> Result<Response, Problem> {
    let live = state
        .live
        .get(&id)
        .ok_or_else(|| Problem::not_found("open session", &id))?;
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
        .on_upgrade(move |socket| async move {
            let _permit = permit;
            serve_watcher(socket, live, state).await;
        }))
}

async fn serve_watcher(socket: WebSocket, live: Arc<LiveSession>, state: Arc<AppState>) {
    let metrics = &state.metrics;
    metrics.watchers_active.fetch_add(1, Ordering::Relaxed);
    let (mut incoming, mut outgoing, too_big) = split(socket);
    // A watcher that takes no frame for the idle timeout is dropped, as a session's client is.
    live::run_watcher(
        &mut incoming,
        &mut outgoing,
        live,
        state.config.session_idle_timeout,
        state.shutdown.subscribe(),
    )
    .await;
    too_big.close(&mut outgoing).await;
    await_close_reply(&mut incoming).await;
    metrics.watchers_active.fetch_sub(1, Ordering::Relaxed);
}
