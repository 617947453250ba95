"""The asyncio session and watcher against a real server (plain `asyncio.run`, no plugin)."""

from __future__ import annotations

import asyncio

import pytest
from conftest import trajectory

from handover_client import (
    ApiError,
    Client,
    Nominated,
    Prediction,
    Probabilities,
    RateLimited,
    Reset,
    Session,
    SettingsApplied,
    Watching,
)


def test_an_async_session_streams_to_its_nomination(server, train_json) -> None:
    samples = trajectory(train_json, 1)

    async def main() -> list:
        client = Client(server.url)
        async with client.astream("demo") as session:

            async def send() -> None:
                for s in samples:
                    await session.send(s["t"], s["position"], s["orientation"])

            sender = asyncio.create_task(send())
            messages = []
            async for m in session:
                messages.append(m)
                if isinstance(m, Probabilities) and m.step == len(samples):
                    break
            while session.latest.prediction is None:
                messages.append(await session.recv(timeout=10))
            await sender
        assert session.latest.nominated == "b-u"
        return messages

    messages = asyncio.run(main())
    assert isinstance(messages[0], Session)
    assert [m.step for m in messages if isinstance(m, Probabilities)] == list(range(1, len(samples) + 1))
    assert [m.condition for m in messages if isinstance(m, Nominated)] == ["b-u"]
    assert any(isinstance(m, Prediction) and m.condition == "b-u" for m in messages)


def test_async_batches_watch_errors_and_rate_limit(server, start_server, train_json) -> None:
    samples = trajectory(train_json, 1)

    async def main() -> None:
        client = Client(server.url)
        async with client.astream("demo") as session:
            await session.send_batch(samples[:30])
            async for m in session:
                if isinstance(m, Probabilities) and m.step == 30:
                    break
            async with client.awatch(session.session.session_id) as watcher:
                hello = await watcher.recv(timeout=5)
                assert isinstance(hello, Watching) and hello.samples == 30
                await session.send_batch(
                    t=[s["t"] for s in samples[30:40]],
                    position=[s["position"] for s in samples[30:40]],
                    orientation=[s["orientation"] for s in samples[30:40]],
                )
                while not (isinstance(m := await watcher.recv(timeout=5), Probabilities) and m.step == 40):
                    pass
            while not (isinstance(m := await session.recv(timeout=5), Probabilities) and m.step == 40):
                pass
            await session.reset()
            while not isinstance(await session.recv(timeout=5), Reset):
                pass
            assert (session.latest.step, session.latest.nominated) == (0, None)
            await session.settings(theta_nom=0.85)
            ack = await session.recv(timeout=5)
            assert isinstance(ack, SettingsApplied) and ack.decision["theta_nom"] == 0.85
        with pytest.raises(ApiError) as unknown:
            async with client.astream("nope"):
                pass
        assert unknown.value.status == 404

        limited = start_server("--max-messages-per-s", "20")
        async with Client(limited.url).astream("demo") as session:
            await session.send_batch(samples[:25])
            with pytest.raises(RateLimited):
                async for _ in session:
                    pass

    asyncio.run(main())


def test_async_reconnect_resumes_on_a_restarted_server(start_server, train_json) -> None:
    samples = trajectory(train_json, 1)
    first = start_server()

    async def main() -> list:
        async with Client(first.url).astream("demo", reconnect=True) as session:
            await session.send_batch(samples[:100])
            got = []
            async for m in session:
                got.append(m)
                if isinstance(m, Probabilities) and m.step == 100:
                    break
            first.stop()
            start_server(port=first.port, models_dir=first.models_dir)
            await session.send_batch(samples[100:])
            async for m in session:
                got.append(m)
                if isinstance(m, Probabilities) and m.step == len(samples):
                    break
            assert session.latest.nominated == "b-u"
            return got

    got = asyncio.run(main())
    assert [m.step for m in got if isinstance(m, Probabilities)] == list(range(1, len(samples) + 1))
    assert sum(isinstance(m, Session) for m in got) == 2
