"""Streaming sessions and watchers (blocking API) against a real server: a nomination on the
demo model, `latest`, batches, reset and settings, errors, close codes and reconnect."""

from __future__ import annotations

import threading
import time

import pytest
from conftest import trajectory

from handover_client import (
    ApiError,
    Client,
    Closed,
    ConnectionLost,
    Eliminated,
    Error,
    IdleTimeout,
    InternalServerError,
    MessageTooBig,
    Nominated,
    ObservedSample,
    Prediction,
    Probabilities,
    RateLimited,
    Reset,
    ServerOverloaded,
    ServerShuttingDown,
    Session,
    SettingsApplied,
    StreamClosed,
    UnsupportedData,
    Watching,
)


def send_in_background(session, samples, pace_s: float = 0.0) -> threading.Thread:
    def run() -> None:
        for s in samples:
            session.send(s["t"], s["position"], s["orientation"])
            if pace_s:
                time.sleep(pace_s)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread


def until_step(session, step: int, timeout: float = 30.0) -> list:
    """Messages until the `Probabilities` of `step` (and what came with it before)."""
    out = []
    deadline = time.monotonic() + timeout
    while True:
        m = session.recv(timeout=max(0.1, deadline - time.monotonic()))
        out.append(m)
        if isinstance(m, Probabilities) and m.step == step:
            return out


def test_a_trajectory_streams_to_its_nomination(server, train_json) -> None:
    samples = trajectory(train_json, 1)
    with Client(server.url) as client, client.stream("demo") as session:
        first = session.recv(timeout=5)
        assert isinstance(first, Session) and first.model == "demo"
        assert len(first.conditions) == 10 and "b-u" in first.conditions and first.session_id
        sender = send_in_background(session, samples)
        messages = until_step(session, len(samples))
        # A prediction is computed off the session loop: it may come a little later.
        while session.latest.prediction is None:
            messages.append(session.recv(timeout=10))
        sender.join(5)
    probabilities = [m for m in messages if isinstance(m, Probabilities)]
    assert [p.step for p in probabilities] == list(range(1, len(samples) + 1))
    nominated = [m for m in messages if isinstance(m, Nominated)]
    assert [(n.condition, n.rule) for n in nominated][:1] == [("b-u", nominated[0].rule)]
    assert nominated[0].condition == "b-u" and 0 < nominated[0].step < len(samples)
    assert all(
        isinstance(m, Eliminated) and m.condition != "b-u" for m in messages if isinstance(m, Eliminated)
    )
    prediction = next(m for m in messages if isinstance(m, Prediction))
    assert prediction.condition == "b-u" and prediction.from_step >= nominated[0].step
    assert len(prediction.poses) == prediction.horizon_steps
    latest = session.latest
    assert (latest.step, latest.nominated) == (len(samples), "b-u")
    assert latest.probabilities and max(latest.probabilities, key=latest.probabilities.get) == "b-u"
    assert latest.prediction is not None and latest.prediction.condition == "b-u"


def test_reply_every_answers_every_kth_sample_and_every_event(server, train_json) -> None:
    samples = trajectory(train_json, 1)
    with Client(server.url) as client, client.stream("demo") as session:
        assert isinstance(session.recv(timeout=5), Session)
        session.settings(reply_every=8)
        ack = session.recv(timeout=5)
        assert isinstance(ack, SettingsApplied) and ack.reply_every == 8
        session.send_batch(samples)
        messages = []
        while not messages or not (
            isinstance(messages[-1], Probabilities) and messages[-1].step >= len(samples) // 8 * 8
        ):
            messages.append(session.recv(timeout=10))
    events = {m.step for m in messages if isinstance(m, (Eliminated, Nominated))}
    assert events, "the trajectory causes events"
    steps = [m.step for m in messages if isinstance(m, Probabilities)]
    assert steps == [s for s in range(1, len(samples) + 1) if s % 8 == 0 or s in events][: len(steps)]
    assert steps[-1] == len(samples) // 8 * 8


