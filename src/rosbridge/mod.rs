//! A rosbridge v2 endpoint: the JSON-over-WebSocket protocol of `rosbridge_suite`, as the
//! `roslibpy` and `roslibjs` clients speak it, translated onto streaming sessions
//! ([`crate::session::engine`]). Nothing is classified here: poses published on a model's
//! pose topic are fed, as session frames, to one session loop per model and connection, and
//! that loop's frames come back as messages on the subscribed topics.
//!
//! Topics, per ready model `{model}`:
//! - `/handover/{model}/pose` (publish, `geometry_msgs/PoseStamped`): one sample, `t` from
//!   the header stamp ([`messages`]).
//! - `/handover/{model}/reset` (publish, `std_msgs/Empty`): a new trajectory.
//! - `/handover/{model}/probabilities` (subscribe, `handover_msgs/Probabilities`): one per
//!   accepted pose.
//! - `/handover/{model}/events` (subscribe, `handover_msgs/Event`): eliminations, nominations.
//! - `/handover/{model}/prediction` (subscribe, `nav_msgs/Path`): the rollout after
//!   nomination and at every refresh.
//!
//! Ops: `advertise`, `unadvertise`, `publish`, `subscribe`, `unsubscribe`; `set_level` is
//! accepted and ignored; `call_service` gets a failed `service_response` (there are no
//! services). A bad message gets `{"op": "status", "level": "error", "id", "msg"}` and the
//! connection goes on. A pose is validated here by the session's own rules
//! ([`crate::dataset::check_sample`]) against the last pose forwarded, so that its refusal
//! carries the `publish`'s `id`.
//!
//! Limits: [`MAX_TOPICS`] topics (advertised plus subscribed) and [`MAX_MODELS`] models per
//! connection; messages up to [`crate::session::protocol::MAX_MESSAGE_BYTES`]; the
//! connection's ops count against the session rate limit (close 4429), a connection without a
//! message for the idle timeout closes with 4408, and shutdown closes it with 1001, as a
//! streaming session. A model's session that gets no pose for the idle timeout ends; the
//! next pose starts a new trajectory.

pub mod messages;

use std::collections::{BTreeMap, BTreeSet};
use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::AtomicU64;
use std::time::Duration;

use futures_util::stream::FuturesUnordered;
use futures_util::{Sink, SinkExt, Stream, StreamExt};
use serde_json::{Value, json};
use tokio::sync::{mpsc, watch};
use tokio::time::{Instant, timeout_at};

use crate::dataset::check_sample;
use crate::model::ReadyModel;
use crate::session::engine::{self, Inbound, Outbound, SessionOptions};
use crate::session::protocol::close;

/// Most topics (advertised and subscribed) one connection may hold.
pub const MAX_TOPICS: usize = 64;
/// Most models one connection may publish poses to or subscribe on.
pub const MAX_MODELS: usize = 8;
/// Frame id of the messages sent (poses are in the frame the client published them in).
const FRAME_ID: &str = "";

/// What a topic of a model carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TopicKind {
    Pose,
    Reset,
    Probabilities,
    Events,
    Prediction,
}

impl TopicKind {
    /// The message type clients name (ROS 2's `pkg/msg/Type` form is accepted as well).
    pub fn message_type(self) -> &'static str {
        match self {
            Self::Pose => "geometry_msgs/PoseStamped",
            Self::Reset => "std_msgs/Empty",
            Self::Probabilities => "handover_msgs/Probabilities",
            Self::Events => "handover_msgs/Event",
            Self::Prediction => "nav_msgs/Path",
        }
    }

    fn publishable(self) -> bool {
        matches!(self, Self::Pose | Self::Reset)
    }
}

/// `/handover/{model}/{kind}` as the model and the kind.
pub fn parse_topic(topic: &str) -> Result<(&str, TopicKind), String> {
    let bad = || {
        format!(
            "topic {topic:?} is not /handover/{{model}}/pose, reset, probabilities, events or prediction"
        )
    };
    let rest = topic.strip_prefix("/handover/").ok_or_else(bad)?;
    let (model, kind) = rest.rsplit_once('/').ok_or_else(bad)?;
    if model.is_empty() || model.contains('/') {
        return Err(bad());
    }
    let kind = match kind {
        "pose" => TopicKind::Pose,
        "reset" => TopicKind::Reset,
        "probabilities" => TopicKind::Probabilities,
        "events" => TopicKind::Events,
        "prediction" => TopicKind::Prediction,
        _ => return Err(bad()),
    };
    Ok((model, kind))
}

