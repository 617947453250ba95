//! The connection loop over an in-memory transport, with a small fitted model.

use std::convert::Infallible;
use std::sync::Mutex;

use futures_util::stream;
use serde_json::{Value, json};

use super::*;
use crate::dataset::synth::{SynthOptions, generate};
use crate::dataset::{SampleDoc, TrainingSet};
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

fn pose_msg(s: &SampleDoc) -> Value {
    let [w, x, y, z] = s.orientation;
    let stamp = messages::Stamp::from_seconds(s.t);
    json!({
        "header": {"stamp": stamp, "frame_id": "world"},
        "pose": {
            "position": {"x": s.position[0], "y": s.position[1], "z": s.position[2]},
            "orientation": {"x": x, "y": y, "z": z, "w": w},
        },
    })
}

fn publish(topic: &str, id: &str, msg: Value) -> Inbound {
    Inbound::Text(json!({"op": "publish", "id": id, "topic": topic, "msg": msg}).to_string())
}

/// Not sent: the test client waits 200 ms here (the replies to what it sent before come in).
fn pause() -> Inbound {
    Inbound::Text("pause".into())
}

fn op(value: Value) -> Inbound {
    Inbound::Text(value.to_string())
}

/// Runs a connection over `frames` on model `m`, then holds the connection open for
/// `hold`, and returns what it sent.
async fn connection(
    model: Arc<ReadyModel>,
    frames: Vec<Inbound>,
    hold: Duration,
    max_messages_per_s: u32,
) -> Vec<Outbound> {
    let sent = Arc::new(Mutex::new(Vec::new()));
    let sink = futures_util::sink::unfold(sent.clone(), |sent, o: Outbound| async move {
        sent.lock().expect("lock").push(o);
        Ok::<_, Infallible>(sent)
    });
    let incoming = stream::iter(frames)
        .filter_map(|f| async move {
            if f == pause() {
                tokio::time::sleep(Duration::from_millis(200)).await;
                return None;
            }
            Some(f)
        })
        .chain(stream::once(async move {
            tokio::time::sleep(hold).await;
            Inbound::Close
        }));
    let samples_total = AtomicU64::new(0);
    let bridge = Bridge {
        find_model: Box::new(move |id| {
            if id == "m" {
                Ok(model.clone())
            } else {
                Err(format!("no model {id:?}"))
            }
        }),
        idle_timeout: Duration::from_secs(5),
        refresh_steps: 10,
        max_messages_per_s,
        rollouts: Arc::new(tokio::sync::Semaphore::new(1)),
        samples_total: &samples_total,
    };
    let (_tx, rx) = watch::channel(false);
    run(Box::pin(incoming), Box::pin(sink), &bridge, rx).await;
    let guard = sent.lock().expect("lock");
    guard.clone()
}

fn texts(out: &[Outbound]) -> Vec<Value> {
    out.iter()
        .filter_map(|o| match o {
            Outbound::Text(t) => serde_json::from_str(t).ok(),
            Outbound::Close { .. } => None,
        })
        .collect()
}

fn on_topic<'a>(messages: &'a [Value], topic: &str) -> Vec<&'a Value> {
    messages
        .iter()
        .filter(|m| m["op"] == "publish" && m["topic"] == topic)
        .map(|m| &m["msg"])
        .collect()
}

#[test]
fn topics_name_a_model_and_a_kind() {
    assert_eq!(
        parse_topic("/handover/demo/pose"),
        Ok(("demo", TopicKind::Pose))
    );
    assert_eq!(
        parse_topic("/handover/demo/prediction"),
        Ok(("demo", TopicKind::Prediction))
    );
    for bad in [
        "/handover//pose",
        "/handover/a/b/pose",
        "/other/demo/pose",
        "/handover/demo/x",
    ] {
        assert!(parse_topic(bad).is_err(), "{bad}");
    }
    assert!(same_type(
        "geometry_msgs/msg/PoseStamped",
        "geometry_msgs/PoseStamped"
    ));
    assert!(!same_type(
        "geometry_msgs/Pose",
        "geometry_msgs/PoseStamped"
    ));
}

