//! The WebSocket protocol of `GET /v1/models/{id}/stream`: JSON text frames both ways.
//!
//! Client to server:
//! - one sample `{"t": 0.0, "position": [x, y, z], "orientation": [w, x, y, z]}` (metres,
//!   seconds, unit quaternion; `"type": "sample"` may be given),
//! - a batch `{"samples": [sample, ...]}` (at most [`MAX_BATCH`]),
//! - `{"type": "reset"}`: a new trajectory on the same model,
//! - `{"type": "settings", "decision": {...}, "reply_every": k}`: decision-rule overrides
//!   and how often to answer (`probabilities` for every k-th sample, and for every sample
//!   that causes an event), before the first sample of a trajectory.
//!
//! Server to client, each with `"type"`: `session` (once, on open), `probabilities` (one
//! per accepted sample, or per `reply_every`-th and eventful one, with the server's
//! receive-to-send time `server_us`),
//! `eliminated` / `nominated` events, `prediction` (after nomination and on refresh), `reset`
//! and `settings` (acknowledgements), `error`, and `lagging` when the replies fall behind
//! ([`super::overload`]).
//! Watchers of a session ([`super::live`]) get the same frames plus `sample` and `closed`.
//! A bad message gets an `error` frame and the session goes on; only protocol violations close
//! it, with one of the close codes below.

use serde::{Deserialize, Serialize, Serializer};

use crate::classify::{DecisionOverrides, DecisionParams};
use crate::dataset::SampleDoc;

/// Most samples in one batch message.
pub const MAX_BATCH: usize = 1_000;
/// Largest `reply_every`.
pub const MAX_REPLY_EVERY: usize = 1_000;
/// Largest message accepted, bytes (a full batch is about 120 kB).
pub const MAX_MESSAGE_BYTES: usize = 1 << 20;

/// Close codes (RFC 6455 section 7.4; 4000-4999 are this application's).
pub mod close {
    /// The client closed, or the server is done.
    pub const NORMAL: u16 = 1000;
    /// The server is shutting down.
    pub const GOING_AWAY: u16 = 1001;
    /// A binary frame: the protocol is JSON text.
    pub const UNSUPPORTED_DATA: u16 = 1003;
    /// A message larger than [`super::MAX_MESSAGE_BYTES`].
    pub const TOO_BIG: u16 = 1009;
    /// Internal error.
    pub const INTERNAL: u16 = 1011;
    /// No message for the session's idle timeout.
    pub const IDLE: u16 = 4408;
    /// The session's message rate limit was exceeded.
    pub const RATE_LIMITED: u16 = 4429;
    /// "Try again later": the session's replies fell too far behind its samples
    /// ([`crate::session::overload`]); a new session may be refused with 503 for a while.
    pub const OVERLOADED: u16 = 1013;
}

/// One client frame, before it is told apart (every field optional, nothing unknown).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClientFrame {
    #[serde(rename = "type")]
    pub kind: Option<String>,
    pub t: Option<f64>,
    pub position: Option<[f64; 3]>,
    pub orientation: Option<[f64; 4]>,
    pub samples: Option<Vec<SampleDoc>>,
    pub decision: Option<DecisionOverrides>,
    pub reply_every: Option<usize>,
}

/// What a client frame asks for.
#[derive(Debug)]
pub enum ClientMessage {
    Sample(SampleDoc),
    Batch(Vec<SampleDoc>),
    Reset,
    Settings {
        decision: DecisionOverrides,
        reply_every: Option<usize>,
    },
}

/// Why a client frame was refused (the session goes on).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameError {
    pub code: &'static str,
    pub message: String,
}

fn frame_error(code: &'static str, message: impl Into<String>) -> FrameError {
    FrameError {
        code,
        message: message.into(),
    }
}

