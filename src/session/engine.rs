//! The session loop, generic over the transport: a `Stream` of [`Inbound`] frames and a `Sink`
//! of [`Outbound`] frames, so that it runs the same on a WebSocket and in unit tests.
//!
//! One loop per session. Each sample is classified in the loop (tens of microseconds at paper
//! scale, bounded by the model's size); rollouts (milliseconds) run on the blocking pool, one
//! at a time per session, and their result is sent when ready while samples keep flowing.
//!
//! Backpressure: the loop buffers a message's replies and awaits their flush before reading
//! the next message (one write for the replies to a whole batch), so a client that does not
//! read its replies stops being read; nothing queues in the server beyond the
//! transport's bounded write buffer and one rollout. A send that waits longer than the idle
//! timeout ends the session: a client that reads nothing cannot hold its slot forever (no
//! close frame can reach it, so the connection is just dropped).
//!
//! Overload is visible ([`super::overload`]): every `probabilities` reply carries its
//! receive-to-send time, and a session whose replies fall behind its samples is warned
//! (`lagging`) and then closed with 1013 rather than served later and later.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use futures_util::{Sink, SinkExt, Stream, StreamExt};
use tokio::sync::watch;
use tokio::task::JoinHandle;
use tokio::time::{Instant, timeout_at};

use super::live::{Kept, LiveSession};
use super::overload::{Capacity, LagClock, LagPolicy, Seat, Verdict};
use super::protocol::{
    Ack, ClientMessage, ErrorFrame, FrameError, Hello, Lagging, MAX_BATCH, MAX_MESSAGE_BYTES,
    MAX_REPLY_EVERY, Probabilities, close, parse,
};
use super::{PredictionDoc, Session};
use crate::classify::{DecisionParams, EventKind};
use crate::dataset::SampleDoc;
use crate::model::ReadyModel;

/// A wait for the client's next message at least this long means the session has caught up
/// with it ([`super::overload`]).
const CAUGHT_UP: Duration = Duration::from_millis(1);

/// A frame from the client.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Inbound {
    Text(String),
    Binary,
    Close,
}

/// A frame to the client.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Outbound {
    Text(String),
    Close { code: u16, reason: String },
}

/// Per-session settings.
#[derive(Debug, Clone)]
pub struct SessionOptions {
    /// Id the client opened the session on (for the `session` message).
    pub model_id: String,
    /// Decision parameters after the query-string overrides.
    pub params: DecisionParams,
    /// Close the session after this long without a message.
    pub idle_timeout: Duration,
    /// A new rollout is started this many samples after the previous one started (when it
    /// has finished); the first right at nomination.
    pub refresh_steps: usize,
    /// Most samples (a batch counts its samples) or other messages per second, over
    /// one-second windows (0: unlimited).
    pub max_messages_per_s: u32,
    /// Rollouts running at once across all sessions. A refresh that finds no permit is
    /// skipped and tried again at the next sample, so rollouts can never take the cores the
    /// per-sample replies need.
    pub rollouts: Arc<tokio::sync::Semaphore>,
    /// The session's entry in the open-session list, whose watchers get a copy of every
    /// frame ([`super::live`]); `None` for unlisted sessions.
    pub live: Option<Arc<LiveSession>>,
    /// How late replies may be; `None`: no bound.
    pub lag: Option<LagPolicy>,
    /// The server's open and lagging sessions; `None` for sessions not counted.
    pub capacity: Option<Arc<Capacity>>,
}

struct Loop<'a, O> {
    out: &'a mut O,
    session: Session,
    labels: Vec<String>,
    options: &'a SessionOptions,
    /// Counts every accepted sample (all sessions share it).
    samples_total: &'a AtomicU64,
    /// Rollout in flight: the reset generation it belongs to and its JSON.
    pending: Option<(u64, JoinHandle<Option<String>>)>,
    generation: u64,
    /// Step at which the last rollout started.
    last_rollout: Option<usize>,
    /// Start of the current one-second rate window and the samples and messages in it.
    window: (Instant, u64),
    /// How late the replies to the current message are.
    clock: LagClock,
    /// This session in the server's [`Capacity`].
    seat: Option<Seat>,
    /// `probabilities` for every this many samples, and for every sample with an event.
    reply_every: usize,
}

/// `{"type": "sample", "step", "t", "position", "orientation"}`: an accepted sample, for
/// watchers (the session's own client knows what it sent).
#[derive(serde::Serialize)]
struct ObservedSample<'a> {
    #[serde(rename = "type")]
    kind: &'static str,
    step: usize,
    #[serde(flatten)]
    sample: &'a SampleDoc,
}

/// Why the loop ended from inside.
struct Closed;

