"""Blocking streaming sessions (`Client.stream`) and watchers (`Client.watch`) over
`websockets.sync`.

A session is read and written from any threads: typically one thread sends poses as they
arrive and another iterates the replies. The service reads a session's next message only
after its replies to the previous one are written, so a client that sends without ever
reading stops being read: read while you send.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable, Iterator
from typing import Any, TypeVar
from urllib.parse import urlencode

from websockets.exceptions import ConnectionClosed, InvalidHandshake
from websockets.sync.client import ClientConnection, connect

from ._protocol import RESUMABLE_CLOSE_CODES, Protocol, paced
from .errors import ApiError, StreamClosed, closed_error, problem_from_handshake
from .messages import Message, Session, StreamState, Watching
from .samples import SampleLike, sample_json, samples_json, trajectory_json

C = TypeVar("C", bound="_Connection")

MAX_FRAME_BYTES = 64 << 20
"""Largest server frame accepted (a long prediction is large)."""


def closed_from(exc: ConnectionClosed) -> StreamClosed:
    """The close code of a closed connection as its exception (1006 without a close frame)."""
    if exc.rcvd is not None:
        return closed_error(exc.rcvd.code, exc.rcvd.reason)
    if exc.sent is not None and exc.sent.code == 1000:
        return StreamClosed(1000, exc.sent.reason)
    return closed_error(1006, "connection lost without a close frame")


class _Connection:
    """A WebSocket that starts with one greeting frame; frames typed and folded into
    `latest`; close codes raised as `StreamClosed` subclasses."""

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
        self._lock = threading.RLock()
        self._generation = 0
        self._closing = False
        self._ws = self._open()

    @property
    def latest(self) -> StreamState:
        """The state after the frames received so far (updated as they are received)."""
        return self._protocol.state

    def _open(self) -> ClientConnection:
        try:
            ws = connect(
                self._url,
                additional_headers=self._headers,
                open_timeout=self._open_timeout,
                max_size=MAX_FRAME_BYTES,
            )
            # Held open across calls and closed by `close()`; entering marks that (websockets
            # 17 warns about connections that are never entered).
            ws = ws.__enter__()
        except InvalidHandshake as exc:
            problem = problem_from_handshake(exc)
            if problem is not None:
                raise problem from exc
            raise
        try:
            text = ws.recv(timeout=self._open_timeout)
        except (ConnectionClosed, TimeoutError):
            ws.close()
            raise
        message = self._protocol.incoming(text)
        if not isinstance(message, self.greeting):
            ws.close()
            raise StreamClosed(1002, f"expected a {self.greeting.__name__} frame first, got {message!r}")
        self._protocol.pending.append(message)
        return ws

    def recv(self, timeout: float | None = None) -> Message:
        """The next message. Raises `TimeoutError` after `timeout` seconds without one, and
        `StreamClosed` (a subclass per close code) when the connection ends; a normal close
        (1000) raises the base class with `code` 1000."""
        while True:
            if self._protocol.pending:
                return self._protocol.pending.popleft()
            ws, generation = self._ws, self._generation
            try:
                text = ws.recv(timeout=timeout)
            except ConnectionClosed as exc:
                self._closed(exc, generation)
                continue
            message = self._protocol.incoming(text)
            if message is not None:
                return message

    def __iter__(self) -> Iterator[Message]:
        """Every message until the connection closes normally; other closes raise."""
        while True:
            try:
                yield self.recv()
            except StreamClosed as exc:
                if exc.code == 1000:
                    return
                raise

    def close(self) -> None:
        """Closes the connection (1000)."""
        self._closing = True
        self._ws.close()

    def __enter__(self: C) -> C:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _closed(self, exc: ConnectionClosed, generation: int) -> None:
        """Raises the close as its exception, or reconnects (and resumes) and returns."""
        error = closed_from(exc)
        if self._closing or error.code == 1000:
            raise StreamClosed(1000, error.reason) from None
        if not self._reconnect or error.code not in RESUMABLE_CLOSE_CODES:
            raise error from None
        self._resume(generation, error)

    def _resume(self, generation: int, cause: StreamClosed) -> None:
        with self._lock:
            if generation != self._generation:
                return  # another thread reconnected already
            for attempt in range(self._attempts):
                time.sleep(self._delay * 2**attempt)
                ws = None
                try:
                    ws = self._open()
                    session = self._protocol.pending[-1]
                    limit = session.max_messages_per_s if isinstance(session, Session) else 0
                    batch = session.max_batch if isinstance(session, Session) else 1000
                    for wait, text in paced(self._protocol.resume_frames(batch, limit), limit):
                        if wait:
                            time.sleep(wait)
                        ws.send(text)
                except ApiError as exc:
                    if exc.status != 503:
                        raise
                    continue
                except (OSError, InvalidHandshake, ConnectionClosed, TimeoutError):
                    if ws is not None:  # opened, then lost while re-sending: drop its greeting
                        self._protocol.pending.pop()
                        ws.close()
                    continue
                self._ws, self._generation = ws, self._generation + 1
                return
            raise cause

    def _send(self, build: Callable[[], list[str]]) -> None:
        """Sends the frames `build` makes (and records, with `reconnect`). Recording and
        sending hold the lock a resume takes, so each frame is either sent here or re-sent by
        a resume, never both or neither."""
        with self._lock:
            frames, generation = build(), self._generation
        for text in frames:
            try:
                with self._lock:
                    if generation != self._generation:
                        return  # a resume re-sent this frame and the rest
                    self._ws.send(text)
            except ConnectionClosed as exc:
                self._closed(exc, generation)
                return  # resumed: the resume re-sent this frame and the rest


class StreamSession(_Connection):
    """A streaming session on a model (`GET /v1/models/{id}/stream`), blocking.

    Iterate it for typed messages (the first is `Session`); `latest` holds the current
    probabilities, eliminations, nomination and prediction. With `reconnect=True`, a lost
    connection, a server restart (1001) or an idle close (4408) reopens the session and
    re-sends the current trajectory's samples; the caller sees a new `Session` message and
    then only replies it had not seen. Protocol violations raise: 1003 `UnsupportedData`,
    1009 `MessageTooBig`, 4429 `RateLimited` (and, without `reconnect`, 1001
    `ServerShuttingDown`, 4408 `IdleTimeout`, 1006 `ConnectionLost`).
    """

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
        """The latest `Session` message (the session's id, conditions, limits)."""
        assert self.latest.session is not None
        return self.latest.session

    def send(self, t: float, position: Any, orientation: Any) -> None:
        """One sample: `t` seconds, `position` `[x, y, z]` metres, `orientation` `[w, x, y, z]`."""
        doc = sample_json(t, position, orientation)
        self._send(lambda: [self._protocol.sample(doc)])

    def send_sample(self, sample: SampleLike) -> None:
        """One `Sample`, dict or `(t, position, orientation)`."""
        self.send(*_unpack(sample))

    def send_batch(
        self,
        samples: Iterable[SampleLike] | None = None,
        *,
        t: Any = None,
        position: Any = None,
        orientation: Any = None,
    ) -> None:
        """Samples as batch frames of at most the session's `max_batch`: a sequence of
        samples, or arrays `t` (n,), `position` (n, 3), `orientation` (n, 4). A batch counts
        its samples against the rate limit."""
        docs = _batch_docs(samples, t, position, orientation)
        self._send(lambda: self._protocol.batch(docs, self.session.max_batch))

    def reset(self) -> None:
        """Starts a new trajectory on the same model (acknowledged by a `Reset` message)."""
        self._send(lambda: [self._protocol.reset()])

    def settings(self, reply_every: int | None = None, **decision: Any) -> None:
        """Decision-rule overrides (`theta_nom=0.8`), before the first sample of a trajectory
        (acknowledged by `SettingsApplied`, or an `Error` `settings-too-late`). `reply_every=k`:
        `Probabilities` only for every k-th sample and for samples with an event (kept across
        resets)."""
        from .client import decision_query

        decision_query(decision)
        self._send(lambda: [self._protocol.settings(decision, reply_every)])

    def send_raw(self, frame: str | bytes) -> None:
        """One frame as given, not checked or recorded (for testing the service's answers)."""
        while True:
            ws, generation = self._ws, self._generation
            try:
                ws.send(frame)
                return
            except ConnectionClosed as exc:
                self._closed(exc, generation)


class Watcher(_Connection):
    """A read-only copy of an open session (`GET /v1/sessions/{id}/watch`), blocking: a
    `Watching` message, the current trajectory's events and latest prediction, then every
    frame the session sends (with `ObservedSample`s), `Closed` if the server closes it, and
    `Lagged` if this watcher fell behind. Iteration ends when the session ends."""

    greeting = Watching

    def __init__(self, url: str, headers: dict[str, str], **kw: Any) -> None:
        super().__init__(url, headers, record=False, **kw)


def _unpack(sample: SampleLike) -> tuple[Any, Any, Any]:
    from .samples import to_sample_json

    doc = to_sample_json(sample)
    return doc["t"], doc["position"], doc["orientation"]


def _batch_docs(
    samples: Iterable[SampleLike] | None, t: Any, position: Any, orientation: Any
) -> list[dict[str, Any]]:
    if samples is not None:
        if t is not None or position is not None or orientation is not None:
            raise TypeError("give samples, or t, position and orientation arrays, not both")
        return samples_json(samples)
    if t is None or position is None or orientation is None:
        raise TypeError("give samples, or all of t, position and orientation")
    return trajectory_json(t, position, orientation, "batch")