/// Parses one text frame.
pub fn parse(text: &str) -> Result<ClientMessage, FrameError> {
    let frame: ClientFrame = serde_json::from_str(text)
        .map_err(|e| frame_error("malformed-json", format!("not a protocol message: {e}")))?;
    let has_sample_fields =
        frame.t.is_some() || frame.position.is_some() || frame.orientation.is_some();
    let has_settings_fields = frame.decision.is_some() || frame.reply_every.is_some();
    let sample = |frame: ClientFrame| match (frame.t, frame.position, frame.orientation) {
        (Some(t), Some(position), Some(orientation)) => Ok(ClientMessage::Sample(SampleDoc {
            t,
            position,
            orientation,
        })),
        _ => Err(frame_error(
            "invalid-message",
            "a sample needs \"t\", \"position\" and \"orientation\"",
        )),
    };
    match frame.kind.as_deref() {
        None | Some("sample") if frame.samples.is_none() && !has_settings_fields => sample(frame),
        None | Some("batch")
            if frame.samples.is_some() && !has_sample_fields && !has_settings_fields =>
        {
            let samples = frame.samples.unwrap_or_default();
            if samples.len() > MAX_BATCH {
                return Err(frame_error(
                    "batch-too-large",
                    format!(
                        "a batch has at most {MAX_BATCH} samples, this one {}",
                        samples.len()
                    ),
                ));
            }
            Ok(ClientMessage::Batch(samples))
        }
        Some("reset") if frame.samples.is_none() && !has_sample_fields && !has_settings_fields => {
            Ok(ClientMessage::Reset)
        }
        Some("settings") if frame.samples.is_none() && !has_sample_fields => {
            Ok(ClientMessage::Settings {
                decision: frame.decision.unwrap_or_default(),
                reply_every: frame.reply_every,
            })
        }
        Some(kind @ ("sample" | "batch" | "reset" | "settings")) => Err(frame_error(
            "invalid-message",
            format!("fields that do not belong to a {kind:?} message"),
        )),
        None => Err(frame_error(
            "invalid-message",
            "a message is a sample, {\"samples\": [...]}, or has a \"type\"",
        )),
        Some(other) => Err(frame_error(
            "unknown-type",
            format!("unknown message type {other:?} (sample, batch, reset, settings)"),
        )),
    }
}

/// `{"type": "probabilities", ...}`, serialised from the session's buffers.
#[derive(Debug)]
pub struct Probabilities<'a> {
    pub step: usize,
    pub t: f64,
    pub labels: &'a [String],
    pub probabilities: &'a [f64],
    pub active: &'a [bool],
    /// Microseconds from receiving the sample's message to encoding this reply.
    pub server_us: u64,
}

impl Serialize for Probabilities<'_> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::{SerializeMap, SerializeStruct};
        struct Active<'b>(&'b Probabilities<'b>, bool);
        impl Serialize for Active<'_> {
            fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                let p = self.0;
                if self.1 {
                    let mut map = s.serialize_map(None)?;
                    for ((label, prob), _) in p
                        .labels
                        .iter()
                        .zip(p.probabilities)
                        .zip(p.active)
                        .filter(|(_, a)| **a)
                    {
                        map.serialize_entry(label, prob)?;
                    }
                    map.end()
                } else {
                    s.collect_seq(
                        p.labels
                            .iter()
                            .zip(p.active)
                            .filter(|(_, a)| !**a)
                            .map(|(l, _)| l),
                    )
                }
            }
        }
        let mut st = s.serialize_struct("Probabilities", 6)?;
        st.serialize_field("type", "probabilities")?;
        st.serialize_field("step", &self.step)?;
        st.serialize_field("t", &self.t)?;
        st.serialize_field("probabilities", &Active(self, true))?;
        st.serialize_field("eliminated", &Active(self, false))?;
        st.serialize_field("server_us", &self.server_us)?;
        st.end()
    }
}

/// `{"type": "lagging", ...}`: the replies are late; past `close_lag_ms`, or still late
/// `grace_s` after this, the session is closed with [`close::OVERLOADED`].
#[derive(Debug, Serialize)]
pub struct Lagging {
    #[serde(rename = "type")]
    pub kind: &'static str,
    /// The step of the reply that was late.
    pub step: usize,
    pub lag_ms: f64,
    pub max_lag_ms: f64,
    pub close_lag_ms: f64,
    pub grace_s: f64,
}

/// `{"type": "error", ...}`.
#[derive(Debug, Serialize)]
pub struct ErrorFrame<'a> {
    #[serde(rename = "type")]
    pub kind: &'static str,
    pub code: &'a str,
    pub message: &'a str,
    /// The step the refused sample would have had; absent for other messages.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub step: Option<usize>,
    /// The sample's offending field (`"t"`, `"orientation"`, ...), for sample errors.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub field: Option<&'a str>,
}