impl<O> Loop<'_, O>
where
    O: Sink<Outbound> + Unpin,
{
    /// The live entry, when somebody is watching.
    fn watched(&self) -> Option<&LiveSession> {
        self.options.live.as_deref().filter(|l| l.watched())
    }

    async fn send_text(&mut self, text: String) -> Result<(), Closed> {
        self.send_frame(text, None).await
    }

    /// Sends a frame, copying it to the watchers; a `kept` frame is also kept for watchers
    /// who join later in this trajectory.
    async fn send_frame(&mut self, text: String, kept: Option<Kept>) -> Result<(), Closed> {
        if let Some(live) = &self.options.live {
            match kept {
                Some(kind) => live.publish_kept(&text, kind),
                None => live.publish(&text),
            }
        }
        self.write(Outbound::Text(text)).await
    }

    /// One frame to the transport's buffer, within the idle timeout; [`Loop::flush`] sends
    /// what is buffered, once per message handled, so that the replies to a batch go out in a
    /// few writes instead of one per frame.
    async fn write(&mut self, frame: Outbound) -> Result<(), Closed> {
        let idle = self.options.idle_timeout;
        let fed = tokio::time::timeout(idle, self.out.feed(frame)).await;
        self.within_idle(fed)
    }

    /// Sends the buffered frames, within the idle timeout.
    async fn flush(&mut self) -> Result<(), Closed> {
        let idle = self.options.idle_timeout;
        let flushed = tokio::time::timeout(idle, self.out.flush()).await;
        self.within_idle(flushed)
    }

    fn within_idle<E>(
        &self,
        done: Result<Result<(), E>, tokio::time::error::Elapsed>,
    ) -> Result<(), Closed> {
        match done {
            Ok(Ok(())) => Ok(()),
            Ok(Err(_)) => Err(Closed),
            Err(_) => {
                tracing::warn!(
                    model = %self.options.model_id,
                    "session dropped: the client took no frame for {} s",
                    self.options.idle_timeout.as_secs_f64()
                );
                Err(Closed)
            }
        }
    }

    async fn send<T: serde::Serialize>(&mut self, value: &T) -> Result<(), Closed> {
        let text = serde_json::to_string(value);
        let text = self.encoded(text).await?;
        self.send_text(text).await
    }

    /// A frame's JSON; one that could not be encoded (a bug, not the client's doing) is logged
    /// and closes the session with 1011.
    async fn encoded(&mut self, text: serde_json::Result<String>) -> Result<String, Closed> {
        match text {
            Ok(text) => Ok(text),
            Err(e) => {
                tracing::error!(
                    model = %self.options.model_id,
                    error = %e,
                    "cannot encode a frame; closing the session"
                );
                self.close(close::INTERNAL, "internal error").await;
                Err(Closed)
            }
        }
    }

    async fn error(
        &mut self,
        code: &str,
        message: &str,
        step: Option<usize>,
        field: Option<&str>,
    ) -> Result<(), Closed> {
        self.send(&ErrorFrame {
            kind: "error",
            code,
            message,
            step,
            field,
        })
        .await
    }

    async fn close(&mut self, code: u16, reason: &str) {
        if let Some(live) = self.watched()
            && let Ok(text) = serde_json::to_string(&serde_json::json!({
                "type": "closed", "code": code, "reason": reason,
            }))
        {
            live.publish(&text);
        }
        if self
            .write(Outbound::Close {
                code,
                reason: reason.to_string(),
            })
            .await
            .is_ok()
        {
            let _ = self.flush().await;
        }
    }

    async fn sample(&mut self, sample: &SampleDoc) -> Result<(), Closed> {
        let step = self.session.step() + 1;
        if let Err(issues) = self.session.push(sample) {
            for issue in issues {
                self.error(
                    "invalid-sample",
                    &issue.message,
                    Some(step),
                    Some(&issue.field),
                )
                .await?;
            }
            return Ok(());
        }
        self.samples_total.fetch_add(1, Ordering::Relaxed);
        if let Some(live) = &self.options.live {
            live.samples.fetch_add(1, Ordering::Relaxed);
        }
        if let Some(live) = self.watched()
            && let Ok(text) = serde_json::to_string(&ObservedSample {
                kind: "sample",
                step,
                sample,
            })
        {
            live.publish(&text);
        }
        let now = Instant::now();
        let verdict = match &self.options.lag {
            Some(policy) => {
                let lag = self.clock.lag(now);
                let verdict = self.clock.judge(policy, lag, now);
                if let Some(seat) = &mut self.seat {
                    seat.set_lagging(self.clock.lagging());
                }
                if verdict == Verdict::Close {
                    let reason = format!(
                        "replies {} ms behind the samples (bound {} ms)",
                        lag.as_millis(),
                        policy.max.as_millis()
                    );
                    tracing::warn!(model = %self.options.model_id, "session closed: {reason}");
                    self.close(close::OVERLOADED, &reason).await;
                    return Err(Closed);
                }
                (verdict == Verdict::Warn).then_some((lag, *policy))
            }
            None => None,
        };
        // Empty (no allocation) for almost every sample.
        let events: Vec<_> = self.session.events().collect();
        if step % self.reply_every == 0 || !events.is_empty() {
            let text = {
                let (probabilities, active) = self.session.probabilities();
                serde_json::to_string(&Probabilities {
                    step,
                    t: sample.t,
                    labels: &self.labels,
                    probabilities,
                    active,
                    server_us: self.clock.server_time(now).as_micros() as u64,
                })
            };
            let text = self.encoded(text).await?;
            self.send_text(text).await?;
        }
        if let Some((lag, policy)) = verdict {
            self.send(&Lagging {
                kind: "lagging",
                step,
                lag_ms: lag.as_secs_f64() * 1e3,
                max_lag_ms: policy.max.as_secs_f64() * 1e3,
                close_lag_ms: policy.close_at().as_secs_f64() * 1e3,
                grace_s: policy.grace.as_secs_f64(),
            })
            .await?;
        }
        for event in &events {
            let text = self.encoded(serde_json::to_string(event)).await?;
            if event.kind == EventKind::Revoked {
                // The revoked nomination's prediction is void, also one still being computed.
                self.generation += 1;
                self.last_rollout = None;
                if let Some((_, h)) = self.pending.take() {
                    h.abort();
                }
                self.send_frame(text, Some(Kept::Revocation)).await?;
            } else {
                self.send_frame(text, Some(Kept::Event)).await?;
            }
        }
        self.maybe_predict();
        Ok(())
    }

    /// Starts a rollout at nomination and then every `refresh_steps`, one at a time.
    fn maybe_predict(&mut self) {
        if self.pending.is_some() || self.session.nominated().is_none() {
            return;
        }
        let step = self.session.step();
        let due = self
            .last_rollout
            .is_none_or(|last| step >= last + self.options.refresh_steps.max(1));
        if !due {
            return;
        }
        let Ok(permit) = self.options.rollouts.clone().try_acquire_owned() else {
            return;
        };
        let Some(job) = self.session.prediction_job() else {
            return;
        };
        self.last_rollout = Some(step);
        let handle = tokio::task::spawn_blocking(move || {
            let _permit = permit;
            let frame = prediction_frame(&job.run());
            if let Err(e) = &frame {
                tracing::error!(error = %e, "cannot encode a prediction; none is sent");
            }
            frame.ok()
        });
        self.pending = Some((self.generation, handle));
    }

    /// Counts `cost` (samples of a batch, else 1) against the per-second limit; closes the
    /// session with 4429 past it.
    async fn rate(&mut self, cost: u64) -> Result<(), Closed> {
        let limit = u64::from(self.options.max_messages_per_s);
        if limit == 0 {
            return Ok(());
        }
        if self.window.0.elapsed() >= Duration::from_secs(1) {
            self.window = (Instant::now(), 0);
        }
        self.window.1 += cost;
        if self.window.1 > limit {
            let reason = format!("more than {limit} samples or messages per second");
            self.close(close::RATE_LIMITED, &reason).await;
            return Err(Closed);
        }
        Ok(())
    }

    /// Handles one text frame, received at `received`; `waited`: whether the loop waited for
    /// frame waiting since the previous one (it keeps up with the client).
    async fn message(&mut self, text: &str, received: Instant, waited: bool) -> Result<(), Closed> {
        let parsed = parse(text);
        let newest = match &parsed {
            Ok(ClientMessage::Sample(s)) => Some(s.t),
            Ok(ClientMessage::Batch(samples)) => samples.last().map(|s| s.t),
            _ => None,
        };
        if let Some(t) = newest {
            self.clock.received(received, t, waited);
        }
        let cost = match &parsed {
            Ok(ClientMessage::Batch(samples)) => samples.len().max(1) as u64,
            _ => 1,
        };
        self.rate(cost).await?;
        match parsed {
            Ok(ClientMessage::Sample(s)) => self.sample(&s).await,
            Ok(ClientMessage::Batch(samples)) => {
                for s in &samples {
                    self.sample(s).await?;
                }
                Ok(())
            }
            Ok(ClientMessage::Reset) => {
                self.session.reset();
                self.clock.reset();
                if let Some(live) = &self.options.live {
                    live.new_trajectory();
                }
                self.generation += 1;
                self.last_rollout = None;
                if let Some((_, h)) = self.pending.take() {
                    h.abort();
                }
                let params = *self.session.params();
                self.send(&Ack {
                    kind: "reset",
                    decision: &params,
                    reply_every: self.reply_every,
                })
                .await
            }
            Ok(ClientMessage::Settings {
                decision: overrides,
                reply_every,
            }) => {
                if self.session.step() > 0 {
                    return self
                        .error(
                            "settings-too-late",
                            "settings apply before the first sample of a trajectory; send {\"type\": \"reset\"} first",
                            None,
                            None,
                        )
                        .await;
                }
                if let Some(k) = reply_every
                    && !(1..=MAX_REPLY_EVERY).contains(&k)
                {
                    let message = format!("reply_every is 1 to {MAX_REPLY_EVERY}, not {k}");
                    return self
                        .error("invalid-settings", &message, None, Some("reply_every"))
                        .await;
                }
                match self.session.params().with(&overrides) {
                    Ok(params) => {
                        self.session = Session::new(self.session.model().clone(), params);
                        self.reply_every = reply_every.unwrap_or(self.reply_every);
                        self.send(&Ack {
                            kind: "settings",
                            decision: &params,
                            reply_every: self.reply_every,
                        })
                        .await
                    }
                    Err(e) => {
                        let message = e.to_string();
                        let field = format!("decision/{}", e.field);
                        self.error("invalid-settings", &message, None, Some(&field))
                            .await
                    }
                }
            }
            Err(FrameError { code, message }) => self.error(code, &message, None, None).await,
        }
    }
}

