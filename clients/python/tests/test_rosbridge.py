"""The rosbridge endpoint with the real `roslibpy` client (2.x) over loopback, against a real
`handover serve`: poses published as `geometry_msgs/PoseStamped`, probabilities, events and
the predicted `nav_msgs/Path` received on the subscribed topics; bad messages answered with
`op: status` (read with a plain WebSocket client, as roslibpy has no status handler)."""

from __future__ import annotations

import json
import subprocess
import sys
import math
import threading
import time

import pytest
import roslibpy
from websockets.sync.client import connect

from conftest import REPO, free_port, trajectory

TOKEN = "rosbridge-test-token-0123456789"


def stamp(t: float) -> dict:
    sec = math.floor(t)
    return {"sec": sec, "nanosec": round((t - sec) * 1e9)}


def seconds(s: dict) -> float:
    return s["sec"] + s["nanosec"] * 1e-9


def pose_stamped(sample: dict) -> dict:
    w, x, y, z = sample["orientation"]
    px, py, pz = sample["position"]
    return {
        "header": {"stamp": stamp(sample["t"]), "frame_id": "world"},
        "pose": {
            "position": {"x": px, "y": py, "z": pz},
            "orientation": {"x": x, "y": y, "z": z, "w": w},
        },
    }


class Collected:
    def __init__(self) -> None:
        self.messages: list[dict] = []
        self.lock = threading.Lock()

    def __call__(self, message: dict) -> None:
        with self.lock:
            self.messages.append(message)

    def wait(self, count: int, timeout: float = 30) -> list[dict]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                if len(self.messages) >= count:
                    return list(self.messages)
            time.sleep(0.02)
        raise AssertionError(f"{len(self.messages)} messages, expected {count}")


def stream_trajectory(ros: roslibpy.Ros, samples: list[dict]) -> tuple[Collected, Collected, Collected]:
    probabilities, events, paths = Collected(), Collected(), Collected()
    roslibpy.Topic(ros, "/handover/demo/probabilities", "handover_msgs/Probabilities").subscribe(probabilities)
    roslibpy.Topic(ros, "/handover/demo/events", "handover_msgs/Event").subscribe(events)
    roslibpy.Topic(ros, "/handover/demo/prediction", "nav_msgs/Path").subscribe(paths)
    pose = roslibpy.Topic(ros, "/handover/demo/pose", "geometry_msgs/PoseStamped")
    pose.advertise()
    time.sleep(0.2)  # the subscriptions are sent before the first pose
    for sample in samples:
        pose.publish(roslibpy.Message(pose_stamped(sample)))
        time.sleep(1 / 400)  # a 400 Hz sensor, below the per-connection rate limit
    return probabilities, events, paths


def test_roslibpy_streams_a_trajectory_on_the_rosbridge_listener(start_server, train_json) -> None:
    port = free_port()
    start_server("--rosbridge-addr", f"127.0.0.1:{port}")
    ros = roslibpy.Ros(host="127.0.0.1", port=port)
    ros.run(timeout=10)
    try:
        samples = trajectory(train_json)
        probabilities, events, paths = stream_trajectory(ros, samples)
        got = probabilities.wait(len(samples))
        assert [m["step"] for m in got] == list(range(1, len(samples) + 1))
        for message, sample in zip(got, samples):
            assert abs(seconds(message["header"]["stamp"]) - sample["t"]) < 1e-6
            assert len(message["labels"]) == len(message["probabilities"])
            assert abs(sum(message["probabilities"]) - 1) < 1e-6
        nominated = [e for e in events.wait(1) if e["kind"] == "nominated"]
        label = train_json["conditions"][1]["label"]
        assert [e["condition"] for e in nominated] == [label]
        path = paths.wait(1)[0]
        assert path["poses"], path
        first = path["poses"][0]
        assert seconds(first["header"]["stamp"]) > seconds(path["header"]["stamp"])
        q = first["pose"]["orientation"]
        assert abs(math.sqrt(sum(q[k] ** 2 for k in "xyzw")) - 1) < 1e-6
    finally:
        ros.close()


def test_the_rosbridge_route_takes_the_servers_token(start_server, train_json) -> None:
    server = start_server("--api-token", TOKEN, "--auth-reads")
    url = f"ws://127.0.0.1:{server.port}/rosbridge"
    ros = roslibpy.Ros(host=url, headers={"Authorization": f"Bearer {TOKEN}"})
    ros.run(timeout=10)
    try:
        samples = trajectory(train_json)[:20]
        probabilities, _, _ = stream_trajectory(ros, samples)
        assert len(probabilities.wait(len(samples))) == len(samples)
    finally:
        ros.close()
    with pytest.raises(Exception):
        with connect(url, open_timeout=5):
            pass


def test_bad_messages_get_a_status_error_with_their_id(server, train_json) -> None:
    sample = trajectory(train_json)[0]
    with connect(f"ws://127.0.0.1:{server.port}/rosbridge", open_timeout=5) as ws:
        def ask(message: dict) -> dict:
            ws.send(json.dumps(message))
            return json.loads(ws.recv(timeout=10))

        reply = ask({"op": "subscribe", "id": "s1", "topic": "/handover/nope/events"})
        assert (reply["op"], reply["level"], reply["id"]) == ("status", "error", "s1")
        assert "nope" in reply["msg"]
        bad = pose_stamped(sample)
        bad["pose"]["orientation"] = [1, 0, 0, 0]
        reply = ask({"op": "publish", "id": "p1", "topic": "/handover/demo/pose", "msg": bad})
        assert (reply["op"], reply["id"]) == ("status", "p1")
        assert "pose.orientation" in reply["msg"]
        reply = ask({"op": "teleport", "id": "x"})
        assert (reply["op"], reply["id"]) == ("status", "x")
        # The connection goes on: a good pose is classified.
        ws.send(json.dumps({"op": "subscribe", "id": "s2", "topic": "/handover/demo/probabilities"}))
        ask_reply = ask({"op": "publish", "id": "p2", "topic": "/handover/demo/pose", "msg": pose_stamped(sample)})
        assert ask_reply["op"] == "publish" and ask_reply["msg"]["step"] == 1


def from_ros_block() -> str:
    readme = (REPO / "README.md").read_text()
    section = readme.split("## From ROS\n", 1)[1].split("\n## ", 1)[0]
    return section.split("```python\n", 1)[1].split("```", 1)[0]


def test_the_readme_ros_block_prints_what_it_documents(start_server) -> None:
    block = from_ros_block()
    expected = [
        line.strip().removeprefix("# => ") for line in block.splitlines() if line.strip().startswith("# => ")
    ]
    assert len(expected) == 2, "the block documents its output"
    assert "port=9090" in block
    port = free_port()
    start_server("--rosbridge-addr", f"127.0.0.1:{port}")
    run = subprocess.run(
        [sys.executable, "-c", block.replace("port=9090", f"port={port}")],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    assert run.stdout.splitlines() == expected