/// `{"type": "session", ...}`, sent once when the session opens.
#[derive(Debug, Serialize)]
pub struct Hello<'a> {
    #[serde(rename = "type")]
    pub kind: &'static str,
    pub model: &'a str,
    /// Id in `GET /v1/sessions`, to watch this session from elsewhere.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub session_id: Option<&'a str>,
    pub conditions: &'a [String],
    pub decision: &'a DecisionParams,
    pub max_batch: usize,
    pub max_message_bytes: usize,
    pub idle_timeout_s: f64,
    /// Samples (or other messages) per second past which the session closes with 4429; 0:
    /// no limit. A replaying client paces itself below it.
    pub max_messages_per_s: u32,
    pub prediction_refresh_steps: usize,
    /// `probabilities` are sent for every this many samples (and every sample with an event).
    pub reply_every: usize,
    /// Reply lag past which the session is warned (`lagging`), milliseconds; 0: no bound.
    pub max_reply_lag_ms: f64,
}

/// `{"type": "reset" | "settings", ...}` acknowledgements.
#[derive(Debug, Serialize)]
pub struct Ack<'a> {
    #[serde(rename = "type")]
    pub kind: &'static str,
    pub decision: &'a DecisionParams,
    pub reply_every: usize,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_are_told_apart() {
        let s = r#"{"t": 0.5, "position": [0, 0, 1], "orientation": [1, 0, 0, 0]}"#;
        assert!(matches!(parse(s), Ok(ClientMessage::Sample(x)) if (x.t - 0.5).abs() < 1e-12));
        let s =
            r#"{"type": "sample", "t": 0.5, "position": [0, 0, 1], "orientation": [1, 0, 0, 0]}"#;
        assert!(matches!(parse(s), Ok(ClientMessage::Sample(_))));
        let b = r#"{"samples": [{"t": 0, "position": [0, 0, 1], "orientation": [1, 0, 0, 0]}]}"#;
        assert!(matches!(parse(b), Ok(ClientMessage::Batch(v)) if v.len() == 1));
        assert!(matches!(
            parse(r#"{"type": "reset"}"#),
            Ok(ClientMessage::Reset)
        ));
        let set = r#"{"type": "settings", "decision": {"theta_nom": 0.8}}"#;
        assert!(
            matches!(parse(set), Ok(ClientMessage::Settings { decision, reply_every: None }) if decision.theta_nom == Some(0.8))
        );
        let every = r#"{"type": "settings", "reply_every": 4}"#;
        assert!(matches!(
            parse(every),
            Ok(ClientMessage::Settings {
                reply_every: Some(4),
                ..
            })
        ));
    }

    #[test]
    fn bad_frames_name_their_problem() {
        let code = |s: &str| parse(s).map(|_| ()).unwrap_err().code;
        assert_eq!(code("{"), "malformed-json");
        assert_eq!(code("[1, 2]"), "malformed-json");
        assert_eq!(
            code(r#"{"t": 1, "position": [0, 0, 1]}"#),
            "invalid-message"
        );
        assert_eq!(
            code(r#"{"t": "x", "position": [0, 0, 1], "orientation": [1, 0, 0, 0]}"#),
            "malformed-json"
        );
        assert_eq!(code(r#"{"type": "jump"}"#), "unknown-type");
        assert_eq!(code(r#"{"type": "reset", "t": 1}"#), "invalid-message");
        assert_eq!(
            code(r#"{"type": "reset", "reply_every": 2}"#),
            "invalid-message"
        );
        assert_eq!(
            code(
                r#"{"t": 1, "position": [0, 0, 1], "orientation": [1, 0, 0, 0], "reply_every": 2}"#
            ),
            "invalid-message"
        );
        assert_eq!(
            code(r#"{"type": "settings", "reply_every": -1}"#),
            "malformed-json"
        );
        assert_eq!(code(r#"{"colour": "red"}"#), "malformed-json");
        assert_eq!(code("{}"), "invalid-message");
        let many = format!(
            r#"{{"samples": [{}]}}"#,
            vec![r#"{"t": 0, "position": [0, 0, 1], "orientation": [1, 0, 0, 0]}"#; MAX_BATCH + 1]
                .join(",")
        );
        assert_eq!(code(&many), "batch-too-large");
    }

    #[test]
    fn probabilities_list_active_and_eliminated_conditions() {
        let labels = ["a".to_string(), "b".to_string(), "c".to_string()];
        let p = Probabilities {
            step: 3,
            t: 0.25,
            labels: &labels,
            probabilities: &[0.25, 0.0, 0.75],
            active: &[true, false, true],
            server_us: 17,
        };
        assert_eq!(
            serde_json::to_string(&p).expect("encode"),
            r#"{"type":"probabilities","step":3,"t":0.25,"probabilities":{"a":0.25,"c":0.75},"eliminated":["b"],"server_us":17}"#
        );
    }
}