/// `{"type": "prediction", ...}`.
fn prediction_frame(doc: &PredictionDoc) -> serde_json::Result<String> {
    let mut value = serde_json::to_value(doc)?;
    if let Some(object) = value.as_object_mut() {
        object.insert("type".into(), serde_json::Value::from("prediction"));
    }
    serde_json::to_string(&value)
}

/// Runs one session until the client closes, a protocol violation, the idle timeout, or
/// server shutdown (`shutdown` turning true); `samples_total` counts accepted samples.
pub async fn run<I, O>(
    mut incoming: I,
    mut outgoing: O,
    model: Arc<ReadyModel>,
    options: SessionOptions,
    samples_total: &AtomicU64,
    mut shutdown: watch::Receiver<bool>,
) where
    I: Stream<Item = Inbound> + Unpin,
    O: Sink<Outbound> + Unpin,
{
    let labels: Vec<String> = model.model.labels();
    let labels_for_hello = labels.clone();
    let session = Session::new(model, options.params);
    let mut lp = Loop {
        out: &mut outgoing,
        session,
        labels,
        options: &options,
        samples_total,
        pending: None,
        generation: 0,
        last_rollout: None,
        window: (Instant::now(), 0),
        clock: LagClock::default(),
        seat: options.capacity.as_ref().map(Capacity::seat),
        reply_every: 1,
    };
    let hello = Hello {
        kind: "session",
        model: &options.model_id,
        session_id: options.live.as_ref().map(|l| l.id.as_str()),
        conditions: &labels_for_hello,
        decision: &options.params,
        max_batch: MAX_BATCH,
        max_message_bytes: MAX_MESSAGE_BYTES,
        idle_timeout_s: options.idle_timeout.as_secs_f64(),
        max_messages_per_s: options.max_messages_per_s,
        prediction_refresh_steps: options.refresh_steps,
        reply_every: 1,
        max_reply_lag_ms: options.lag.map_or(0.0, |l| l.max.as_secs_f64() * 1e3),
    };
    if lp.send(&hello).await.is_err() || lp.flush().await.is_err() {
        return;
    }
    let mut deadline = Instant::now() + options.idle_timeout;
    // Since when the transport has had no whole frame ready (`None`: one was ready at once). A
    // wait of at least `CAUGHT_UP` means the loop has caught up with its client; a shorter one
    // is a large frame arriving in pieces.
    let mut idle_since: Option<Instant> = None;
    let mut first = true;
    loop {
        let pending = async {
            match lp.pending.as_mut() {
                Some((_, h)) => h.await.ok().flatten(),
                None => std::future::pending().await,
            }
        };
        tokio::select! {
            biased;
            changed = shutdown.changed() => {
                let stop = changed.is_err() || *shutdown.borrow_and_update();
                if stop {
                    lp.close(close::GOING_AWAY, "server shutting down").await;
                    break;
                }
            }
            prediction = pending => {
                let generation = lp.pending.take().map(|(g, _)| g);
                if let Some(text) = prediction
                    && generation == Some(lp.generation)
                    && (lp.send_frame(text, Some(Kept::Prediction)).await.is_err()
                        || lp.flush().await.is_err())
                {
                    break;
                }
                lp.maybe_predict();
            }
            frame = timeout_at(deadline, std::future::poll_fn(|cx| {
                let next = incoming.poll_next_unpin(cx);
                if next.is_pending() && idle_since.is_none() {
                    idle_since = Some(Instant::now());
                }
                next
            })) => {
                let frame = match frame {
                    Err(_) => {
                        let reason = format!("no message for {} s", options.idle_timeout.as_secs_f64());
                        lp.close(close::IDLE, &reason).await;
                        break;
                    }
                    Ok(None | Some(Inbound::Close)) => break,
                    Ok(Some(frame)) => frame,
                };
                let received = Instant::now();
                deadline = received + options.idle_timeout;
                let fresh = std::mem::replace(&mut first, false)
                    || idle_since
                        .take()
                        .is_some_and(|since| received.duration_since(since) >= CAUGHT_UP);
                match frame {
                    Inbound::Text(text) => {
                        if lp.message(&text, received, fresh).await.is_err()
                            || lp.flush().await.is_err()
                        {
                            break;
                        }
                    }
                    Inbound::Binary => {
                        lp.close(close::UNSUPPORTED_DATA, "binary frames are not part of the protocol; send JSON text").await;
                        break;
                    }
                    Inbound::Close => break,
                }
            }
        }
    }
    if let Some((_, h)) = lp.pending.take() {
        h.abort();
    }
}

