//! ROS message shapes as rosbridge carries them (JSON), and their conversion to and from this
//! service's conventions (SPEC 1: `t` in seconds, orientation `[w, x, y, z]`).
//!
//! ROS orders quaternions `x, y, z, w` and stamps time as integer `{sec, nanosec}` (ROS 2,
//! `builtin_interfaces/Time`; ROS 1's `{secs, nsecs}` is accepted on input too). Both are
//! converted here and nowhere else.

use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use crate::dataset::SampleDoc;
use crate::session::TimedPose;

/// A ROS time stamp. `nanosec` is in `[0, 1e9)`; negative times have a negative `sec`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Stamp {
    pub sec: i64,
    pub nanosec: u32,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct StampDoc {
    #[serde(alias = "secs")]
    sec: i64,
    #[serde(alias = "nsecs")]
    nanosec: u64,
}

impl Stamp {
    /// The stamp nearest to `t` seconds (rounded to the nanosecond).
    pub fn from_seconds(t: f64) -> Self {
        let mut sec = t.floor();
        let mut nanosec = ((t - sec) * 1e9).round();
        if nanosec >= 1e9 {
            sec += 1.0;
            nanosec -= 1e9;
        }
        // Times are validated to |t| <= 1e10 s: both casts are exact in range.
        Self {
            sec: sec as i64,
            nanosec: nanosec as u32,
        }
    }

    pub fn seconds(self) -> f64 {
        self.sec as f64 + f64::from(self.nanosec) * 1e-9
    }
}

/// A pose orientation from ROS `{x, y, z, w}` to this service's `[w, x, y, z]`.
pub fn orientation_from_ros(q: &Quaternion) -> [f64; 4] {
    [q.w, q.x, q.y, q.z]
}

/// A `[w, x, y, z]` orientation to ROS `{x, y, z, w}`.
pub fn orientation_to_ros(q: [f64; 4]) -> Quaternion {
    Quaternion {
        x: q[1],
        y: q[2],
        z: q[3],
        w: q[0],
    }
}

/// `geometry_msgs/Quaternion`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

/// `geometry_msgs/Point`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Point {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PoseDoc {
    position: Point,
    orientation: Quaternion,
}

#[derive(Deserialize)]
struct HeaderDoc {
    stamp: StampDoc,
    // `frame_id` and ROS 1's `seq` are carried but not used.
    #[serde(default, rename = "frame_id")]
    _frame_id: Option<String>,
    #[serde(default, rename = "seq")]
    _seq: Option<u64>,
}

/// `geometry_msgs/PoseStamped`.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PoseStampedDoc {
    header: HeaderDoc,
    pose: PoseDoc,
}

/// A `geometry_msgs/PoseStamped` message as a sample: `t` from the header stamp, the
/// orientation reordered. The error names the offending field (`header.stamp.nanosec`, ...).
pub fn sample_from_pose_stamped(msg: &Value) -> Result<SampleDoc, String> {
    // serde would take `[x, y, z, w]` for a struct: ROS messages carry objects, and a list
    // in w, x, y, z order must not be read as x, y, z, w.
    if let Some(path) = first_list(msg, String::new()) {
        return Err(format!(
            "not a geometry_msgs/PoseStamped at {path}: a list where an object with named fields belongs"
        ));
    }
    let doc: PoseStampedDoc = serde_path_to_error::deserialize(msg).map_err(|e| {
        format!(
            "not a geometry_msgs/PoseStamped at {}: {}",
            e.path(),
            e.inner()
        )
    })?;
    let stamp = doc.header.stamp;
    let nanosec = u32::try_from(stamp.nanosec)
        .ok()
        .filter(|&n| n < 1_000_000_000)
        .ok_or_else(|| {
            format!(
                "header.stamp.nanosec is {}; it is in [0, 1e9)",
                stamp.nanosec
            )
        })?;
    let t = Stamp {
        sec: stamp.sec,
        nanosec,
    }
    .seconds();
    let p = doc.pose.position;
    Ok(SampleDoc {
        t,
        position: [p.x, p.y, p.z],
        orientation: orientation_from_ros(&doc.pose.orientation),
    })
}