#[tokio::test]
async fn published_poses_come_back_on_the_subscribed_topics() {
    let (model, samples) = model();
    let mut frames = vec![
        op(
            json!({"op": "subscribe", "id": "s1", "topic": "/handover/m/probabilities",
                  "type": "handover_msgs/Probabilities"}),
        ),
        op(json!({"op": "subscribe", "id": "s2", "topic": "/handover/m/events"})),
        op(
            json!({"op": "subscribe", "id": "s3", "topic": "/handover/m/prediction",
                  "type": "nav_msgs/Path"}),
        ),
        op(
            json!({"op": "advertise", "id": "a1", "topic": "/handover/m/pose",
                  "type": "geometry_msgs/PoseStamped"}),
        ),
    ];
    frames.extend(
        samples
            .iter()
            .enumerate()
            .map(|(k, s)| publish("/handover/m/pose", &format!("p{k}"), pose_msg(s))),
    );
    let out = connection(model, frames, Duration::from_millis(500), 0).await;
    let messages = texts(&out);
    let errors: Vec<_> = messages.iter().filter(|m| m["op"] == "status").collect();
    assert!(errors.is_empty(), "{errors:?}");
    let probabilities = on_topic(&messages, "/handover/m/probabilities");
    assert_eq!(probabilities.len(), samples.len());
    for (k, (p, s)) in probabilities.iter().zip(&samples).enumerate() {
        assert_eq!(p["step"], k + 1);
        let stamp = &p["header"]["stamp"];
        let t = stamp["sec"].as_f64().expect("sec") + stamp["nanosec"].as_f64().expect("ns") * 1e-9;
        assert!((t - s.t).abs() < 1e-9, "step {k}: {t} vs {}", s.t);
        let total: f64 = p["probabilities"]
            .as_array()
            .expect("list")
            .iter()
            .filter_map(Value::as_f64)
            .sum();
        assert!((total - 1.0).abs() < 1e-6, "{p}");
    }
    let events = on_topic(&messages, "/handover/m/events");
    assert!(
        events.iter().any(|e| e["kind"] == "nominated"),
        "a recorded trajectory of the training set is nominated: {events:?}"
    );
    let paths = on_topic(&messages, "/handover/m/prediction");
    assert!(!paths.is_empty());
    let poses = paths[0]["poses"].as_array().expect("poses");
    assert!(!poses.is_empty());
    let q = &poses[0]["pose"]["orientation"];
    let norm: f64 = ["x", "y", "z", "w"]
        .iter()
        .map(|k| q[*k].as_f64().expect("component").powi(2))
        .sum();
    assert!((norm - 1.0).abs() < 1e-6, "{q}");
}

#[tokio::test]
async fn bad_messages_get_a_status_with_their_id_and_the_connection_goes_on() {
    let (model, samples) = model();
    let mut non_unit = pose_msg(&samples[1]);
    non_unit["pose"]["orientation"]["w"] = json!(3.0);
    let frames = vec![
        op(json!({"op": "subscribe", "id": "s1", "topic": "/handover/m/probabilities"})),
        Inbound::Text("{nope".into()),
        op(json!({"op": "jump", "id": "j"})),
        op(json!({"op": "subscribe", "id": "s2", "topic": "/handover/other/events"})),
        op(json!({"op": "subscribe", "id": "s3", "topic": "/handover/m/pose"})),
        op(
            json!({"op": "advertise", "id": "a1", "topic": "/handover/m/pose", "type": "std_msgs/String"}),
        ),
        publish("/handover/m/pose", "p0", pose_msg(&samples[0])),
        publish("/handover/m/pose", "p1", non_unit),
        publish("/handover/m/pose", "p2", json!({"header": {}, "pose": {}})),
        // Not after the last accepted pose.
        publish("/handover/m/pose", "p3", pose_msg(&samples[0])),
        publish("/handover/m/pose", "p4", pose_msg(&samples[1])),
    ];
    let out = connection(model, frames, Duration::from_millis(300), 0).await;
    let messages = texts(&out);
    let status: Vec<(Value, String)> = messages
        .iter()
        .filter(|m| m["op"] == "status")
        .map(|m| {
            assert_eq!(m["level"], "error");
            (m["id"].clone(), m["msg"].as_str().expect("msg").to_string())
        })
        .collect();
    let ids: Vec<&Value> = status.iter().map(|(id, _)| id).collect();
    assert_eq!(
        ids,
        [
            &Value::Null,
            &json!("j"),
            &json!("s2"),
            &json!("s3"),
            &json!("a1"),
            &json!("p1"),
            &json!("p2"),
            &json!("p3")
        ],
        "{status:?}"
    );
    assert!(status[2].1.contains("other"), "{}", status[2].1);
    assert!(status[5].1.contains("pose.orientation"), "{}", status[5].1);
    assert!(status[6].1.contains("header"), "{}", status[6].1);
    assert!(status[7].1.contains("header.stamp"), "{}", status[7].1);
    // The two good poses were classified.
    let steps: Vec<&Value> = on_topic(&messages, "/handover/m/probabilities")
        .iter()
        .map(|p| &p["step"])
        .collect();
    assert_eq!(steps, [&json!(1), &json!(2)]);
}