/// Whether `given` names `expected` (`geometry_msgs/PoseStamped` or
/// `geometry_msgs/msg/PoseStamped`).
fn same_type(given: &str, expected: &str) -> bool {
    given == expected
        || given
            .split_once("/msg/")
            .is_some_and(|(pkg, name)| expected.split_once('/') == Some((pkg, name)))
}

/// A ready model by id, or why not.
pub type FindModel<'a> = Box<dyn Fn(&str) -> Result<Arc<ReadyModel>, String> + Send + Sync + 'a>;

/// What a connection needs from the server.
pub struct Bridge<'a> {
    pub find_model: FindModel<'a>,
    pub idle_timeout: Duration,
    pub refresh_steps: usize,
    /// Ops per second (a `publish` counts 1), over one-second windows; 0: no limit.
    pub max_messages_per_s: u32,
    pub rollouts: Arc<tokio::sync::Semaphore>,
    pub samples_total: &'a AtomicU64,
}

impl std::fmt::Debug for Bridge<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Bridge")
            .field("idle_timeout", &self.idle_timeout)
            .field("max_messages_per_s", &self.max_messages_per_s)
            .finish_non_exhaustive()
    }
}

/// One model's session on this connection.
struct Binding {
    /// Session frames to its loop; dropping it ends the loop.
    to_session: mpsc::Sender<Inbound>,
    /// Time of the last pose forwarded, to validate the next one as the session will.
    last_t: Option<f64>,
    generation: u64,
}

/// Why the connection ended from inside.
struct Closed;

type SessionRun<'a> = Pin<Box<dyn Future<Output = (String, u64)> + Send + 'a>>;

struct Connection<'a, O> {
    out: O,
    bridge: &'a Bridge<'a>,
    shutdown: watch::Receiver<bool>,
    /// Subscribed topics and the subscription ids on each.
    subscribed: BTreeMap<String, BTreeSet<String>>,
    advertised: BTreeSet<String>,
    /// Models this connection uses (topics on them), each with its ready model.
    models: BTreeMap<String, Arc<ReadyModel>>,
    sessions: BTreeMap<String, Binding>,
    running: FuturesUnordered<SessionRun<'a>>,
    from_sessions: mpsc::Sender<(String, Outbound)>,
    session_frames: mpsc::Receiver<(String, Outbound)>,
    generation: u64,
    window: (Instant, u64),
}

