"""A ROS 2 node that streams hand poses to handover and publishes what it anticipates.

NOT RUN HERE: ROS 2 (rclpy) cannot be installed on the machines this repository is built
and tested on, so this node has never been started by its tests. Its conversions between ROS
messages and handover's conventions (the functions above `main`) are pure Python and are
unit-tested without rclpy (clients/python/tests/test_ros2_node.py).

    pip install ./clients/python          # in the ROS 2 Python environment
    python3 examples/ros2_node.py --ros-args -p url:=http://127.0.0.1:8080 -p model:=demo

Subscribes:
    hand_pose   geometry_msgs/PoseStamped   the tracked hand, any rate (100-240 Hz typical)
    handover/reset  std_msgs/Empty          a new handover starts (also after `gap_s` without poses)
Publishes:
    handover/nominated       std_msgs/String        the nominated condition ("" when revoked or reset)
    handover/predicted_path  nav_msgs/Path          the rollout of the nominated condition's GP
    handover/final_pose      geometry_msgs/PoseStamped  the predicted final hand pose

Conventions converted explicitly: ROS quaternions are (x, y, z, w), handover's are
[w, x, y, z]; ROS stamps are {sec, nanosec}, handover's times are seconds (here relative to
the first pose of the trajectory, so they stay small and exact). Positions are metres in the
pose's frame, which the published messages keep.
"""

from __future__ import annotations

import threading
from typing import Any, NamedTuple

NANOS = 1_000_000_000


class Stamp(NamedTuple):
    """A ROS `builtin_interfaces/Time`: whole seconds and nanoseconds (0 <= nanosec < 1e9)."""

    sec: int
    nanosec: int


def stamp_nanos(stamp: Any) -> int:
    """A ROS stamp (anything with `sec` and `nanosec`) as integer nanoseconds."""
    return int(stamp.sec) * NANOS + int(stamp.nanosec)


def stamp_from_nanos(nanos: int) -> Stamp:
    sec, nanosec = divmod(int(nanos), NANOS)
    return Stamp(sec, nanosec)


def seconds_since(stamp: Any, origin: Any) -> float:
    """Seconds from `origin` to `stamp`, both ROS stamps, computed in integer nanoseconds."""
    return (stamp_nanos(stamp) - stamp_nanos(origin)) / NANOS


def stamp_after(origin: Any, seconds: float) -> Stamp:
    """The ROS stamp `seconds` after `origin`."""
    return stamp_from_nanos(stamp_nanos(origin) + round(seconds * NANOS))


def ros_to_wxyz(q: Any) -> list[float]:
    """A ROS quaternion (`x`, `y`, `z`, `w` fields) as handover's `[w, x, y, z]`."""
    return [float(q.w), float(q.x), float(q.y), float(q.z)]


def wxyz_to_ros(q: Any) -> dict[str, float]:
    """Handover's `[w, x, y, z]` as the fields of a ROS quaternion."""
    w, x, y, z = q
    return {"x": float(x), "y": float(y), "z": float(z), "w": float(w)}


def pose_stamped_to_sample(msg: Any, origin: Any) -> tuple[float, list[float], list[float]]:
    """A `geometry_msgs/PoseStamped` as handover's `(t, position, orientation)`, `t` in
    seconds since the stamp `origin` (the trajectory's first pose)."""
    p = msg.pose.position
    return (
        seconds_since(msg.header.stamp, origin),
        [float(p.x), float(p.y), float(p.z)],
        ros_to_wxyz(msg.pose.orientation),
    )


def prediction_to_path(prediction: Any, origin: Any) -> list[tuple[Stamp, list[float], dict[str, float]]]:
    """A handover `Prediction`'s poses as `nav_msgs/Path` entries: `(stamp, position, ROS
    quaternion fields)`, stamps back on the ROS clock."""
    return [
        (stamp_after(origin, pose.t), list(pose.position), wxyz_to_ros(pose.orientation))
        for pose in prediction.poses
    ]


def main(args: list[str] | None = None) -> None:
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Path
    from rclpy.node import Node
    from std_msgs.msg import Empty, String

    from handover_client import Client, Nominated, Prediction, Reset, Revoked

    class HandoverNode(Node):
        def __init__(self) -> None:
            super().__init__("handover")
            url = self.declare_parameter("url", "http://127.0.0.1:8080").value
            model = self.declare_parameter("model", "demo").value
            token = self.declare_parameter("token", "").value or None
            self.gap_ns = int(self.declare_parameter("gap_s", 1.0).value * NANOS)
            self.client = Client(url, token=token)
            self.session = self.client.stream(model, reconnect=True)
            self.origin: Any = None
            self.last: Any = None
            self.frame_id = ""
            self.lock = threading.Lock()
            self.nominated = self.create_publisher(String, "handover/nominated", 10)
            self.path = self.create_publisher(Path, "handover/predicted_path", 10)
            self.final = self.create_publisher(PoseStamped, "handover/final_pose", 10)
            self.create_subscription(PoseStamped, "hand_pose", self.on_pose, 100)
            self.create_subscription(Empty, "handover/reset", lambda _: self.reset(), 10)
            threading.Thread(target=self.read, daemon=True).start()

        def reset(self) -> None:
            with self.lock:
                self.origin = self.last = None
                self.session.reset()

        def on_pose(self, msg: PoseStamped) -> None:
            stamp = msg.header.stamp
            if self.last is not None and stamp_nanos(stamp) - stamp_nanos(self.last) > self.gap_ns:
                self.reset()
            with self.lock:
                if self.origin is None:
                    self.origin = stamp
                if self.last is not None and stamp_nanos(stamp) <= stamp_nanos(self.last):
                    return  # handover's times must increase within a trajectory
                self.last, self.frame_id = stamp, msg.header.frame_id
                self.session.send(*pose_stamped_to_sample(msg, self.origin))

        def read(self) -> None:
            for m in self.session:
                if isinstance(m, Nominated):
                    self.nominated.publish(String(data=m.condition))
                elif isinstance(m, (Revoked, Reset)):
                    self.nominated.publish(String(data=""))
                elif isinstance(m, Prediction) and self.origin is not None:
                    self.publish_prediction(m)

        def publish_prediction(self, prediction: Any) -> None:
            path = Path()
            path.header.frame_id = self.frame_id
            path.header.stamp = self.get_clock().now().to_msg()
            for stamp, position, q in prediction_to_path(prediction, self.origin):
                path.poses.append(self.pose_stamped(stamp, position, q))
            self.path.publish(path)
            final = prediction.final_pose
            self.final.publish(
                self.pose_stamped(
                    stamp_after(self.origin, final.t), list(final.position), wxyz_to_ros(final.orientation)
                )
            )

        def pose_stamped(self, stamp: Stamp, position: list[float], q: dict[str, float]) -> PoseStamped:
            pose = PoseStamped()
            pose.header.frame_id = self.frame_id
            pose.header.stamp.sec, pose.header.stamp.nanosec = stamp.sec, stamp.nanosec
            pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = position
            o = pose.pose.orientation
            o.x, o.y, o.z, o.w = q["x"], q["y"], q["z"], q["w"]
            return pose

    rclpy.init(args=args)
    node = HandoverNode()
    try:
        rclpy.spin(node)
    finally:
        node.session.close()
        node.client.close()
        node.destroy_node()
        rclpy.shutdown()


if __name__ == "__main__":
    main()
