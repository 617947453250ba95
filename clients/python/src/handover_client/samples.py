"""Samples and training sets from Python values: dicts, `Sample`s, `(t, position,
orientation)` tuples, or per-trajectory arrays `t` (n,), `position` (n, 3), `orientation`
(n, 4) `[w, x, y, z]` (numpy arrays or nested sequences; numpy itself is never needed).

Shapes and finiteness are checked here, naming the trajectory and sample, so a mistake is
reported before anything is sent; the service checks everything else (unit quaternions,
increasing `t`) and answers 422 with JSON pointers.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from .types import Sample

SampleLike = Sample | Mapping[str, Any] | Sequence[Any]
"""A `Sample`, a `{"t", "position", "orientation"}` dict, or a `(t, position, orientation)`."""


def _tolist(value: Any) -> Any:
    """numpy arrays (and scalars) as Python lists (floats), anything else unchanged."""
    tolist = getattr(value, "tolist", None)
    return tolist() if callable(tolist) else value


def _vector(value: Any, n: int, what: str) -> list[float]:
    value = _tolist(value)
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence) or len(value) != n:
        raise ValueError(f"{what} must have {n} numbers, got {value!r}")
    out = []
    for x in value:
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            raise ValueError(f"{what} must have {n} numbers, got {value!r}")
        if not math.isfinite(x):
            raise ValueError(f"{what} has a non-finite number: {value!r}")
        out.append(float(x))
    return out


def _time(value: Any, what: str) -> float:
    value = _tolist(value)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{what} must be a finite number of seconds, got {value!r}")
    return float(value)


def sample_json(t: Any, position: Any, orientation: Any, where: str = "sample") -> dict[str, Any]:
    """The wire form of one sample, checked: `t` seconds, `position` 3 numbers (metres),
    `orientation` 4 numbers `[w, x, y, z]`."""
    return {
        "t": _time(t, f"{where}: t"),
        "position": _vector(position, 3, f"{where}: position"),
        "orientation": _vector(orientation, 4, f"{where}: orientation [w, x, y, z]"),
    }


def to_sample_json(sample: SampleLike, where: str = "sample") -> dict[str, Any]:
    """Any `SampleLike` as its wire form."""
    if isinstance(sample, Sample):
        return sample_json(sample.t, sample.position, sample.orientation, where)
    if isinstance(sample, Mapping):
        missing = [k for k in ("t", "position", "orientation") if k not in sample]
        if missing:
            raise ValueError(f"{where} lacks {', '.join(missing)}")
        return sample_json(sample["t"], sample["position"], sample["orientation"], where)
    sample = _tolist(sample)
    if isinstance(sample, Sequence) and len(sample) == 3:
        return sample_json(sample[0], sample[1], sample[2], where)
    raise ValueError(f"{where} must be a Sample, a dict or (t, position, orientation), got {sample!r}")


def samples_json(samples: Iterable[SampleLike], where: str = "samples") -> list[dict[str, Any]]:
    return [to_sample_json(s, f"{where}[{i}]") for i, s in enumerate(samples)]


def trajectory_json(
    t: Any, position: Any, orientation: Any, where: str = "trajectory"
) -> list[dict[str, Any]]:
    """The samples of one trajectory from arrays `t` (n,), `position` (n, 3) and
    `orientation` (n, 4) `[w, x, y, z]`."""
    t, position, orientation = _tolist(t), _tolist(position), _tolist(orientation)
    for name, value in (("t", t), ("position", position), ("orientation", orientation)):
        if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
            raise ValueError(f"{where}: {name} must be an array, got {type(value).__name__}")
    if not (len(t) == len(position) == len(orientation)):
        raise ValueError(
            f"{where}: t, position and orientation must have one row per sample, "
            f"got {len(t)}, {len(position)} and {len(orientation)}"
        )
    return [sample_json(t[i], position[i], orientation[i], f"{where}, sample {i}") for i in range(len(t))]


TrajectoryLike = Mapping[str, Any] | Sequence[Any]
"""A trajectory: a dict with `t`, `position`, `orientation` arrays (and optionally `id`), a
dict with `samples`, or a sequence of `SampleLike`."""


def training_set_json(
    conditions: Mapping[str, Iterable[TrajectoryLike]], name: str | None = None
) -> dict[str, Any]:
    """A training-set document (SPEC 4's JSON form) from `{label: [trajectory, ...]}`, each
    trajectory a `TrajectoryLike`."""
    doc_conditions = []
    for label, trajectories in conditions.items():
        doc_trajectories = []
        for j, trajectory in enumerate(trajectories):
            where = f"condition {label!r}, trajectory {j}"
            entry: dict[str, Any] = {}
            if isinstance(trajectory, Mapping):
                if "id" in trajectory:
                    entry["id"] = str(trajectory["id"])
                if "samples" in trajectory:
                    entry["samples"] = samples_json(trajectory["samples"], where)
                elif all(k in trajectory for k in ("t", "position", "orientation")):
                    entry["samples"] = trajectory_json(
                        trajectory["t"], trajectory["position"], trajectory["orientation"], where
                    )
                else:
                    raise ValueError(f"{where}: give samples, or t, position and orientation arrays")
            else:
                entry["samples"] = samples_json(trajectory, where)
            doc_trajectories.append(entry)
        doc_conditions.append({"label": str(label), "trajectories": doc_trajectories})
    doc: dict[str, Any] = {"conditions": doc_conditions}
    if name is not None:
        doc["name"] = name
    return doc
