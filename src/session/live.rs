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

use std::time::Duration;

use futures_util::{Sink, SinkExt, Stream, StreamExt};
use serde::Serialize;
use tokio::sync::{broadcast, watch};

use super::engine::{Inbound, Outbound};
use super::protocol::close;
use crate::classify::DecisionParams;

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
    pub fn subscribe(&self) -> (broadcast::Receiver<Arc<str>>, Vec<Arc<str>>) {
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

    /// Lists a new session, opened at `opened_at` (RFC 3339); it stays listed while the
    /// registration lives.
    pub fn register(
        self: &Arc<Self>,
        model: &str,
        opened_at: String,
        conditions: Vec<String>,
        decision: DecisionParams,
    ) -> Registration {
        let number = self.next.fetch_add(1, Ordering::Relaxed) + 1;
        let session = Arc::new(LiveSession {
            id: format!("s{number}"),
            model: model.to_string(),
            opened_at,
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

/// Runs one watcher of `live` until the session ends (1000), the server shuts down (1001,
/// `shutdown` turning true) or the watcher hangs up. A send that waits longer than
/// `send_timeout` drops the watcher, as a session's client is dropped.
pub async fn run_watcher<I, O>(
    mut incoming: I,
    mut outgoing: O,
    live: Arc<LiveSession>,
    send_timeout: Duration,
    mut shutdown: watch::Receiver<bool>,
) where
    I: Stream<Item = Inbound> + Unpin,
    O: Sink<Outbound> + Unpin,
{
    // Subscribe before the first frame so that nothing sent in between is missed.
    let (mut frames, before) = live.subscribe();
    let mut send = async move |frame: Outbound| {
        matches!(
            tokio::time::timeout(send_timeout, outgoing.send(frame)).await,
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
    let text = match serde_json::to_string(&hello) {
        Ok(text) => text,
        Err(e) => {
            tracing::error!(session = %live.id, error = %e, "cannot encode the watching frame");
            let _ = send(Outbound::Close {
                code: close::INTERNAL,
                reason: "internal error".into(),
            })
            .await;
            return;
        }
    };
    if !send(Outbound::Text(text)).await {
        return;
    }
    for frame in before {
        if !send(Outbound::Text(frame.as_ref().to_owned())).await {
            return;
        }
    }
    drop(live);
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
                    // A session that ended because the server is shutting down: the
                    // watcher is told that, whichever of the two it saw first.
                    Err(broadcast::error::RecvError::Closed) if *shutdown.borrow() => {
                        break (close::GOING_AWAY, "server shutting down");
                    }
                    Err(broadcast::error::RecvError::Closed) => break (close::NORMAL, "the session ended"),
                };
                if !send(Outbound::Text(text)).await {
                    return;
                }
            }
            message = incoming.next() => match message {
                None | Some(Inbound::Close) => return,
                Some(Inbound::Text(_) | Inbound::Binary) => {}
            },
        }
    };
    let _ = send(Outbound::Close {
        code,
        reason: reason.into(),
    })
    .await;
}

#[cfg(test)]
mod tests {
    use std::convert::Infallible;

    use futures_util::stream;

    use super::*;

    /// Runs a watcher of `live` that never sends anything; returns what it was sent.
    fn watcher(
        live: Arc<LiveSession>,
        shutdown: watch::Receiver<bool>,
    ) -> (tokio::task::JoinHandle<()>, Arc<Mutex<Vec<Outbound>>>) {
        let sent = Arc::new(Mutex::new(Vec::new()));
        let sink = futures_util::sink::unfold(sent.clone(), |sent, o: Outbound| async move {
            sent.lock().expect("lock").push(o);
            Ok::<_, Infallible>(sent)
        });
        let incoming = stream::pending::<Inbound>();
        let run = run_watcher(
            incoming,
            Box::pin(sink),
            live,
            Duration::from_secs(5),
            shutdown,
        );
        (tokio::spawn(run), sent)
    }

    fn texts(sent: &Mutex<Vec<Outbound>>) -> Vec<String> {
        let sent = sent.lock().expect("lock");
        sent.iter()
            .filter_map(|o| match o {
                Outbound::Text(t) => Some(t.clone()),
                Outbound::Close { .. } => None,
            })
            .collect()
    }

    async fn settle() {
        for _ in 0..20 {
            tokio::task::yield_now().await;
        }
    }

    /// A late watcher gets the hello, the kept events and latest prediction, then every frame
    /// published after it joined; the session's end closes it with 1000.
    #[tokio::test]
    async fn a_watcher_gets_what_was_kept_then_every_frame_and_1000_at_the_end() {
        let sessions = Arc::new(LiveSessions::default());
        let registration = sessions.register(
            "m",
            "2026-01-01T00:00:00Z".into(),
            vec!["a".into()],
            DecisionParams::default(),
        );
        let live = registration.session.clone();
        live.publish("unwatched: dropped");
        live.publish_kept(r#"{"type":"nominated"}"#, Kept::Event);
        live.publish_kept(r#"{"type":"prediction","n":1}"#, Kept::Prediction);
        live.publish_kept(r#"{"type":"prediction","n":2}"#, Kept::Prediction);
        let (_tx, rx) = watch::channel(false);
        let (run, sent) = watcher(live.clone(), rx);
        settle().await;
        assert_eq!(live.watchers(), 1);
        live.publish(r#"{"type":"probabilities"}"#);
        settle().await;
        drop(live);
        drop(registration);
        run.await.expect("watcher");
        let texts = texts(&sent);
        let hello: serde_json::Value = serde_json::from_str(&texts[0]).expect("json");
        assert_eq!(hello["type"], "watching");
        assert_eq!(hello["session"], "s1");
        assert_eq!(
            texts[1..],
            [
                r#"{"type":"nominated"}"#,
                r#"{"type":"prediction","n":2}"#,
                r#"{"type":"probabilities"}"#
            ]
        );
        let last = sent.lock().expect("lock").last().cloned();
        assert_eq!(
            last,
            Some(Outbound::Close {
                code: close::NORMAL,
                reason: "the session ended".into()
            })
        );
    }

    #[tokio::test]
    async fn shutdown_closes_a_watcher_with_1001() {
        let sessions = Arc::new(LiveSessions::default());
        let registration = sessions.register("m", String::new(), vec![], DecisionParams::default());
        let (tx, rx) = watch::channel(false);
        let (run, sent) = watcher(registration.session.clone(), rx);
        settle().await;
        tx.send_replace(true);
        run.await.expect("watcher");
        let last = sent.lock().expect("lock").last().cloned();
        assert!(matches!(
            last,
            Some(Outbound::Close {
                code: close::GOING_AWAY,
                ..
            })
        ));
    }

    #[test]
    fn sessions_are_listed_oldest_first_and_found_by_id() {
        let sessions = Arc::new(LiveSessions::default());
        let registrations: Vec<Registration> = (0..12)
            .map(|_| sessions.register("m", String::new(), vec![], DecisionParams::default()))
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
