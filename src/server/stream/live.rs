//! Open streaming sessions, and watching one: `GET /v1/sessions` lists them;
//! `GET /v1/sessions/{id}/watch` (WebSocket) receives, from the moment it joins, a copy of every
//! frame the session sends its client, each accepted sample as
//! `{"type": "sample", "step", "t", "position", "orientation"}`, and
//! `{"type": "closed", "code", "reason"}` when the session ends.
//!
//! A watcher that joins mid-trajectory first gets the trajectory's events so far and its latest
//! prediction, so that it knows what was decided before it came.
//!
//! A session publishes to a bounded broadcast channel ([`WATCH_BUFFER`] frames) and never
//! waits for a watcher: with nobody watching it copies nothing but its (rare) events and
//! predictions; a watcher that falls behind gets `{"type": "lagged", "skipped": n}` and
//! continues from the newest frames. Watchers
//! send nothing (text they send is ignored) and hold a session permit each
//! (`HANDOVER_MAX_SESSIONS`).

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, PoisonError};

use axum::extract::Path;
use axum::extract::ws::{CloseFrame, Message, WebSocket};
use axum::http::StatusCode;
use axum::response::Response;
use futures_util::{SinkExt, StreamExt};
use serde::Serialize;
use tokio::sync::broadcast;

use super::protocol::close;
use crate::classify::DecisionParams;
use crate::server::AppState;
use crate::server::problem::Problem;
use crate::server::routes::{AppStateRef, json};

/// Frames a watcher may fall behind before it skips to the newest.
pub const WATCH_BUFFER: usize = 1024;

/// What the session sends to its watchers.
pub type Tap = broadcast::Sender<Arc<str>>;

/// One open session as the list shows it.
#[derive(Debug)]
pub struct LiveSession {
    pub id: String,
    pub model: String,
    pub opened_at: String,
    pub conditions: Vec<String>,
    pub decision: DecisionParams,
    /// Samples accepted so far (all trajectories).
    pub samples: AtomicUsize,
    tap: Tap,
    /// This trajectory's kept frames, for watchers who join later. Kept frames are published
    /// under this lock and watchers subscribe under it, so a joining watcher gets each kept
    /// frame exactly once: from the snapshot or from the channel.
    kept: Mutex<KeptFrames>,
}

/// Frames a late watcher needs: the trajectory's events and its latest prediction.
#[derive(Debug, Default)]
struct KeptFrames {
    events: Vec<Arc<str>>,
    prediction: Option<Arc<str>>,
}

/// Which kind of kept frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kept {
    /// `eliminated` / `nominated`: all are kept.
    Event,
    /// `prediction`: the latest is kept.
    Prediction,
    /// `revoked`: kept like an event; the kept prediction is void.
    Revocation,
}

impl LiveSession {
    /// Whether anybody is watching.
    pub fn watched(&self) -> bool {
        self.watchers() > 0
    }

    pub fn watchers(&self) -> usize {
        self.tap.receiver_count()
    }

    /// Copies a frame to the watchers (nothing is copied when there are none).
    pub fn publish(&self, text: &str) {
        if self.watched() {
            let _ = self.tap.send(Arc::from(text));
        }
    }

    /// Keeps a frame for late watchers and copies it to the present ones.
    pub fn publish_kept(&self, text: &str, kind: Kept) {
        let frame: Arc<str> = Arc::from(text);
        let mut kept = self.lock_kept();
        match kind {
            Kept::Event => kept.events.push(frame.clone()),
            Kept::Prediction => kept.prediction = Some(frame.clone()),
            Kept::Revocation => {
                kept.events.push(frame.clone());
                kept.prediction = None;
            }
        }
        if self.watched() {
            let _ = self.tap.send(frame);
        }
    }

    /// A new trajectory: nothing decided yet.
    pub fn new_trajectory(&self) {
        *self.lock_kept() = KeptFrames::default();
    }

    /// A receiver of every frame from now on, and the kept frames from before.
    fn subscribe(&self) -> (broadcast::Receiver<Arc<str>>, Vec<Arc<str>>) {
        let kept = self.lock_kept();
        let receiver = self.tap.subscribe();
        let mut before = kept.events.clone();
        before.extend(kept.prediction.clone());
        (receiver, before)
    }

    fn lock_kept(&self) -> std::sync::MutexGuard<'_, KeptFrames> {
        self.kept.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

/// The open sessions.
#[derive(Debug, Default)]
pub struct LiveSessions {
    next: AtomicU64,
    /// By sequence number (the id is `s{number}`), so that the list is oldest first.
    open: Mutex<BTreeMap<u64, Arc<LiveSession>>>,
}

/// Removes its session from the list when the session ends.
#[derive(Debug)]
pub struct Registration {
    sessions: Arc<LiveSessions>,
    number: u64,
    pub session: Arc<LiveSession>,
}

impl Drop for Registration {
    fn drop(&mut self) {
        self.sessions.lock().remove(&self.number);
    }
}

impl LiveSessions {
    fn lock(&self) -> std::sync::MutexGuard<'_, BTreeMap<u64, Arc<LiveSession>>> {
        self.open.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Lists a new session; it stays listed while the registration lives.
    pub fn register(
        self: &Arc<Self>,
        model: &str,
        conditions: Vec<String>,
        decision: DecisionParams,
    ) -> Registration {
        let number = self.next.fetch_add(1, Ordering::Relaxed) + 1;
        let session = Arc::new(LiveSession {
            id: format!("s{number}"),
            model: model.to_string(),
            opened_at: crate::server::registry::files::now(),
            conditions,
            decision,
            samples: AtomicUsize::new(0),
            tap: broadcast::channel(WATCH_BUFFER).0,
            kept: Mutex::default(),
        });
        self.lock().insert(number, session.clone());
        Registration {
            sessions: self.clone(),
            number,
            session,
        }
    }

