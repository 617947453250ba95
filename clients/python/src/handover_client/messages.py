"""Typed frames of a streaming session (`GET /v1/models/{id}/stream`) and of a watcher
(`GET /v1/sessions/{id}/watch`), as openapi.yaml's `streamModel` and `watchSession` describe
them, and the `StreamState` a session keeps from them.

`parse_message` turns one server frame into one of these; a `type` this client does not know
becomes `Unknown`, so a newer server never breaks an older client.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from .types import Sample


@dataclass(frozen=True)
class Session:
    """Sent once when a session opens (again after a reconnect): the model, the id to watch
    the session by, its conditions, decision parameters and limits."""

    model: str
    session_id: str | None
    conditions: list[str]
    decision: dict[str, Any]
    max_batch: int
    max_message_bytes: int
    idle_timeout_s: float
    max_messages_per_s: int
    prediction_refresh_steps: int
    raw: dict[str, Any] = field(repr=False, compare=False)
    max_reply_lag_ms: float | None = None
    """Reply lag past which the session gets `Lagging` (0: no bound); `None` from a server
    that does not say."""


@dataclass(frozen=True)
class Probabilities:
    """Exactly one per accepted sample: probabilities of the active conditions (eq. 12) and
    the eliminated ones. `step` counts accepted samples of the trajectory from 1."""

    step: int
    t: float
    probabilities: dict[str, float]
    eliminated: list[str]
    server_us: int | None = field(default=None, compare=False)
    """The server's time from receiving the sample's message to encoding this reply,
    microseconds (not compared: it differs between two answers to the same sample)."""


@dataclass(frozen=True)
class Eliminated:
    """A condition was eliminated by `rule` at `step`."""

    condition: str
    rule: str
    step: int
    t: float
    phase: float | None = None


@dataclass(frozen=True)
class Nominated:
    """A condition was nominated by `rule` at `step`; a `Prediction` follows."""

    condition: str
    rule: str
    step: int
    t: float
    phase: float | None = None


@dataclass(frozen=True)
class Revoked:
    """A nomination was withdrawn at `step` (`rule` says why); the condition's prediction no
    longer holds."""

    condition: str
    step: int
    t: float
    rule: str


@dataclass(frozen=True)
class PredictedPose:
    t: float
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]
    velocity_std: tuple[float, ...]


@dataclass(frozen=True)
class Prediction:
    """The nominated condition's GP rollout from sample `from_step` (`poses`, one per step of
    `dt` seconds) and the predicted final hand pose (`final_pose`, from the final-pose
    regression or the rollout, as `final_pose_source` says)."""

    condition: str
    from_step: int
    from_t: float
    horizon_steps: int
    horizon_s: float
    dt: float
    phase: float
    poses: list[PredictedPose]
    final_pose: Sample
    final_pose_source: str
    final_position_rmse_m: float | None
    final_rotation_rmse_deg: float | None
    rollout_final_pose: Sample
    raw: dict[str, Any] = field(repr=False, compare=False)

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> Prediction:
        return cls(
            condition=doc["condition"],
            from_step=doc["from_step"],
            from_t=doc["from_t"],
            horizon_steps=doc["horizon_steps"],
            horizon_s=doc["horizon_s"],
            dt=doc["dt"],
            phase=doc["phase"],
            poses=[
                PredictedPose(
                    p["t"],
                    tuple(p["position"]),
                    tuple(p["orientation"]),
                    tuple(p["velocity_std"]),
                )
                for p in doc["poses"]
            ],
            final_pose=Sample.from_json(doc["final_pose"]),
            final_pose_source=doc["final_pose_source"],
            final_position_rmse_m=doc.get("final_position_rmse_m"),
            final_rotation_rmse_deg=doc.get("final_rotation_rmse_deg"),
            rollout_final_pose=Sample.from_json(doc["rollout_final_pose"]),
            raw=doc,
        )


@dataclass(frozen=True)
class Reset:
    """Acknowledges `reset()`: a new trajectory starts, with these decision parameters."""

    decision: dict[str, Any]
    reply_every: int | None = None


@dataclass(frozen=True)
class SettingsApplied:
    """Acknowledges `settings(...)`: the decision parameters and `reply_every` now in force."""

    decision: dict[str, Any]
    reply_every: int | None = None


@dataclass(frozen=True)
class Error:
    """A refused message; the session goes on. `code` is one of `malformed-json`,
    `invalid-message`, `unknown-type`, `batch-too-large`, `invalid-sample` (with `step`, the
    step the sample would have had, and `field`), `invalid-settings`, `settings-too-late`."""

    code: str
    message: str
    step: int | None = None
    field: str | None = None


@dataclass(frozen=True)
class Watching:
    """A watcher's first frame: the watched session, its model and how many samples it has
    accepted so far."""

    session: str
    model: str
    conditions: list[str]
    decision: dict[str, Any]
    samples: int


@dataclass(frozen=True)
class ObservedSample:
    """A watcher's copy of a sample the session accepted (before its `Probabilities`)."""

    step: int
    t: float
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]


