"""The pure conversions of examples/ros2_node.py (ROS quaternion order x, y, z, w and
stamps {sec, nanosec} to handover's [w, x, y, z] and seconds, and back), without rclpy;
and the node's conversions fed to a real session."""

from __future__ import annotations

import importlib.util
import sys
from types import SimpleNamespace as NS

import pytest
from conftest import EXAMPLES, trajectory

from handover_client import Client, Probabilities

spec = importlib.util.spec_from_file_location("ros2_node", EXAMPLES / "ros2_node.py")
assert spec and spec.loader
node = importlib.util.module_from_spec(spec)
spec.loader.exec_module(node)


def pose_stamped(sec: int, nanosec: int, position, wxyz) -> NS:
    w, x, y, z = wxyz
    return NS(
        header=NS(stamp=NS(sec=sec, nanosec=nanosec), frame_id="world"),
        pose=NS(position=NS(x=position[0], y=position[1], z=position[2]), orientation=NS(x=x, y=y, z=z, w=w)),
    )


def test_the_module_imports_without_rclpy() -> None:
    assert "rclpy" not in sys.modules


def test_quaternions_are_reordered_both_ways() -> None:
    ros = NS(x=0.1, y=0.2, z=0.3, w=0.9)
    assert node.ros_to_wxyz(ros) == [0.9, 0.1, 0.2, 0.3]
    assert node.wxyz_to_ros([0.9, 0.1, 0.2, 0.3]) == {"x": 0.1, "y": 0.2, "z": 0.3, "w": 0.9}


def test_stamps_become_exact_seconds_since_the_first_pose_and_back() -> None:
    origin = NS(sec=1_700_000_000, nanosec=999_000_000)
    later = NS(sec=1_700_000_001, nanosec=3_000_000)
    assert node.seconds_since(later, origin) == pytest.approx(0.004, abs=1e-12)
    assert node.stamp_after(origin, 0.004) == node.Stamp(1_700_000_001, 3_000_000)
    assert node.stamp_after(origin, 0.0) == node.Stamp(1_700_000_000, 999_000_000)
    # Nanoseconds carry into seconds, never reach 1e9.
    assert node.stamp_after(NS(sec=5, nanosec=999_999_999), 1e-9) == node.Stamp(6, 0)


def test_a_pose_stamped_becomes_a_sample() -> None:
    origin = NS(sec=10, nanosec=0)
    t, position, orientation = node.pose_stamped_to_sample(
        pose_stamped(10, 500_000_000, [0.2, -0.2, 0.9], [0.98, 0.13, 0.17, 0.0]), origin
    )
    assert (t, position, orientation) == (0.5, [0.2, -0.2, 0.9], [0.98, 0.13, 0.17, 0.0])


def test_a_prediction_becomes_path_entries_on_the_ros_clock() -> None:
    prediction = NS(poses=[NS(t=0.25, position=(1.0, 2.0, 3.0), orientation=(1.0, 0.0, 0.0, 0.0))])
    ((stamp, position, q),) = node.prediction_to_path(prediction, NS(sec=100, nanosec=900_000_000))
    assert stamp == node.Stamp(101, 150_000_000)
    assert position == [1.0, 2.0, 3.0] and q == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}


def test_converted_ros_poses_stream_to_a_nomination(server, train_json) -> None:
    """What the node does per pose, without ROS: PoseStamped-shaped messages (ROS order,
    absolute stamps) converted and sent; the prediction converted back to a path."""
    samples = trajectory(train_json, 1)
    origin_nanos = 1_700_000_000 * node.NANOS + 123_456_789
    messages = []
    for s in samples:
        sec, nanosec = divmod(origin_nanos + round(s["t"] * node.NANOS), node.NANOS)
        messages.append(pose_stamped(sec, nanosec, s["position"], s["orientation"]))
    origin = messages[0].header.stamp
    with Client(server.url) as client, client.stream("demo") as session:
        for m in messages:
            session.send(*node.pose_stamped_to_sample(m, origin))
            while not isinstance(session.recv(timeout=10), Probabilities):
                pass
        while session.latest.prediction is None:
            session.recv(timeout=10)
        assert session.latest.nominated == "b-u"
        path = node.prediction_to_path(session.latest.prediction, origin)
    assert len(path) == len(session.latest.prediction.poses) > 0
    first_stamp = path[0][0]
    assert node.stamp_nanos(first_stamp) > node.stamp_nanos(messages[0].header.stamp)
