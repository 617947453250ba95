"""What a streaming session keeps between frames, shared by the blocking and the asyncio
sessions: the typed state, and for reconnect-and-resume the current trajectory's outgoing
frames and which replies were already delivered.

Resume: the samples (and settings) sent since the last reset are re-sent on the new
connection in batches. The classifier is deterministic, so the new session answers them as
the old one did; replies to steps the caller already received (at or below the step of the
latest `Probabilities` before the connection dropped) are dropped, later ones are delivered.
"""

from __future__ import annotations

import json
from collections import deque
from typing import Any

from .messages import (
    Eliminated,
    Error,
    Message,
    Nominated,
    Prediction,
    Probabilities,
    Reset,
    Revoked,
    StreamState,
    Unknown,
    parse_message,
)

RESUMABLE_CLOSE_CODES = frozenset({1001, 1006, 1011, 1012, 1013, 4408})
"""Close codes after which a session with `reconnect` reopens and resumes: server shutting
down or restarting, connection lost, internal error, idle timeout. Protocol violations (1003,
1009, 4429) are raised: resending would repeat them."""


def _step_of(message: Message) -> int | None:
    if isinstance(message, (Probabilities, Eliminated, Nominated, Revoked)):
        return message.step
    if isinstance(message, Error):
        return message.step
    if isinstance(message, Prediction):
        return message.from_step
    return None


class Protocol:
    def __init__(self, record: bool) -> None:
        self.state = StreamState()
        self.pending: deque[Message] = deque()
        self.record = record
        self.trajectory: list[dict[str, Any]] = []
        self.decision: dict[str, Any] | None = None
        self.reply_every: int | None = None
        self.watermark = 0
        self.reset_unanswered = False

    # ---------------------------------------------------------------- incoming

    def incoming(self, text: str | bytes) -> Message | None:
        """The typed message of one frame, or `None` if a resume already delivered it."""
        try:
            doc = json.loads(text)
        except ValueError:
            doc = None
        if not isinstance(doc, dict):
            return Unknown("", {"frame": text if isinstance(text, str) else text.decode("utf-8", "replace")})
        message = parse_message(doc)
        step = _step_of(message)
        if self.watermark and step is not None and step <= self.watermark:
            return None
        if isinstance(message, Reset):
            self.watermark, self.reset_unanswered = 0, False
        self.state.update(message)
        return message

    # ---------------------------------------------------------------- outgoing

    def sample(self, doc: dict[str, Any]) -> str:
        if self.record:
            self.trajectory.append(doc)
        return json.dumps(doc)

    def batch(self, docs: list[dict[str, Any]], max_batch: int) -> list[str]:
        if self.record:
            self.trajectory.extend(docs)
        step = max(1, max_batch)
        return [json.dumps({"samples": docs[i : i + step]}) for i in range(0, len(docs), step)]

    def reset(self) -> str:
        self.trajectory, self.decision = [], None
        self.reset_unanswered = True
        return json.dumps({"type": "reset"})

    def settings(self, decision: dict[str, Any], reply_every: int | None = None) -> str:
        if self.record:
            self.decision = {**(self.decision or {}), **decision}
        frame: dict[str, Any] = {"type": "settings", "decision": decision}
        if reply_every is not None:
            # Kept across resets, as the service keeps it.
            self.reply_every = reply_every
            frame["reply_every"] = reply_every
        return json.dumps(frame)

    # ---------------------------------------------------------------- resume

    def resume_frames(self, max_batch: int, max_per_s: int) -> list[tuple[str, int]]:
        """Frames that rebuild the current trajectory on a new session, each with its cost
        against the rate limit; from now on replies up to the latest step seen are dropped."""
        if self.reset_unanswered or not self.trajectory:
            # The new session starts where the caller's trajectory does: nothing was seen.
            self.watermark, self.reset_unanswered = 0, False
            self.state.clear()
        else:
            self.watermark = self.state.step
        frames: list[tuple[str, int]] = []
        if self.decision is not None or self.reply_every is not None:
            frame: dict[str, Any] = {"type": "settings", "decision": self.decision or {}}
            if self.reply_every is not None:
                frame["reply_every"] = self.reply_every
            frames.append((json.dumps(frame), 1))
        chunk = max(1, min(max_batch, max_per_s // 2 if max_per_s else max_batch))
        for i in range(0, len(self.trajectory), chunk):
            part = self.trajectory[i : i + chunk]
            frames.append((json.dumps({"samples": part}), len(part)))
        return frames


def paced(frames: list[tuple[str, int]], max_per_s: int) -> list[tuple[float, str]]:
    """Each frame with the seconds to wait before it so that no one-second window carries
    more than half the rate limit (the caller's own traffic shares the window)."""
    out: list[tuple[float, str]] = []
    budget = max_per_s // 2 if max_per_s else 0
    used = 0
    for text, cost in frames:
        wait = 0.0
        if budget and used and used + cost > budget:
            wait, used = 1.1, 0
        used += cost
        out.append((wait, text))
    return out