    pub fn get(&self, id: &str) -> Option<Arc<LiveSession>> {
        let number: u64 = id.strip_prefix('s')?.parse().ok()?;
        self.lock().get(&number).cloned()
    }

    pub fn list(&self) -> Vec<Arc<LiveSession>> {
        self.lock().values().cloned().collect()
    }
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

/// `{"type": "watching", ...}`, the first frame a watcher gets.
#[derive(Debug, Serialize)]
struct Watching<'a> {
    #[serde(rename = "type")]
    kind: &'static str,
    session: &'a str,
    model: &'a str,
    conditions: &'a [String],
    decision: &'a DecisionParams,
    samples: usize,
}

/// `GET /v1/sessions/{id}/watch`: 404 for a session that is not open, 503 at the session limit.
pub async fn watch(
    state: AppStateRef,
    Path(id): Path<String>,
    upgrade: super::UpgradeRequest,
) -> Result<Response, Problem> {
    let live = state
        .live
        .get(&id)
        .ok_or_else(|| Problem::not_found("open session", &id))?;
    let upgrade = super::require_upgrade(upgrade)?;
    let permit = match super::session_permit(&state) {
        Ok(permit) => permit,
        Err(refused) => return Ok(refused),
    };
    let state: Arc<AppState> = state.0.clone();
    Ok(upgrade
        .max_message_size(super::protocol::MAX_MESSAGE_BYTES)
        .on_upgrade(move |socket| async move {
            let _permit = permit;
            serve_watcher(socket, live, state).await;
        }))
}

async fn serve_watcher(socket: WebSocket, live: Arc<LiveSession>, state: Arc<AppState>) {
    let metrics = state.metrics.clone();
    metrics.watchers_active.fetch_add(1, Ordering::Relaxed);
    watch_frames(socket, live, &state).await;
    metrics.watchers_active.fetch_sub(1, Ordering::Relaxed);
}

async fn watch_frames(socket: WebSocket, live: Arc<LiveSession>, state: &AppState) {
    // Subscribe before the first frame so that nothing sent in between is missed.
    let (mut frames, before) = live.subscribe();
    let (mut sink, mut incoming) = socket.split();
    // A watcher that takes no frame for the idle timeout is dropped, as a session's client is.
    let limit = state.config.session_idle_timeout;
    let mut send = async move |message: Message| {
        matches!(
            tokio::time::timeout(limit, sink.send(message)).await,
            Ok(Ok(()))
        )
    };
    let hello = Watching {
        kind: "watching",
        session: &live.id,
        model: &live.model,
        conditions: &live.conditions,
        decision: &live.decision,
        samples: live.samples.load(Ordering::Relaxed),
    };
    let Ok(text) = serde_json::to_string(&hello) else {
        return;
    };
    if !send(Message::Text(text.into())).await {
        return;
    }
    for frame in before {
        if !send(Message::Text(frame.as_ref().into())).await {
            return;
        }
    }
    drop(live);
    let mut shutdown = state.shutdown.subscribe();
    let (code, reason) = loop {
        tokio::select! {
            changed = shutdown.changed() => {
                if changed.is_err() || *shutdown.borrow_and_update() {
                    break (close::GOING_AWAY, "server shutting down");
                }
            }
            frame = frames.recv() => {
                let text: String = match frame {
                    Ok(text) => text.as_ref().to_owned(),
                    Err(broadcast::error::RecvError::Lagged(n)) => {
                        format!(r#"{{"type":"lagged","skipped":{n}}}"#)
                    }
                    Err(broadcast::error::RecvError::Closed) => break (close::NORMAL, "the session ended"),
                };
                if !send(Message::Text(text.into())).await {
                    return;
                }
            }
            message = incoming.next() => match message {
                None | Some(Err(_) | Ok(Message::Close(_))) => return,
                Some(Ok(_)) => {}
            },
        }
    };
    let _ = send(Message::Close(Some(CloseFrame {
        code,
        reason: reason.into(),
    })))
    .await;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sessions_are_listed_oldest_first_and_found_by_id() {
        let sessions = Arc::new(LiveSessions::default());
        let registrations: Vec<Registration> = (0..12)
            .map(|_| sessions.register("m", vec![], DecisionParams::default()))
            .collect();
        let ids: Vec<String> = sessions.list().iter().map(|s| s.id.clone()).collect();
        let expected: Vec<String> = (1..=12).map(|n| format!("s{n}")).collect();
        assert_eq!(ids, expected, "s10 comes after s9, not after s1");
        assert_eq!(
            sessions.get("s10").map(|s| s.id.clone()).as_deref(),
            Some("s10")
        );
        assert!(sessions.get("10").is_none() && sessions.get("s1x").is_none());
        drop(registrations);
        assert!(sessions.list().is_empty());
    }
}