/// The path of the first list in `value`.
fn first_list(value: &Value, path: String) -> Option<String> {
    match value {
        Value::Array(_) => Some(if path.is_empty() { ".".into() } else { path }),
        Value::Object(fields) => fields.iter().find_map(|(k, v)| {
            let path = if path.is_empty() {
                k.clone()
            } else {
                format!("{path}.{k}")
            };
            first_list(v, path)
        }),
        _ => None,
    }
}

fn header(t: f64, frame_id: &str) -> Value {
    json!({ "stamp": Stamp::from_seconds(t), "frame_id": frame_id })
}

/// `geometry_msgs/PoseStamped` of a pose at `t`.
pub fn pose_stamped(pose: &TimedPose, frame_id: &str) -> Value {
    let [x, y, z] = pose.position;
    json!({
        "header": header(pose.t, frame_id),
        "pose": {
            "position": Point { x, y, z },
            "orientation": orientation_to_ros(pose.orientation),
        },
    })
}

/// `handover_msgs/Probabilities` from a session's `probabilities` frame: parallel `labels`
/// and `probabilities` of the active conditions (ROS messages have no maps), the eliminated
/// labels, the step, and the sample's stamp.
pub fn probabilities(frame: &Value, frame_id: &str) -> Option<Value> {
    let t = frame.get("t")?.as_f64()?;
    let (labels, probabilities): (Vec<_>, Vec<_>) = frame
        .get("probabilities")?
        .as_object()?
        .iter()
        .map(|(l, p)| (l.clone(), p.clone()))
        .unzip();
    Some(json!({
        "header": header(t, frame_id),
        "step": frame.get("step")?,
        "labels": labels,
        "probabilities": probabilities,
        "eliminated": frame.get("eliminated")?,
    }))
}

/// `handover_msgs/Event` from an `eliminated` / `nominated` frame: the frame's fields, `type`
/// renamed `kind` (a ROS field cannot be called `type`), and a header stamped at the event.
pub fn event(frame: &Value, frame_id: &str) -> Option<Value> {
    let mut fields = frame.as_object()?.clone();
    let kind = fields.remove("type")?;
    let t = fields.get("t")?.as_f64()?;
    fields.insert("kind".into(), kind);
    fields.insert("header".into(), header(t, frame_id));
    Some(Value::Object(fields))
}