#[tokio::test]
async fn unsubscribed_topics_go_quiet_and_a_reset_starts_a_new_trajectory() {
    let (model, samples) = model();
    let frames = vec![
        op(json!({"op": "subscribe", "id": "s1", "topic": "/handover/m/probabilities"})),
        publish("/handover/m/pose", "p0", pose_msg(&samples[0])),
        publish("/handover/m/pose", "p1", pose_msg(&samples[1])),
        publish("/handover/m/reset", "r", json!({})),
        publish("/handover/m/pose", "p2", pose_msg(&samples[0])),
        // Replies in flight when a topic is unsubscribed are dropped.
        pause(),
        op(json!({"op": "unsubscribe", "id": "s1", "topic": "/handover/m/probabilities"})),
        publish("/handover/m/pose", "p3", pose_msg(&samples[1])),
    ];
    let out = connection(model, frames, Duration::from_millis(300), 0).await;
    let messages = texts(&out);
    assert!(
        !messages.iter().any(|m| m["op"] == "status"),
        "{messages:?}"
    );
    let steps: Vec<&Value> = on_topic(&messages, "/handover/m/probabilities")
        .iter()
        .map(|p| &p["step"])
        .collect();
    // The pose after the reset is step 1 again; the one after unsubscribing is not sent.
    assert_eq!(steps, [&json!(1), &json!(2), &json!(1)]);
}

#[tokio::test]
async fn limits_close_or_refuse() {
    let (model, samples) = model();
    let frames: Vec<Inbound> = samples[..30]
        .iter()
        .enumerate()
        .map(|(k, s)| publish("/handover/m/pose", &format!("p{k}"), pose_msg(s)))
        .collect();
    let out = connection(model.clone(), frames, Duration::from_millis(300), 20).await;
    assert!(
        matches!(
            out.last(),
            Some(Outbound::Close {
                code: close::RATE_LIMITED,
                ..
            })
        ),
        "{:?}",
        out.last()
    );

    let frames: Vec<Inbound> = (0..=MAX_TOPICS)
        .map(|k| {
            let kind = ["probabilities", "events", "prediction"][k % 3];
            op(json!({"op": "subscribe", "id": format!("s{k}"), "topic": format!("/handover/m/{kind}")}))
        })
        .chain([op(json!({"op": "subscribe", "id": "x", "topic": "/handover/nope/events"}))])
        .collect();
    let out = connection(model.clone(), frames, Duration::from_millis(50), 0).await;
    // Three topics held however often they are subscribed; the unknown model is refused.
    let status: Vec<_> = texts(&out)
        .into_iter()
        .filter(|m| m["op"] == "status")
        .collect();
    assert_eq!(status.len(), 1, "{status:?}");
    assert_eq!(status[0]["id"], "x");
}

#[tokio::test(start_paused = true)]
async fn an_idle_connection_closes_with_4408_and_binary_with_1003() {
    let (model, _) = model();
    let out = connection(model.clone(), vec![], Duration::from_secs(60), 0).await;
    assert!(matches!(
        out.last(),
        Some(Outbound::Close {
            code: close::IDLE,
            ..
        })
    ));
    let out = connection(model, vec![Inbound::Binary], Duration::from_secs(1), 0).await;
    assert!(matches!(
        out.last(),
        Some(Outbound::Close {
            code: close::UNSUPPORTED_DATA,
            ..
        })
    ));
}