impl<'a, O> Connection<'a, O>
where
    O: Sink<Outbound> + Unpin,
{
    async fn write(&mut self, frame: Outbound) -> Result<(), Closed> {
        match tokio::time::timeout(self.bridge.idle_timeout, self.out.send(frame)).await {
            Ok(Ok(())) => Ok(()),
            _ => Err(Closed),
        }
    }

    async fn send(&mut self, value: &Value) -> Result<(), Closed> {
        self.write(Outbound::Text(value.to_string())).await
    }

    async fn close(&mut self, code: u16, reason: &str) {
        let _ = self
            .write(Outbound::Close {
                code,
                reason: reason.to_string(),
            })
            .await;
    }

    /// `op: status`, level error, echoing the request's `id`.
    async fn status(&mut self, id: Option<&Value>, msg: &str) -> Result<(), Closed> {
        let mut status = json!({ "op": "status", "level": "error", "msg": msg });
        if let Some(id) = id {
            status["id"] = id.clone();
        }
        self.send(&status).await
    }

    /// Counts one op against the per-second limit; closes with 4429 past it.
    async fn rate(&mut self) -> Result<(), Closed> {
        let limit = u64::from(self.bridge.max_messages_per_s);
        if limit == 0 {
            return Ok(());
        }
        if self.window.0.elapsed() >= Duration::from_secs(1) {
            self.window = (Instant::now(), 0);
        }
        self.window.1 += 1;
        if self.window.1 > limit {
            let reason = format!("more than {limit} messages per second");
            self.close(close::RATE_LIMITED, &reason).await;
            return Err(Closed);
        }
        Ok(())
    }

    /// The model of a topic, looked up (and counted) the first time the connection uses it.
    fn model(&mut self, model: &str) -> Result<Arc<ReadyModel>, String> {
        if let Some(ready) = self.models.get(model) {
            return Ok(ready.clone());
        }
        if self.models.len() >= MAX_MODELS {
            return Err(format!(
                "a connection uses at most {MAX_MODELS} models ({model:?} would be one more)"
            ));
        }
        let ready = (self.bridge.find_model)(model)?;
        self.models.insert(model.to_string(), ready.clone());
        Ok(ready)
    }

    fn topics(&self) -> usize {
        self.subscribed.len() + self.advertised.len()
    }

    fn topic_room(&self, topic: &str) -> Result<(), String> {
        let known = self.subscribed.contains_key(topic) || self.advertised.contains(topic);
        if !known && self.topics() >= MAX_TOPICS {
            return Err(format!(
                "a connection holds at most {MAX_TOPICS} topics (advertised and subscribed)"
            ));
        }
        Ok(())
    }

    /// The session of `model`, started on its first pose.
    fn session(&mut self, model: &str, ready: Arc<ReadyModel>) -> &mut Binding {
        if !self.sessions.contains_key(model) {
            self.generation += 1;
            let generation = self.generation;
            let (to_session, from_connection) = mpsc::channel::<Inbound>(16);
            let incoming = futures_util::stream::unfold(from_connection, |mut rx| async move {
                rx.recv().await.map(|frame| (frame, rx))
            });
            let name = model.to_string();
            let outgoing = futures_util::sink::unfold(
                (self.from_sessions.clone(), name.clone()),
                |(tx, name), frame: Outbound| async move {
                    tx.send((name.clone(), frame))
                        .await
                        .map(|()| (tx, name))
                        .map_err(|_| Closed)
                },
            );
            let options = SessionOptions {
                model_id: name.clone(),
                params: ready.model.options.decision,
                idle_timeout: self.bridge.idle_timeout,
                refresh_steps: self.bridge.refresh_steps,
                // The connection counts every op against the limit.
                max_messages_per_s: 0,
                rollouts: self.bridge.rollouts.clone(),
                live: None,
                // The connection multiplexes its sessions; their lag is not bounded.
                lag: None,
                capacity: None,
            };
            let samples_total = self.bridge.samples_total;
            let shutdown = self.shutdown.clone();
            self.running.push(Box::pin(async move {
                engine::run(
                    Box::pin(incoming),
                    Box::pin(outgoing),
                    ready,
                    options,
                    samples_total,
                    shutdown,
                )
                .await;
                (name, generation)
            }));
            self.sessions.insert(
                model.to_string(),
                Binding {
                    to_session,
                    last_t: None,
                    generation,
                },
            );
        }
        self.sessions
            .get_mut(model)
            .unwrap_or_else(|| unreachable!())
    }

    async fn op(&mut self, text: &str) -> Result<(), Closed> {
        self.rate().await?;
        let message: Value = match serde_json::from_str(text) {
            Ok(Value::Object(m)) => Value::Object(m),
            Ok(_) => {
                return self
                    .status(None, "a rosbridge message is a JSON object")
                    .await;
            }
            Err(e) => return self.status(None, &format!("not JSON: {e}")).await,
        };
        let id = message.get("id").cloned();
        let id = id.as_ref();
        let Some(op) = message.get("op").and_then(Value::as_str) else {
            return self
                .status(id, "a rosbridge message has a string \"op\"")
                .await;
        };
        let topic = message.get("topic").and_then(Value::as_str);
        let result = match (op, topic) {
            ("set_level", _) => Ok(()),
            ("call_service", _) => {
                let service = message.get("service").cloned().unwrap_or(Value::Null);
                let mut reply = json!({
                    "op": "service_response", "service": service, "result": false,
                    "values": "this server offers no services",
                });
                if let Some(id) = id {
                    reply["id"] = id.clone();
                }
                return self.send(&reply).await;
            }
            ("advertise" | "unadvertise" | "publish" | "subscribe" | "unsubscribe", None) => {
                Err(format!("{op} needs a string \"topic\""))
            }
            ("advertise", Some(topic)) => self.advertise(topic, &message),
            ("unadvertise", Some(topic)) => {
                self.unadvertise(topic);
                Ok(())
            }
            ("subscribe", Some(topic)) => self.subscribe(topic, &message, id),
            ("unsubscribe", Some(topic)) => {
                self.unsubscribe(topic, id);
                Ok(())
            }
            ("publish", Some(topic)) => return self.publish(topic, &message, id).await,
            (other, _) => Err(format!(
                "unknown op {other:?} (advertise, unadvertise, publish, subscribe, unsubscribe)"
            )),
        };
        match result {
            Ok(()) => Ok(()),
            Err(msg) => self.status(id, &msg).await,
        }
    }

    fn check_type(message: &Value, kind: TopicKind, required: bool) -> Result<(), String> {
        let expected = kind.message_type();
        match message.get("type").and_then(Value::as_str) {
            Some(given) if same_type(given, expected) => Ok(()),
            Some(given) => Err(format!("the topic's type is {expected}, not {given}")),
            None if required => Err(format!("advertise needs \"type\": {expected:?}")),
            None => Ok(()),
        }
    }

    fn advertise(&mut self, topic: &str, message: &Value) -> Result<(), String> {
        let (model, kind) = parse_topic(topic)?;
        if !kind.publishable() {
            return Err(format!(
                "{topic} is published by the server; subscribe to it"
            ));
        }
        Self::check_type(message, kind, true)?;
        self.topic_room(topic)?;
        self.model(model)?;
        self.advertised.insert(topic.to_string());
        Ok(())
    }

    /// Ends the model's session with its pose topic.
    fn unadvertise(&mut self, topic: &str) {
        if self.advertised.remove(topic)
            && let Ok((model, TopicKind::Pose)) = parse_topic(topic)
        {
            self.sessions.remove(model);
        }
    }

    fn subscribe(
        &mut self,
        topic: &str,
        message: &Value,
        id: Option<&Value>,
    ) -> Result<(), String> {
        let (model, kind) = parse_topic(topic)?;
        if kind.publishable() {
            return Err(format!("{topic} is published by clients; advertise it"));
        }
        Self::check_type(message, kind, false)?;
        self.topic_room(topic)?;
        self.model(model)?;
        let id = id.map(|v| v.to_string()).unwrap_or_default();
        self.subscribed
            .entry(topic.to_string())
            .or_default()
            .insert(id);
        Ok(())
    }

    /// Drops the subscription `id` (every subscription on the topic without one).
    fn unsubscribe(&mut self, topic: &str, id: Option<&Value>) {
        let Some(ids) = self.subscribed.get_mut(topic) else {
            return;
        };
        match id {
            Some(id) => {
                ids.remove(&id.to_string());
            }
            None => ids.clear(),
        }
        if ids.is_empty() {
            self.subscribed.remove(topic);
        }
    }

    async fn publish(
        &mut self,
        topic: &str,
        message: &Value,
        id: Option<&Value>,
    ) -> Result<(), Closed> {
        let (model, kind, ready) = match self.publish_target(topic) {
            Ok(target) => target,
            Err(msg) => return self.status(id, &msg).await,
        };
        let frame = match kind {
            TopicKind::Pose => {
                let sample = match message.get("msg") {
                    Some(msg) => messages::sample_from_pose_stamped(msg),
                    None => Err("publish needs \"msg\"".to_string()),
                };
                let sample = match sample {
                    Ok(sample) => sample,
                    Err(msg) => return self.status(id, &format!("{topic}: {msg}")).await,
                };
                let binding = self.session(&model, ready);
                if let Err(issues) = check_sample(&sample, binding.last_t) {
                    let listed: Vec<String> = issues
                        .iter()
                        .map(|i| format!("{}: {}", ros_field(&i.field), i.message))
                        .collect();
                    let msg = format!("{topic}: pose refused: {}", listed.join("; "));
                    return self.status(id, &msg).await;
                }
                binding.last_t = Some(sample.t);
                match serde_json::to_string(&sample) {
                    Ok(text) => text,
                    Err(_) => return self.status(id, "cannot encode the pose").await,
                }
            }
            _ => {
                let binding = self.session(&model, ready);
                binding.last_t = None;
                r#"{"type": "reset"}"#.to_string()
            }
        };
        let Some(binding) = self.sessions.get(&model) else {
            return Ok(());
        };
        let to_session = binding.to_session.clone();
        // Awaited: a session that falls behind stops this connection being read. Its frames
        // are forwarded meanwhile, so that it can go on.
        loop {
            tokio::select! {
                permit = to_session.reserve() => {
                    match permit {
                        Ok(permit) => permit.send(Inbound::Text(frame)),
                        Err(_) => {
                            self.sessions.remove(&model);
                        }
                    }
                    return Ok(());
                }
                Some((model, out)) = self.session_frames.recv() => {
                    self.forward(&model, out).await?;
                }
            }
        }
    }

    /// The model, kind and ready model of a topic a client publishes on (advertising it
    /// implicitly, as rosbridge does).
    fn publish_target(
        &mut self,
        topic: &str,
    ) -> Result<(String, TopicKind, Arc<ReadyModel>), String> {
        let (model, kind) = parse_topic(topic)?;
        if !kind.publishable() {
            return Err(format!(
                "{topic} is published by the server; subscribe to it"
            ));
        }
        self.topic_room(topic)?;
        let ready = self.model(model)?;
        self.advertised.insert(topic.to_string());
        Ok((model.to_string(), kind, ready))
    }

    /// A session frame of `model` as a message on the subscribed topic it belongs to.
    async fn forward(&mut self, model: &str, frame: Outbound) -> Result<(), Closed> {
        let text = match frame {
            Outbound::Text(text) => text,
            Outbound::Close { code, reason } => {
                // Idle: the session ends, the connection stays. Shutdown is handled by the
                // connection itself; anything else ends the connection too.
                if code == close::IDLE || code == close::GOING_AWAY {
                    return Ok(());
                }
                self.close(code, &reason).await;
                return Err(Closed);
            }
        };
        let Ok(frame) = serde_json::from_str::<Value>(&text) else {
            return Ok(());
        };
        let kind = frame.get("type").and_then(Value::as_str).unwrap_or("");
        let (suffix, msg) = match kind {
            "probabilities" => ("probabilities", messages::probabilities(&frame, FRAME_ID)),
            "eliminated" | "nominated" | "revoked" => ("events", messages::event(&frame, FRAME_ID)),
            "prediction" => ("prediction", messages::path(&frame, FRAME_ID)),
            "error" => {
                let detail = frame.get("message").and_then(Value::as_str).unwrap_or("");
                let msg = format!("/handover/{model}/pose: {detail}");
                return self.status(None, &msg).await;
            }
            _ => return Ok(()),
        };
        let topic = format!("/handover/{model}/{suffix}");
        if let Some(msg) = msg
            && self.subscribed.contains_key(&topic)
        {
            return self
                .send(&json!({ "op": "publish", "topic": topic, "msg": msg }))
                .await;
        }
        Ok(())
    }
}