/// `nav_msgs/Path` from a `prediction` frame: the rollout's poses, each a stamped pose.
pub fn path(frame: &Value, frame_id: &str) -> Option<Value> {
    let from_t = frame.get("from_t")?.as_f64()?;
    let poses: Vec<TimedPose> = serde_json::from_value(frame.get("poses")?.clone()).ok()?;
    let poses: Vec<Value> = poses.iter().map(|p| pose_stamped(p, frame_id)).collect();
    Some(json!({ "header": header(from_t, frame_id), "poses": poses }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stamps_round_trip_and_keep_nanosec_in_range() {
        assert_eq!(
            Stamp::from_seconds(1.5),
            Stamp {
                sec: 1,
                nanosec: 500_000_000
            }
        );
        assert_eq!(
            Stamp::from_seconds(-0.25),
            Stamp {
                sec: -1,
                nanosec: 750_000_000
            }
        );
        // Rounds up into the next second rather than to nanosec = 1e9.
        assert_eq!(
            Stamp::from_seconds(2.999_999_999_9),
            Stamp { sec: 3, nanosec: 0 }
        );
        for t in [
            0.0,
            0.004_166_666,
            12.345_678_9,
            -3.000_000_001,
            1.7e9 + 0.125,
        ] {
            let back = Stamp::from_seconds(t).seconds();
            assert!((back - t).abs() < 1e-9 * t.abs().max(1.0), "{t} -> {back}");
        }
    }

    #[test]
    #[allow(clippy::float_cmp)] // Reordering copies: the values are exact.
    fn ros_quaternions_are_reordered_both_ways() {
        let q = Quaternion {
            x: 0.1,
            y: 0.2,
            z: 0.3,
            w: 0.9,
        };
        assert_eq!(orientation_from_ros(&q), [0.9, 0.1, 0.2, 0.3]);
        assert_eq!(orientation_to_ros([0.9, 0.1, 0.2, 0.3]), q);
    }

    #[test]
    #[allow(clippy::float_cmp)] // Reordering copies: the values are exact.
    fn a_pose_stamped_becomes_a_sample_and_back() {
        let msg = json!({
            "header": {"stamp": {"sec": 3, "nanosec": 250_000_000}, "frame_id": "world"},
            "pose": {
                "position": {"x": 0.1, "y": -0.2, "z": 1.0},
                "orientation": {"x": 0.0, "y": 0.0, "z": 0.6, "w": 0.8},
            },
        });
        let sample = sample_from_pose_stamped(&msg).expect("valid");
        assert!((sample.t - 3.25).abs() < 1e-12);
        assert_eq!(sample.position, [0.1, -0.2, 1.0]);
        assert_eq!(sample.orientation, [0.8, 0.0, 0.0, 0.6]);
        let back = pose_stamped(
            &TimedPose {
                t: sample.t,
                position: sample.position,
                orientation: sample.orientation,
            },
            "world",
        );
        assert_eq!(back, msg);
        // ROS 1 stamps.
        let ros1 = json!({
            "header": {"seq": 7, "stamp": {"secs": 3, "nsecs": 0}, "frame_id": ""},
            "pose": msg["pose"],
        });
        assert!((sample_from_pose_stamped(&ros1).expect("valid").t - 3.0).abs() < 1e-12);
    }

    #[test]
    fn bad_pose_messages_name_the_field() {
        let mut msg = json!({
            "header": {"stamp": {"sec": 3, "nanosec": 1_000_000_000}},
            "pose": {
                "position": {"x": 0.1, "y": -0.2, "z": 1.0},
                "orientation": {"x": 0.0, "y": 0.0, "z": 0.6, "w": 0.8},
            },
        });
        let e = sample_from_pose_stamped(&msg).unwrap_err();
        assert!(e.contains("header.stamp.nanosec"), "{e}");
        msg["header"]["stamp"]["nanosec"] = json!(0);
        msg["pose"]["orientation"] = json!([0.8, 0.0, 0.0, 0.6]);
        let e = sample_from_pose_stamped(&msg).unwrap_err();
        assert!(e.contains("pose.orientation"), "{e}");
        msg["pose"]["orientation"] = json!({"x": 0.0, "y": 0.0, "z": 0.6});
        let e = sample_from_pose_stamped(&msg).unwrap_err();
        assert!(e.contains("pose.orientation") && e.contains('w'), "{e}");
    }

    #[test]
    fn session_frames_become_ros_messages() {
        let frame = json!({
            "type": "probabilities", "step": 4, "t": 0.5,
            "probabilities": {"a": 0.25, "c": 0.75}, "eliminated": ["b"],
        });
        assert_eq!(
            probabilities(&frame, "").expect("shape"),
            json!({
                "header": {"stamp": {"sec": 0, "nanosec": 500_000_000}, "frame_id": ""},
                "step": 4, "labels": ["a", "c"], "probabilities": [0.25, 0.75],
                "eliminated": ["b"],
            })
        );
        let nominated = json!({
            "type": "nominated", "condition": "a", "rule": "threshold", "step": 9,
            "t": 1.25, "phase": 0.3,
        });
        let e = event(&nominated, "").expect("shape");
        assert_eq!(e["kind"], "nominated");
        assert!(e.get("type").is_none());
        assert_eq!(
            e["header"]["stamp"],
            json!({"sec": 1, "nanosec": 250_000_000})
        );
        let prediction = json!({
            "type": "prediction", "from_t": 1.0, "condition": "a",
            "poses": [{"t": 1.5, "position": [1.0, 2.0, 3.0], "orientation": [1.0, 0.0, 0.0, 0.0]}],
        });
        let p = path(&prediction, "world").expect("shape");
        assert_eq!(p["header"]["stamp"], json!({"sec": 1, "nanosec": 0}));
        assert_eq!(
            p["poses"][0]["pose"]["orientation"],
            json!({"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0})
        );
        assert_eq!(p["poses"][0]["header"]["stamp"]["nanosec"], 500_000_000);
    }
}