def test_batches_reset_settings_and_refused_messages(server, train_json) -> None:
    samples = trajectory(train_json, 0)
    with Client(server.url) as client, client.stream("demo", theta_nom=0.95) as session:
        assert session.session.decision["theta_nom"] == 0.95
        session.settings(theta_nom=0.8, warmup=5)
        assert isinstance(session.recv(timeout=5), Session)
        ack = session.recv(timeout=5)
        assert (
            isinstance(ack, SettingsApplied)
            and ack.decision["theta_nom"] == 0.8
            and ack.decision["warmup"] == 5
        )
        session.send_batch(samples[:50])
        got = until_step(session, 50)
        assert sum(isinstance(m, Probabilities) for m in got) == 50
        assert session.latest.step == 50

        session.settings(theta_nom=0.7)
        too_late = session.recv(timeout=5)
        assert isinstance(too_late, Error) and too_late.code == "settings-too-late"

        bad = dict(samples[50], orientation=[0.5, 0.0, 0.0, 0.0])
        session.send_sample(bad)
        refused = session.recv(timeout=5)
        assert isinstance(refused, Error)
        assert (refused.code, refused.step, refused.field) == ("invalid-sample", 51, "orientation")
        session.send_sample((samples[50]["t"], samples[50]["position"], samples[50]["orientation"]))
        answer = session.recv(timeout=5)
        assert answer == Probabilities(
            51, samples[50]["t"], session.latest.probabilities, session.latest.eliminated
        )
        assert isinstance(answer.server_us, int) and answer.server_us >= 0

        session.reset()
        reset = next(
            m
            for m in iter(lambda: session.recv(timeout=5), None)
            if not isinstance(m, (Eliminated, Nominated))
        )
        # The session's settings outlast a reset.
        assert isinstance(reset, Reset) and reset.decision["theta_nom"] == 0.8
        assert (session.latest.step, session.latest.probabilities, session.latest.nominated) == (0, {}, None)
        session.send_batch(
            t=[s["t"] for s in samples[:3]],
            position=[s["position"] for s in samples[:3]],
            orientation=[s["orientation"] for s in samples[:3]],
        )
        assert [m.step for m in until_step(session, 3) if isinstance(m, Probabilities)] == [1, 2, 3]

        session.send_raw('{"type": "jump"}')
        unknown = session.recv(timeout=5)
        assert isinstance(unknown, Error) and unknown.code == "unknown-type"


def test_decision_overrides_and_samples_are_checked_here(server) -> None:
    with Client(server.url) as client:
        with pytest.raises(TypeError, match="theta"):
            client.stream("demo", theta=0.5)
        with client.stream("demo") as session:
            with pytest.raises(ValueError, match="position must have 3 numbers"):
                session.send(0.0, [0.0, 0.0], [1, 0, 0, 0])
            with pytest.raises(ValueError, match="non-finite"):
                session.send(0.0, [0.0, float("nan"), 0.0], [1, 0, 0, 0])


def test_refused_upgrades_are_api_errors(server, start_server) -> None:
    with Client(server.url) as client:
        with pytest.raises(ApiError) as unknown:
            client.stream("nope")
        assert (unknown.value.status, unknown.value.kind) == (404, "not-found")
        with pytest.raises(ApiError) as bad_override:
            client.stream("demo", theta_nom=2.0)
        assert bad_override.value.status == 422
    one = start_server("--max-sessions", "1")
    with Client(one.url) as client, client.stream("demo"):
        with pytest.raises(ApiError) as full:
            client.stream("demo")
        assert (full.value.status, full.value.kind) == (503, "too-many-sessions")


def test_close_codes_are_exceptions(server, start_server, train_json) -> None:
    samples = trajectory(train_json, 0)
    with Client(server.url) as client, client.stream("demo") as session:
        session.send_raw(b"\x01\x02")
        with pytest.raises(UnsupportedData) as binary:
            list(session)
        assert binary.value.code == 1003

    limited = start_server("--max-messages-per-s", "20")
    with Client(limited.url) as client, client.stream("demo") as session:
        assert session.session.max_messages_per_s == 20
        with pytest.raises(RateLimited) as rate:
            sender = send_in_background(session, samples[:40])
            list(session)
        assert rate.value.code == 4429 and "20" in rate.value.reason
        sender.join(5)

    idle = start_server("--session-idle-timeout-s", "1", port=None, models_dir=limited.models_dir)
    with Client(idle.url) as client, client.stream("demo") as session:
        with pytest.raises(IdleTimeout) as quiet:
            list(session)
        assert quiet.value.code == 4408

    with Client(idle.url) as client, client.stream("demo") as session:
        assert isinstance(session.recv(timeout=5), Session)
        idle.stop()
        with pytest.raises(ServerShuttingDown) as going:
            session.recv(timeout=10)
        assert going.value.code == 1001