/// A sample field as the ROS message names it.
fn ros_field(field: &str) -> &str {
    match field {
        "t" => "header.stamp",
        f if f.starts_with("position") => "pose.position",
        f if f.starts_with("orientation") => "pose.orientation",
        f => f,
    }
}

/// Serves one rosbridge connection until the client closes, a protocol violation, the idle
/// timeout, the rate limit, or shutdown.
pub async fn run<I, O>(
    mut incoming: I,
    outgoing: O,
    bridge: &Bridge<'_>,
    shutdown: watch::Receiver<bool>,
) where
    I: Stream<Item = Inbound> + Unpin,
    O: Sink<Outbound> + Unpin,
{
    let (from_sessions, session_frames) = mpsc::channel(64);
    let mut c = Connection {
        out: outgoing,
        bridge,
        shutdown: shutdown.clone(),
        subscribed: BTreeMap::new(),
        advertised: BTreeSet::new(),
        models: BTreeMap::new(),
        sessions: BTreeMap::new(),
        running: FuturesUnordered::new(),
        from_sessions,
        session_frames,
        generation: 0,
        window: (Instant::now(), 0),
    };
    let mut shutdown = shutdown;
    let idle = bridge.idle_timeout;
    let mut deadline = Instant::now() + idle;
    loop {
        tokio::select! {
            biased;
            changed = shutdown.changed() => {
                if changed.is_err() || *shutdown.borrow_and_update() {
                    c.close(close::GOING_AWAY, "server shutting down").await;
                    break;
                }
            }
            Some((model, frame)) = c.session_frames.recv() => {
                if c.forward(&model, frame).await.is_err() {
                    break;
                }
            }
            Some((model, generation)) = c.running.next(), if !c.running.is_empty() => {
                if c.sessions.get(&model).is_some_and(|b| b.generation == generation) {
                    c.sessions.remove(&model);
                }
            }
            frame = timeout_at(deadline, incoming.next()) => {
                let frame = match frame {
                    Err(_) => {
                        let reason = format!("no message for {} s", idle.as_secs_f64());
                        c.close(close::IDLE, &reason).await;
                        break;
                    }
                    Ok(None | Some(Inbound::Close)) => break,
                    Ok(Some(frame)) => frame,
                };
                deadline = Instant::now() + idle;
                match frame {
                    Inbound::Text(text) => {
                        if c.op(&text).await.is_err() {
                            break;
                        }
                    }
                    Inbound::Binary => {
                        c.close(close::UNSUPPORTED_DATA, "binary frames are not part of the protocol; send JSON text").await;
                        break;
                    }
                    Inbound::Close => break,
                }
            }
        }
    }
}

#[cfg(test)]
mod tests;