#[cfg(test)]
mod tests {
    use std::convert::Infallible;
    use std::sync::Mutex;

    use futures_util::stream;

    use super::*;
    use crate::dataset::TrainingSet;
    use crate::dataset::synth::{SynthOptions, generate};
    use crate::gp::FitOptions;
    use crate::model::{Model, ModelOptions};

    fn model() -> (Arc<ReadyModel>, Vec<SampleDoc>) {
        let doc = generate(&SynthOptions {
            seed: 5,
            conditions: 2,
            trajectories: 3,
            rate_hz: 60.0,
        });
        let test = doc.conditions[0].trajectories[0].samples.clone();
        let set = TrainingSet::from_doc(doc).expect("valid");
        let options = ModelOptions {
            fit: FitOptions {
                max_points: Some(60),
                hyper_points: Some(30),
                starts: 1,
                max_iter: 10,
                ..FitOptions::default()
            },
            calibrate: false,
            ..ModelOptions::default()
        };
        let model = Model::fit(&set, "t", options, &|_| {}).expect("fit");
        (Arc::new(ReadyModel::new(model)), test)
    }

    fn options(model: &ReadyModel) -> SessionOptions {
        SessionOptions {
            model_id: "t".into(),
            params: model.model.options.decision,
            idle_timeout: Duration::from_secs(5),
            refresh_steps: 10,
            max_messages_per_s: 0,
            rollouts: Arc::new(tokio::sync::Semaphore::new(1)),
            live: None,
            lag: None,
            capacity: None,
        }
    }

