"""Frames to typed messages, `StreamState`, and the resume bookkeeping, without a server
(the service does not send `revoked` yet: its handling is checked here on the documented
shape)."""

from __future__ import annotations

import json

from handover_client import (
    Closed,
    Error,
    Lagged,
    Lagging,
    Nominated,
    Probabilities,
    Revoked,
    StreamState,
    Unknown,
    parse_message,
)
from handover_client._protocol import Protocol, paced


def frame(**doc) -> str:
    return json.dumps(doc)


def test_revoked_clears_the_nomination_and_its_prediction() -> None:
    state = StreamState()
    state.update(
        parse_message(
            {
                "type": "probabilities",
                "step": 5,
                "t": 0.1,
                "probabilities": {"a": 0.9, "b": 0.1},
                "eliminated": [],
            }
        )
    )
    state.update(
        parse_message(
            {
                "type": "nominated",
                "condition": "a",
                "rule": "window_nomination",
                "step": 5,
                "t": 0.1,
                "phase": 0.3,
            }
        )
    )
    assert state.nominated == "a"
    revoked = parse_message(
        {"type": "revoked", "condition": "a", "step": 9, "t": 0.2, "rule": "window_nomination"}
    )
    assert revoked == Revoked("a", 9, 0.2, "window_nomination")
    state.update(revoked)
    assert state.nominated is None and state.prediction is None
    # A revocation of another condition changes nothing.
    state.update(
        parse_message(
            {"type": "nominated", "condition": "b", "rule": "absolute_nomination", "step": 10, "t": 0.3}
        )
    )
    state.update(Revoked("a", 11, 0.4, "x"))
    assert state.nominated == "b"


def test_unknown_and_misshapen_frames_are_kept_whole() -> None:
    future = parse_message({"type": "handed_over", "at": 1.5})
    assert future == Unknown("handed_over", {"type": "handed_over", "at": 1.5})
    broken = parse_message({"type": "nominated", "condition": "a"})
    assert isinstance(broken, Unknown) and broken.raw["condition"] == "a"
    assert parse_message({"type": "error", "code": "malformed-json", "message": "x"}) == Error(
        "malformed-json", "x"
    )
    assert parse_message({"type": "closed", "code": 4408, "reason": "idle"}) == Closed(4408, "idle")
    assert parse_message({"type": "lagged", "skipped": 3}) == Lagged(3)
    lagging = {"type": "lagging", "step": 9, "lag_ms": 104.5, "max_lag_ms": 100, "close_lag_ms": 200, "grace_s": 1}
    assert parse_message(lagging) == Lagging(9, 104.5, 100, 200, 1)
    reply = {"type": "probabilities", "step": 2, "t": 0.1, "probabilities": {"a": 1.0}, "eliminated": [], "server_us": 41}
    assert parse_message(reply).server_us == 41
    del reply["server_us"]
    assert parse_message(reply).server_us is None
    assert isinstance(Protocol(False).incoming("not json"), Unknown)


def test_resume_resends_the_trajectory_and_drops_replies_already_seen() -> None:
    p = Protocol(record=True)
    sample = lambda t: {"t": t, "position": [0.0, 0.0, 1.0], "orientation": [1.0, 0.0, 0.0, 0.0]}
    p.settings({"theta_nom": 0.8})
    p.batch([sample(i / 10) for i in range(5)], max_batch=2)
    for step in (1, 2, 3):
        assert p.incoming(
            frame(type="probabilities", step=step, t=step / 10, probabilities={"a": 1.0}, eliminated=[])
        )
    frames = p.resume_frames(max_batch=2, max_per_s=0)
    sent = [json.loads(f) for f, _ in frames]
    assert sent[0] == {"type": "settings", "decision": {"theta_nom": 0.8}}
    assert [len(f["samples"]) for f in sent[1:]] == [2, 2, 1]
    # The new session answers steps 1-5 again: 1-3 were delivered, 4-5 were not.
    delivered = [
        p.incoming(
            frame(type="probabilities", step=step, t=step / 10, probabilities={"a": 1.0}, eliminated=[])
        )
        for step in range(1, 6)
    ]
    assert [m.step for m in delivered if m is not None] == [4, 5]
    assert p.incoming(frame(type="nominated", condition="a", rule="last_remaining", step=2, t=0.2)) is None
    assert isinstance(
        p.incoming(frame(type="nominated", condition="a", rule="last_remaining", step=5, t=0.5)), Nominated
    )


def test_a_reset_not_yet_answered_starts_the_resumed_session_fresh() -> None:
    p = Protocol(record=True)
    p.sample({"t": 0.0, "position": [0, 0, 1], "orientation": [1, 0, 0, 0]})
    p.incoming(frame(type="probabilities", step=1, t=0.0, probabilities={"a": 1.0}, eliminated=[]))
    p.reset()
    p.sample({"t": 0.0, "position": [0, 0, 1], "orientation": [1, 0, 0, 0]})
    frames = p.resume_frames(max_batch=10, max_per_s=0)
    assert len(frames) == 1 and p.state.step == 0
    assert isinstance(
        p.incoming(frame(type="probabilities", step=1, t=0.0, probabilities={"a": 1.0}, eliminated=[])),
        Probabilities,
    )


def test_resume_is_paced_under_the_rate_limit() -> None:
    frames = [("x", 10)] * 5
    assert [w for w, _ in paced(frames, max_per_s=40)] == [0.0, 0.0, 1.1, 0.0, 1.1]
    assert all(w == 0 for w, _ in paced(frames, max_per_s=0))
