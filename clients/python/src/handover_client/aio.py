"""Asyncio streaming sessions (`Client.astream`) and watchers (`Client.awatch`) over
`websockets.asyncio`: the same protocol, state and reconnect-and-resume as `stream`, with
awaitable methods. Send from one task and iterate the replies in another (or interleave):
the service reads a session's next message only after its replies are written."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Callable, Iterable
from typing import Any, TypeVar
from urllib.parse import urlencode

from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed, InvalidHandshake

from ._protocol import RESUMABLE_CLOSE_CODES, Protocol, paced
from .errors import ApiError, StreamClosed, problem_from_handshake
from .messages import Message, Session, StreamState, Watching
from .samples import SampleLike, sample_json
from .stream import MAX_FRAME_BYTES, _batch_docs, _unpack, closed_from

A = TypeVar("A", bound="_AsyncConnection")


class _AsyncConnection:
    greeting: type[Message]

    def __init__(
        self,
        url: str,
        headers: dict[str, str],
        *,
        record: bool,
        reconnect: bool = False,
        reconnect_attempts: int = 5,
        reconnect_delay_s: float = 0.5,
        open_timeout_s: float = 10.0,
    ) -> None:
        self._url, self._headers = url, headers
        self._protocol = Protocol(record)
        self._reconnect = reconnect
        self._attempts, self._delay = reconnect_attempts, reconnect_delay_s
        self._open_timeout = open_timeout_s
        self._lock = asyncio.Lock()
        self._generation = 0
        self._closing = False
        self._ws: ClientConnection | None = None

    @property
    def latest(self) -> StreamState:
        """The state after the frames received so far."""
        return self._protocol.state

    async def connect(self) -> None:
        """Opens the connection and reads its first frame (`async with` does this)."""
        if self._ws is None:
            self._ws = await self._open()

    async def __aenter__(self: A) -> A:
        await self.connect()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def close(self) -> None:
        """Closes the connection (1000)."""
        self._closing = True
        if self._ws is not None:
            await self._ws.close()

    async def _open(self) -> ClientConnection:
        try:
            ws = await connect(
                self._url,
                additional_headers=self._headers,
                open_timeout=self._open_timeout,
                max_size=MAX_FRAME_BYTES,
            )
        except InvalidHandshake as exc:
            problem = problem_from_handshake(exc)
            if problem is not None:
                raise problem from exc
            raise
        try:
            text = await asyncio.wait_for(ws.recv(), self._open_timeout)
        except (ConnectionClosed, asyncio.TimeoutError):
            await ws.close()
            raise
        message = self._protocol.incoming(text)
        if not isinstance(message, self.greeting):
            await ws.close()
            raise StreamClosed(1002, f"expected a {self.greeting.__name__} frame first, got {message!r}")
        self._protocol.pending.append(message)
        return ws

    def _socket(self) -> ClientConnection:
        if self._ws is None:
            raise RuntimeError("not connected: use `async with` or `await connect()` first")
        return self._ws

    async def recv(self, timeout: float | None = None) -> Message:
        """The next message; `TimeoutError` after `timeout` seconds without one,
        `StreamClosed` (a subclass per close code; the base class with 1000 for a normal
        close) when the connection ends."""
        while True:
            if self._protocol.pending:
                return self._protocol.pending.popleft()
            ws, generation = self._socket(), self._generation
            try:
                text = await asyncio.wait_for(ws.recv(), timeout)
            except asyncio.TimeoutError:
                raise TimeoutError(f"no message within {timeout} s") from None
            except ConnectionClosed as exc:
                await self._closed(exc, generation)
                continue
            message = self._protocol.incoming(text)
            if message is not None:
                return message

    async def __aiter__(self) -> AsyncIterator[Message]:
        while True:
            try:
                yield await self.recv()
            except StreamClosed as exc:
                if exc.code == 1000:
                    return
                raise

    async def _closed(self, exc: ConnectionClosed, generation: int) -> None:
        error = closed_from(exc)
        if self._closing or error.code == 1000:
            raise StreamClosed(1000, error.reason) from None
        if not self._reconnect or error.code not in RESUMABLE_CLOSE_CODES:
            raise error from None
        await self._resume(generation, error)

    async def _resume(self, generation: int, cause: StreamClosed) -> None:
        async with self._lock:
            if generation != self._generation:
                return
            for attempt in range(self._attempts):
                await asyncio.sleep(self._delay * 2**attempt)
                ws = None
                try:
                    ws = await self._open()
                    session = self._protocol.pending[-1]
                    limit = session.max_messages_per_s if isinstance(session, Session) else 0
                    batch = session.max_batch if isinstance(session, Session) else 1000
                    for wait, text in paced(self._protocol.resume_frames(batch, limit), limit):
                        if wait:
                            await asyncio.sleep(wait)
                        await ws.send(text)
                except ApiError as exc:
                    if exc.status != 503:
                        raise
                    continue
                except (OSError, InvalidHandshake, ConnectionClosed, asyncio.TimeoutError):
                    if ws is not None:  # opened, then lost while re-sending: drop its greeting
                        self._protocol.pending.pop()
                        await ws.close()
                    continue
                self._ws, self._generation = ws, self._generation + 1
                return
            raise cause

    async def _send(self, build: Callable[[], list[str]]) -> None:
        async with self._lock:
            frames, generation = build(), self._generation
        for text in frames:
            try:
                async with self._lock:
                    if generation != self._generation:
                        return
                    await self._socket().send(text)
            except ConnectionClosed as exc:
                await self._closed(exc, generation)
                return


class AsyncStreamSession(_AsyncConnection):
    """The asyncio counterpart of `StreamSession` (same messages, `latest`, reconnect and
    close-code exceptions): `async with client.astream("demo") as s: ... async for m in s`."""

    greeting = Session

    def __init__(
        self, url: str, headers: dict[str, str], query: dict[str, str], *, reconnect: bool = False, **kw: Any
    ) -> None:
        super().__init__(
            url + ("?" + urlencode(query) if query else ""),
            headers,
            record=reconnect,
            reconnect=reconnect,
            **kw,
        )

    @property
    def session(self) -> Session:
        assert self.latest.session is not None, "not connected"
        return self.latest.session

    async def send(self, t: float, position: Any, orientation: Any) -> None:
        doc = sample_json(t, position, orientation)
        await self._send(lambda: [self._protocol.sample(doc)])

    async def send_sample(self, sample: SampleLike) -> None:
        await self.send(*_unpack(sample))

    async def send_batch(
        self,
        samples: Iterable[SampleLike] | None = None,
        *,
        t: Any = None,
        position: Any = None,
        orientation: Any = None,
    ) -> None:
        docs = _batch_docs(samples, t, position, orientation)
        await self._send(lambda: self._protocol.batch(docs, self.session.max_batch))

    async def reset(self) -> None:
        await self._send(lambda: [self._protocol.reset()])

    async def settings(self, reply_every: int | None = None, **decision: Any) -> None:
        from .client import decision_query

        decision_query(decision)
        await self._send(lambda: [self._protocol.settings(decision, reply_every)])

    async def send_raw(self, frame: str | bytes) -> None:
        """One frame as given, not checked or recorded."""
        await self._socket().send(frame)


class AsyncWatcher(_AsyncConnection):
    """The asyncio counterpart of `Watcher`."""

    greeting = Watching

    def __init__(self, url: str, headers: dict[str, str], **kw: Any) -> None:
        super().__init__(url, headers, record=False, **kw)