    /// Runs a session over `frames` (then the client hangs up, unless `hold`), returns what it sent.
    async fn session(
        model: Arc<ReadyModel>,
        options: SessionOptions,
        frames: Vec<Inbound>,
        hold: bool,
        shutdown: watch::Receiver<bool>,
    ) -> Vec<Outbound> {
        let sent = Arc::new(Mutex::new(Vec::new()));
        let sink = futures_util::sink::unfold(sent.clone(), |sent, o: Outbound| async move {
            sent.lock().expect("lock").push(o);
            Ok::<_, Infallible>(sent)
        });
        let incoming = stream::iter(frames);
        let samples_total = AtomicU64::new(0);
        let incoming: std::pin::Pin<Box<dyn Stream<Item = Inbound> + Send>> = if hold {
            Box::pin(incoming.chain(stream::pending()))
        } else {
            Box::pin(incoming)
        };
        run(
            incoming,
            Box::pin(sink),
            model,
            options,
            &samples_total,
            shutdown,
        )
        .await;
        let guard = sent.lock().expect("lock");
        guard.clone()
    }

    fn texts(out: &[Outbound]) -> Vec<serde_json::Value> {
        out.iter()
            .filter_map(|o| match o {
                Outbound::Text(t) => serde_json::from_str(t).ok(),
                Outbound::Close { .. } => None,
            })
            .collect()
    }

    #[tokio::test]
    async fn one_probabilities_message_per_sample_and_errors_in_between() {
        let (model, samples) = model();
        let (_tx, rx) = watch::channel(false);
        let mut frames: Vec<Inbound> = samples[..20]
            .iter()
            .map(|s| Inbound::Text(serde_json::to_string(s).expect("encode")))
            .collect();
        frames.insert(5, Inbound::Text("{oops".into()));
        let out = session(model.clone(), options(&model), frames, false, rx).await;
        let messages = texts(&out);
        assert_eq!(messages[0]["type"], "session");
        let steps: Vec<u64> = messages
            .iter()
            .filter(|m| m["type"] == "probabilities")
            .map(|m| m["step"].as_u64().expect("step"))
            .collect();
        assert_eq!(steps, (1..=20).collect::<Vec<_>>());
        let errors: Vec<_> = messages.iter().filter(|m| m["type"] == "error").collect();
        assert_eq!(errors.len(), 1);
        assert_eq!(errors[0]["code"], "malformed-json");
        assert!(
            !out.iter().any(|o| matches!(o, Outbound::Close { .. })),
            "hang-up: no close frame"
        );
    }