def test_a_message_over_1_mib_closes_with_1009(server) -> None:
    # The server may close while the message is still being written: the close then surfaces
    # from the send, otherwise from the next read.
    with Client(server.url) as client, client.stream("demo") as session:
        with pytest.raises(MessageTooBig) as big:
            session.send_raw("x" * ((1 << 20) + 10))
            list(session)
        assert big.value.code == 1009


def test_every_documented_close_code_has_its_exception() -> None:
    from handover_client.errors import closed_error

    codes = {
        1001: ServerShuttingDown,
        1003: UnsupportedData,
        1006: ConnectionLost,
        1009: MessageTooBig,
        1011: InternalServerError,
        1013: ServerOverloaded,
        4408: IdleTimeout,
        4429: RateLimited,
    }
    for code, kind in codes.items():
        error = closed_error(code, "why")
        assert type(error) is kind and (error.code, error.reason) == (code, "why")
    assert type(closed_error(4000, "")) is StreamClosed


def test_a_normal_close_ends_iteration(server) -> None:
    with Client(server.url) as client:
        session = client.stream("demo")
        assert isinstance(session.recv(timeout=5), Session)
        session.close()
        assert list(session) == []
        with pytest.raises(StreamClosed) as closed:
            session.recv(timeout=1)
        assert closed.value.code == 1000


def test_reconnect_resumes_the_trajectory_on_a_restarted_server(start_server, train_json) -> None:
    samples = trajectory(train_json, 1)
    first = start_server()
    half = 120
    with Client(first.url) as client:
        session = client.stream("demo", reconnect=True)
        for s in samples[:half]:
            session.send(s["t"], s["position"], s["orientation"])
        before = until_step(session, half)
        first_id = session.session.session_id
        first.stop()
        # The same port, a new process: the session must rebuild its trajectory there.
        second = start_server(port=first.port, models_dir=first.models_dir)
        sender = send_in_background(session, samples[half:])
        after = until_step(session, len(samples), timeout=60)
        sender.join(10)
        session.close()
    sessions = [m for m in after if isinstance(m, Session)]
    assert len(sessions) == 1 and sessions[0].session_id and second.port == first.port
    steps = [m.step for m in before + after if isinstance(m, Probabilities)]
    assert steps == list(range(1, len(samples) + 1)), "every step once, in order"
    assert session.latest.step == len(samples)
    assert session.latest.nominated == "b-u"
    assert first_id  # the old id is gone with its server; the new one names the resumed session
    nominations = [m for m in before + after if isinstance(m, Nominated)]
    assert [n.condition for n in nominations] == ["b-u"], "a nomination is delivered once"


def test_without_reconnect_a_restart_is_an_error(start_server, train_json) -> None:
    server = start_server()
    with Client(server.url) as client, client.stream("demo") as session:
        session.send_batch(trajectory(train_json, 1)[:10])
        until_step(session, 10)
        server.stop()
        with pytest.raises(ServerShuttingDown):
            list(session)


def test_a_watcher_sees_what_the_session_sends(server, train_json) -> None:
    samples = trajectory(train_json, 1)
    with Client(server.url) as client:
        session = client.stream("demo")
        session_id = session.session.session_id
        session.send_batch(samples[:20])
        until_step(session, 20)
        listed = [s for s in client.sessions() if s.id == session_id]
        assert listed and listed[0].model == "demo" and listed[0].samples == 20
        watcher = client.watch(session_id)
        hello = watcher.recv(timeout=5)
        assert isinstance(hello, Watching) and (hello.session, hello.model, hello.samples) == (
            session_id,
            "demo",
            20,
        )
        session.send_batch(samples[20:])
        seen = until_step(watcher, len(samples))
        until_step(session, len(samples))
        observed = [m for m in seen if isinstance(m, ObservedSample)]
        assert [o.step for o in observed] == list(range(21, len(samples) + 1))
        assert observed[0].t == pytest.approx(samples[20]["t"])
        assert watcher.latest.nominated == "b-u" == session.latest.nominated
        assert client.sessions()[-1].watchers >= 1
        session.close()
        rest = list(watcher)  # ends when the session does
        assert not any(isinstance(m, Closed) for m in rest)
        watcher.close()
    with pytest.raises(ApiError) as unknown:
        Client(server.url).watch("s-none")
    assert unknown.value.status == 404