@dataclass(frozen=True)
class Closed:
    """A watcher is told that the server closed the watched session, and with which code."""

    code: int
    reason: str


@dataclass(frozen=True)
class Lagged:
    """A watcher fell too far behind; `skipped` frames were dropped for it."""

    skipped: int


@dataclass(frozen=True)
class Lagging:
    """The session's replies are `lag_ms` behind its samples' clock, past `max_lag_ms`; past
    `close_lag_ms`, or still past the bound `grace_s` after this, the session is closed with
    1013 (`ServerOverloaded`)."""

    step: int
    lag_ms: float
    max_lag_ms: float
    close_lag_ms: float
    grace_s: float


@dataclass(frozen=True)
class Unknown:
    """A frame of a `type` this client does not know; `raw` is all of it."""

    type: str
    raw: dict[str, Any]


Message = (
    Session
    | Probabilities
    | Eliminated
    | Nominated
    | Revoked
    | Prediction
    | Reset
    | SettingsApplied
    | Error
    | Watching
    | ObservedSample
    | Closed
    | Lagged
    | Lagging
    | Unknown
)


def parse_message(doc: dict[str, Any]) -> Message:
    """One server frame (decoded JSON) as its typed message; `Unknown` for an unknown `type`
    or a known one whose fields do not fit."""
    kind = doc.get("type")
    try:
        if kind == "session":
            return Session(
                model=doc["model"],
                session_id=doc.get("session_id"),
                conditions=list(doc["conditions"]),
                decision=doc["decision"],
                max_batch=doc["max_batch"],
                max_message_bytes=doc["max_message_bytes"],
                idle_timeout_s=doc["idle_timeout_s"],
                max_messages_per_s=doc["max_messages_per_s"],
                prediction_refresh_steps=doc["prediction_refresh_steps"],
                raw=doc,
                max_reply_lag_ms=doc.get("max_reply_lag_ms"),
            )
        if kind == "probabilities":
            return Probabilities(
                doc["step"], doc["t"], doc["probabilities"], doc["eliminated"], doc.get("server_us")
            )
        if kind == "eliminated":
            return Eliminated(doc["condition"], doc["rule"], doc["step"], doc["t"], doc.get("phase"))
        if kind == "nominated":
            return Nominated(doc["condition"], doc["rule"], doc["step"], doc["t"], doc.get("phase"))
        if kind == "revoked":
            return Revoked(doc["condition"], doc["step"], doc["t"], doc["rule"])
        if kind == "prediction":
            return Prediction.from_json(doc)
        if kind == "reset":
            return Reset(doc["decision"], doc.get("reply_every"))
        if kind == "settings":
            return SettingsApplied(doc["decision"], doc.get("reply_every"))
        if kind == "error":
            return Error(doc["code"], doc["message"], doc.get("step"), doc.get("field"))
        if kind == "watching":
            return Watching(doc["session"], doc["model"], doc["conditions"], doc["decision"], doc["samples"])
        if kind == "sample":
            return ObservedSample(
                doc["step"],
                doc["t"],
                tuple(doc["position"]),
                tuple(doc["orientation"]),
            )
        if kind == "closed":
            return Closed(doc["code"], doc.get("reason", ""))
        if kind == "lagged":
            return Lagged(doc["skipped"])
        if kind == "lagging":
            return Lagging(
                doc["step"], doc["lag_ms"], doc["max_lag_ms"], doc["close_lag_ms"], doc["grace_s"]
            )
    except (KeyError, TypeError, ValueError):
        pass
    return Unknown(str(kind), doc)


@dataclass
class StreamState:
    """What a session (or watcher) knows after the frames received so far: the latest
    probabilities, the eliminated and nominated conditions, the latest prediction of the
    nominated condition. A reset clears it; a revoked nomination clears the nomination and
    its prediction."""

    session: Session | None = None
    step: int = 0
    t: float | None = None
    probabilities: dict[str, float] = field(default_factory=dict)
    eliminated: list[str] = field(default_factory=list)
    nominated: str | None = None
    prediction: Prediction | None = None

    def update(self, message: Message) -> None:
        if isinstance(message, Session):
            self.session = message
        elif isinstance(message, Probabilities):
            self.step, self.t = message.step, message.t
            self.probabilities = dict(message.probabilities)
            self.eliminated = list(message.eliminated)
        elif isinstance(message, Eliminated):
            if message.condition not in self.eliminated:
                self.eliminated.append(message.condition)
        elif isinstance(message, Nominated):
            self.nominated = message.condition
        elif isinstance(message, Revoked):
            if self.nominated == message.condition:
                self.nominated = None
                self.prediction = None
        elif isinstance(message, Prediction):
            # A rollout computed before a revocation may still arrive: keep only the
            # nominated condition's.
            if message.condition == self.nominated:
                self.prediction = message
        elif isinstance(message, (Reset, SettingsApplied)):
            self.clear()
        elif isinstance(message, Watching):
            self.step = message.samples

    def clear(self) -> None:
        self.step, self.t = 0, None
        self.probabilities, self.eliminated = {}, []
        self.nominated, self.prediction = None, None
