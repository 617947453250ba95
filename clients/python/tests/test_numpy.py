"""numpy arrays as input (skipped where numpy is not installed: it is optional)."""

from __future__ import annotations

import pytest
from conftest import trajectory

from handover_client import Client, Probabilities

np = pytest.importorskip("numpy")


def arrays(samples: list[dict]):
    return (
        np.array([s["t"] for s in samples]),
        np.array([s["position"] for s in samples]),
        np.array([s["orientation"] for s in samples]),
    )


def test_numpy_arrays_upload_and_stream(server, train_json) -> None:
    conditions = {
        c["label"]: [
            dict(zip(("t", "position", "orientation"), arrays(tr["samples"]))) for tr in c["trajectories"][:2]
        ]
        for c in train_json["conditions"]
    }
    with Client(server.url) as client:
        stored = client.upload_trajectories(conditions, name="numpy")
        assert stored.trajectories == 6
        back = client.trajectory(stored.id, 2)
        expected = train_json["conditions"][1]["trajectories"][0]["samples"]
        assert back.condition == "b-u" and len(back.samples) == len(expected)
        assert np.allclose([s.position for s in back.samples], [s["position"] for s in expected])

        t, position, orientation = arrays(trajectory(train_json, 1)[:40])
        with client.stream("demo") as session:
            session.send(t[0], position[0], orientation[0])  # numpy scalars and rows
            session.send_batch(t=t[1:], position=position[1:], orientation=orientation[1:])
            steps = []
            while len(steps) < 40:
                m = session.recv(timeout=10)
                if isinstance(m, Probabilities):
                    steps.append(m.step)
            assert steps == list(range(1, 41))
        with pytest.raises(ValueError, match=r"orientation \[w, x, y, z\] must have 4 numbers"):
            client.upload_trajectories(
                {"a": [{"t": t, "position": position, "orientation": orientation[:, :3]}]}
            )
        result = client.predict("demo", list(zip(t, position, orientation)))
        assert result.state.step == 40