    /// `reply_every: 5`: `probabilities` for steps 5, 10, ... and for every sample with an
    /// event; 0 is refused and changes nothing.
    #[tokio::test]
    async fn reply_every_answers_every_kth_sample_and_every_event() {
        let (model, samples) = model();
        let (_tx, rx) = watch::channel(false);
        let mut frames = vec![
            Inbound::Text(r#"{"type": "settings", "reply_every": 0}"#.into()),
            Inbound::Text(r#"{"type": "settings", "reply_every": 5}"#.into()),
        ];
        frames.extend(
            samples
                .iter()
                .map(|s| Inbound::Text(serde_json::to_string(s).expect("encode"))),
        );
        let out = session(model.clone(), options(&model), frames, false, rx).await;
        let messages = texts(&out);
        assert_eq!(messages[1]["type"], "error");
        assert_eq!(messages[1]["field"], "reply_every");
        assert_eq!(messages[2]["type"], "settings");
        assert_eq!(messages[2]["reply_every"], 5);
        let event_steps: Vec<u64> = messages
            .iter()
            .filter(|m| m["type"] == "eliminated" || m["type"] == "nominated")
            .map(|m| m["step"].as_u64().expect("step"))
            .collect();
        assert!(!event_steps.is_empty(), "the trajectory causes events");
        let steps: Vec<u64> = messages
            .iter()
            .filter(|m| m["type"] == "probabilities")
            .map(|m| m["step"].as_u64().expect("step"))
            .collect();
        let expected: Vec<u64> = (1..=samples.len() as u64)
            .filter(|s| s % 5 == 0 || event_steps.contains(s))
            .collect();
        assert_eq!(steps, expected);
    }

    #[tokio::test]
    async fn binary_frames_close_with_1003_and_shutdown_with_1001() {
        let (model, _) = model();
        let (_tx, rx) = watch::channel(false);
        let out = session(
            model.clone(),
            options(&model),
            vec![Inbound::Binary],
            true,
            rx,
        )
        .await;
        assert!(matches!(
            out.last(),
            Some(Outbound::Close {
                code: close::UNSUPPORTED_DATA,
                ..
            })
        ));

        let (tx, rx) = watch::channel(false);
        let run = tokio::spawn(session(model.clone(), options(&model), vec![], true, rx));
        tokio::time::sleep(Duration::from_millis(20)).await;
        tx.send_replace(true);
        let out = run.await.expect("session");
        assert!(matches!(
            out.last(),
            Some(Outbound::Close {
                code: close::GOING_AWAY,
                ..
            })
        ));
    }

    /// A client that takes the `session` message and then nothing: the next send times out
    /// after the idle timeout and the session ends, although the client keeps sending.
    #[tokio::test(start_paused = true)]
    async fn a_client_that_reads_nothing_is_dropped_after_the_idle_timeout() {
        let (model, samples) = model();
        let (_tx, rx) = watch::channel(false);
        let taken = Arc::new(Mutex::new(0usize));
        let sink = futures_util::sink::unfold(taken.clone(), |taken, _o: Outbound| async move {
            let first = {
                let mut n = taken.lock().expect("lock");
                *n += 1;
                *n == 1
            };
            if !first {
                std::future::pending::<()>().await;
            }
            Ok::<_, Infallible>(taken)
        });
        let frames = samples
            .iter()
            .map(|s| Inbound::Text(serde_json::to_string(s).expect("encode")));
        let incoming = Box::pin(stream::iter(frames).chain(stream::pending()));
        let samples_total = AtomicU64::new(0);
        let options = options(&model);
        let started = Instant::now();
        let session = run(
            incoming,
            Box::pin(sink),
            model,
            options.clone(),
            &samples_total,
            rx,
        );
        tokio::time::timeout(4 * options.idle_timeout, session)
            .await
            .expect("the session ends although its client reads nothing");
        let waited = started.elapsed();
        assert!(
            waited >= options.idle_timeout && waited < 2 * options.idle_timeout,
            "{waited:?}"
        );
        // The hello, then the first reply that never went out.
        assert_eq!(*taken.lock().expect("lock"), 2);
    }

    #[tokio::test(start_paused = true)]
    async fn idle_sessions_close_with_4408_and_floods_with_4429() {
        let (model, samples) = model();
        let (_tx, rx) = watch::channel(false);
        let out = session(model.clone(), options(&model), vec![], true, rx).await;
        assert!(matches!(
            out.last(),
            Some(Outbound::Close {
                code: close::IDLE,
                ..
            })
        ));

        let (_tx, rx) = watch::channel(false);
        let frames = samples[..30]
            .iter()
            .map(|s| Inbound::Text(serde_json::to_string(s).expect("encode")))
            .collect();
        let limited = SessionOptions {
            max_messages_per_s: 25,
            ..options(&model)
        };
        let out = session(model.clone(), limited.clone(), frames, true, rx).await;
        let answered = texts(&out)
            .iter()
            .filter(|m| m["type"] == "probabilities")
            .count();
        assert_eq!(answered, 25);
        assert!(matches!(
            out.last(),
            Some(Outbound::Close {
                code: close::RATE_LIMITED,
                ..
            })
        ));

        // A batch counts its samples: one message of 30 is over a limit of 25.
        let (_tx, rx) = watch::channel(false);
        let batch = serde_json::json!({ "samples": samples[..30] }).to_string();
        let out = session(model.clone(), limited, vec![Inbound::Text(batch)], true, rx).await;
        assert!(matches!(
            out.last(),
            Some(Outbound::Close {
                code: close::RATE_LIMITED,
                ..
            })
        ));
    }

    /// Runs a session whose transport takes `per_frame` to send each frame, over `frames`
    /// that arrive `apart` from each other (at once when zero); what it sent.
    async fn paced_session(
        model: Arc<ReadyModel>,
        options: SessionOptions,
        frames: Vec<Inbound>,
        apart: Duration,
        per_frame: Duration,
    ) -> Vec<Outbound> {
        let sent = Arc::new(Mutex::new(Vec::new()));
        let sink = futures_util::sink::unfold(sent.clone(), move |sent, o: Outbound| async move {
            tokio::time::sleep(per_frame).await;
            sent.lock().expect("lock").push(o);
            Ok::<_, Infallible>(sent)
        });
        let incoming = stream::iter(frames).then(move |f| async move {
            if !apart.is_zero() {
                tokio::time::sleep(apart).await;
            }
            f
        });
        let (_tx, rx) = watch::channel(false);
        let samples_total = AtomicU64::new(0);
        run(
            Box::pin(incoming),
            Box::pin(sink),
            model,
            options,
            &samples_total,
            rx,
        )
        .await;
        let guard = sent.lock().expect("lock");
        guard.clone()
    }

    fn lag_options(model: &ReadyModel, capacity: &Arc<Capacity>) -> SessionOptions {
        SessionOptions {
            lag: LagPolicy::new(Duration::from_millis(50)),
            capacity: Some(capacity.clone()),
            // Nothing decided: one frame per sample.
            params: DecisionParams {
                warmup: 1_000_000,
                ..model.model.options.decision
            },
            ..options(model)
        }
    }

    /// Samples of 1/240 s whose replies take 10 ms each to send: the queue grows by 5.8 ms a
    /// sample, so the session is warned once past 50 ms and closed with 1013 past 100 ms.
    #[tokio::test(start_paused = true)]
    async fn replies_that_fall_behind_are_warned_about_then_closed_with_1013() {
        let (model, samples) = model();
        let frames: Vec<Inbound> = samples
            .iter()
            .enumerate()
            .map(|(k, s)| {
                let s = SampleDoc {
                    t: k as f64 / 240.0,
                    ..s.clone()
                };
                Inbound::Text(serde_json::to_string(&s).expect("encode"))
            })
            .collect();
        assert!(frames.len() > 40, "{} samples", frames.len());
        let capacity = Arc::new(Capacity::default());
        let options = lag_options(&model, &capacity);
        let out = paced_session(
            model.clone(),
            options.clone(),
            frames.clone(),
            Duration::ZERO,
            Duration::from_millis(10),
        )
        .await;
        let messages = texts(&out);
        let replies: Vec<&serde_json::Value> = messages
            .iter()
            .filter(|m| m["type"] == "probabilities")
            .collect();
        assert!(replies.iter().all(|m| m["server_us"].is_u64()));
        let lagging: Vec<_> = messages.iter().filter(|m| m["type"] == "lagging").collect();
        assert_eq!(lagging.len(), 1, "{messages:?}");
        let lag_ms = lagging[0]["lag_ms"].as_f64().expect("lag_ms");
        assert!(lag_ms > 50.0 && lag_ms <= 56.0, "{lag_ms}");
        assert_eq!(lagging[0]["max_lag_ms"], 50.0);
        assert_eq!(lagging[0]["close_lag_ms"], 100.0);
        // The k-th sample (from 0) is 5.83 k ms late, plus the 10 ms of the warning from the
        // 11th on: warned at step 10 (52.5 ms), closed instead of answering step 17 (103 ms).
        assert!(matches!(
            out.last(),
            Some(Outbound::Close {
                code: close::OVERLOADED,
                ..
            })
        ));
        assert_eq!(replies.len(), 16, "{messages:?}");
        assert_eq!(lagging[0]["step"], 10);
        assert_eq!((capacity.open(), capacity.lagging()), (0, 0));

        // The same samples from a client that sends one every 20 ms (slower than their clock)
        // are always waited for: never late.
        let out = paced_session(
            model.clone(),
            options.clone(),
            frames[..40].to_vec(),
            Duration::from_millis(20),
            Duration::from_millis(10),
        )
        .await;
        let messages = texts(&out);
        assert_eq!(
            messages
                .iter()
                .filter(|m| m["type"] == "probabilities")
                .count(),
            40
        );
        assert!(messages.iter().all(|m| m["type"] != "lagging"));
        assert!(!out.iter().any(|o| matches!(o, Outbound::Close { .. })));

        // Sent at once, answered faster than their clock (1 ms a reply): never late either.
        let out = paced_session(
            model.clone(),
            options,
            frames[..40].to_vec(),
            Duration::ZERO,
            Duration::from_millis(1),
        )
        .await;
        let messages = texts(&out);
        assert!(messages.iter().all(|m| m["type"] != "lagging"));
        assert_eq!(
            messages
                .iter()
                .filter(|m| m["type"] == "probabilities")
                .count(),
            40
        );
    }

    /// The receive-to-send time of a batch's replies grows along the batch; only its newest
    /// sample's time counts for the lag, so a batch of old samples is not late.
    #[tokio::test(start_paused = true)]
    async fn a_batch_reports_its_server_time_and_is_not_late_for_its_old_samples() {
        let (model, samples) = model();
        let batch: Vec<SampleDoc> = samples[..30]
            .iter()
            .enumerate()
            .map(|(k, s)| SampleDoc {
                t: k as f64 / 240.0,
                ..s.clone()
            })
            .collect();
        let capacity = Arc::new(Capacity::default());
        let frames = vec![Inbound::Text(
            serde_json::json!({ "samples": batch }).to_string(),
        )];
        let out = paced_session(
            model.clone(),
            lag_options(&model, &capacity),
            frames,
            Duration::ZERO,
            Duration::from_millis(1),
        )
        .await;
        let messages = texts(&out);
        let server_us: Vec<u64> = messages
            .iter()
            .filter(|m| m["type"] == "probabilities")
            .map(|m| m["server_us"].as_u64().expect("server_us"))
            .collect();
        assert_eq!(server_us.len(), 30);
        // The replies are buffered and sent once the batch is handled; a frame's 1 ms send
        // runs when the next one is buffered, after that one is encoded (paused time: nothing
        // else counts).
        for (k, us) in server_us.iter().enumerate() {
            assert_eq!(*us, 1000 * k.saturating_sub(1) as u64, "{server_us:?}");
        }
        assert!(messages.iter().all(|m| m["type"] != "lagging"));
    }

    #[tokio::test(start_paused = true)]
    async fn a_nomination_that_stops_fitting_is_revoked_and_its_prediction_dropped() {
        let (model, _) = model();
        let doc = generate(&SynthOptions {
            seed: 5,
            conditions: 2,
            trajectories: 3,
            rate_hz: 60.0,
        });
        // Condition 0 up to half way, then condition 1 from half way on.
        let (a, b) = (
            &doc.conditions[0].trajectories[0].samples,
            &doc.conditions[1].trajectories[0].samples,
        );
        let (ka, kb) = (a.len() / 2, b.len() / 2);
        let shift = a[ka - 1].t + (b[1].t - b[0].t) - b[kb].t;
        let mut samples = a[..ka].to_vec();
        samples.extend(b[kb..].iter().map(|s| SampleDoc {
            t: s.t + shift,
            ..s.clone()
        }));
        let frames: Vec<Inbound> = samples
            .iter()
            .map(|s| Inbound::Text(serde_json::to_string(s).expect("encode")))
            .collect();
        let mut options = options(&model);
        options.params = DecisionParams {
            warmup: 5,
            window: 5,
            theta_nom: 0.6,
            rho_nom: 2.0,
            theta_elim: 0.0,
            rho_elim: 0.0,
            revoke_below: 0.3,
            ..options.params
        };
        let (_tx, rx) = watch::channel(false);
        let messages =
            texts(&session(model.clone(), options.clone(), frames.clone(), false, rx).await);
        let kinds: Vec<&str> = messages
            .iter()
            .filter_map(|m| m["type"].as_str())
            .filter(|k| *k == "nominated" || *k == "revoked")
            .collect();
        assert_eq!(kinds, ["nominated", "revoked", "nominated"], "{messages:?}");
        let event = |kind: &str, nth: usize| {
            messages
                .iter()
                .filter(|m| m["type"] == kind)
                .nth(nth)
                .expect("event")
                .clone()
        };
        let (first, revoked, second) = (
            event("nominated", 0),
            event("revoked", 0),
            event("nominated", 1),
        );
        assert_eq!(first["condition"], doc.conditions[0].label.as_str());
        assert_eq!(revoked["condition"], first["condition"]);
        assert_eq!(revoked["rule"], "revocation");
        assert_eq!(second["condition"], doc.conditions[1].label.as_str());
        // Every prediction sent belongs to the nomination in force when it arrives.
        let mut current = None;
        for m in &messages {
            match m["type"].as_str() {
                Some("nominated") => current = Some(m["condition"].clone()),
                Some("revoked") => current = None,
                Some("prediction") => assert_eq!(Some(m["condition"].clone()), current),
                _ => {}
            }
        }
        // The paper's rule (revoke_below 0): the first nomination stays.
        options.params.revoke_below = 0.0;
        let (_tx, rx) = watch::channel(false);
        let paper = texts(&session(model, options, frames, false, rx).await);
        assert_eq!(paper.iter().filter(|m| m["type"] == "revoked").count(), 0);
    }
}
