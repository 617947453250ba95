"""Typed views of the REST resources (openapi.yaml `components/schemas`).

Each dataclass keeps the fields a client acts on; `raw` is the whole JSON document as the
service sent it, for everything else. Conventions: positions `[x, y, z]` in metres,
orientations `[w, x, y, z]` (Hamilton, body to world), times in seconds.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class Sample:
    """One pose sample: `t` seconds, `position` `[x, y, z]` metres, `orientation` `[w, x, y, z]`."""

    t: float
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]

    def to_json(self) -> dict[str, Any]:
        return {"t": self.t, "position": list(self.position), "orientation": list(self.orientation)}

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> Sample:
        return cls(float(doc["t"]), _tuple3(doc["position"]), _tuple4(doc["orientation"]))


@dataclass(frozen=True)
class ConditionSummary:
    label: str
    trajectories: int
    samples: int
    median_rate_hz: float


@dataclass(frozen=True)
class TrainingSet:
    """A stored training set (`TrainingSet` schema)."""

    id: str
    name: str
    created_at: str
    conditions: list[ConditionSummary]
    trajectories: int
    samples: int
    raw: dict[str, Any] = field(repr=False, compare=False)

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> TrainingSet:
        return cls(
            id=doc["id"],
            name=doc["name"],
            created_at=doc["created_at"],
            conditions=[ConditionSummary(**c) for c in doc["conditions"]],
            trajectories=doc["trajectories"],
            samples=doc["samples"],
            raw=doc,
        )


@dataclass(frozen=True)
class Trajectory:
    """One trajectory of a stored training set (`Trajectory` schema)."""

    training_set: str
    index: int
    condition: str
    id: str
    samples: list[Sample]

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> Trajectory:
        return cls(
            training_set=doc["training_set"],
            index=doc["index"],
            condition=doc["condition"],
            id=doc["id"],
            samples=[Sample.from_json(s) for s in doc["samples"]],
        )


@dataclass(frozen=True)
class Model:
    """A model in any status (`ModelResource` schema). `options`, `decision`, `calibration`
    and `conditions` are the JSON objects of the schema of the same name."""

    id: str
    name: str
    training_set: str | None
    status: str
    progress: float
    created_at: str
    updated_at: str
    error: str | None
    options: dict[str, Any]
    decision: dict[str, Any] | None
    calibration: dict[str, Any] | None
    fit_seconds: float | None
    conditions: list[dict[str, Any]]
    raw: dict[str, Any] = field(repr=False, compare=False)

    @property
    def labels(self) -> list[str]:
        """Condition labels of a ready model, in the model's order."""
        return [c["label"] for c in self.conditions]

    @property
    def finished(self) -> bool:
        """No longer `queued` or `fitting`."""
        return self.status not in ("queued", "fitting")

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> Model:
        return cls(
            **{k: doc[k] for k in _MODEL_FIELDS},
            raw=doc,
        )


_MODEL_FIELDS = [
    "id",
    "name",
    "training_set",
    "status",
    "progress",
    "created_at",
    "updated_at",
    "error",
    "options",
    "decision",
    "calibration",
    "fit_seconds",
    "conditions",
]


@dataclass(frozen=True)
class ConditionMetrics:
    label: str
    n: int
    accuracy: float
    mean_nomination_fraction: float


@dataclass(frozen=True)
class Report:
    """An evaluation on labelled test trajectories (`Report` schema, SPEC 7's metrics); the
    metrics not listed here are in `raw`."""

    n_test: int
    accuracy: float
    mean_nomination_fraction: float
    accuracy_at: dict[str, float]
    nominated_fraction: float
    nomination_precision: float
    final_position_error_m: float | None
    final_rotation_error_deg: float | None
    per_condition: list[ConditionMetrics]
    settings: dict[str, Any]
    raw: dict[str, Any] = field(repr=False, compare=False)

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> Report:
        return cls(
            n_test=doc["n_test"],
            accuracy=doc["accuracy"],
            mean_nomination_fraction=doc["mean_nomination_fraction"],
            accuracy_at=doc["accuracy_at"],
            nominated_fraction=doc["nominated_fraction"],
            nomination_precision=doc["nomination_precision"],
            final_position_error_m=doc["final_position_error_m"],
            final_rotation_error_deg=doc["final_rotation_error_deg"],
            per_condition=[ConditionMetrics(**c) for c in doc["per_condition"]],
            settings=doc["settings"],
            raw=doc,
        )


@dataclass(frozen=True)
class ClassifierState:
    """The classifier's state after the latest sample (`ClassifierState` schema)."""

    step: int
    t: float | None
    probabilities: dict[str, float]
    eliminated: list[str]
    nominated: str | None
    answer: str | None
    phase: float | None


@dataclass(frozen=True)
class SessionInfo:
    """An open streaming session (`SessionList` item)."""

    id: str
    model: str
    opened_at: str
    samples: int
    watchers: int
    links: dict[str, str]


@dataclass(frozen=True)
class Readiness:
    """`GET /readyz`: models by status, training sets, files not loaded at start-up."""

    status: str
    models: dict[str, int]
    training_sets: int
    skipped_files: list[dict[str, str]]


def _tuple3(v: Any) -> tuple[float, float, float]:
    x, y, z = v
    return (float(x), float(y), float(z))


def _tuple4(v: Any) -> tuple[float, float, float, float]:
    w, x, y, z = v
    return (float(w), float(x), float(y), float(z))
