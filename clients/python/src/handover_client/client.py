"""`Client`: the REST API of a handover service (openapi.yaml), and the factories of its
streaming sessions and watchers (`stream`, `astream`, `watch`, `awatch`)."""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar, Union
from urllib.parse import quote

import httpx

from .errors import ApiError, FitFailed
from .messages import Prediction, parse_message
from .samples import SampleLike, TrajectoryLike, samples_json, training_set_json
from .types import (
    ClassifierState,
    Model,
    Readiness,
    Report,
    SessionInfo,
    TrainingSet,
    Trajectory,
)

if TYPE_CHECKING:  # the session modules import this one
    from .aio import AsyncStreamSession, AsyncWatcher
    from .messages import Message
    from .stream import StreamSession, Watcher

ClientT = TypeVar("ClientT", bound="Client")
PathLike = Union[str, "os.PathLike[str]"]

DECISION_PARAMETERS = ("warmup", "theta_elim", "rho_elim", "theta_nom", "rho_nom", "window", "sharpness")
"""Decision-rule parameters a session, an evaluation or a prediction can override."""


def decision_query(overrides: Mapping[str, Any]) -> dict[str, str]:
    """Decision overrides as query parameters; an unknown name is a `TypeError` here rather
    than a 400 from the service."""
    unknown = sorted(set(overrides) - set(DECISION_PARAMETERS))
    if unknown:
        raise TypeError(
            f"unknown decision parameter(s) {', '.join(unknown)}; known: {', '.join(DECISION_PARAMETERS)}"
        )
    return {k: json.dumps(v) for k, v in overrides.items() if v is not None}


class Client:
    """A handover service at `base_url` (`http://127.0.0.1:8080`). With `token`, every
    request (and stream) carries `Authorization: Bearer TOKEN`.

    Every error answer raises `ApiError`; network failures raise httpx's exceptions.
    Use it as a context manager, or call `close()`.
    """

    def __init__(self, base_url: str, token: str | None = None, timeout: float = 130.0) -> None:
        self.base_url = base_url.rstrip("/")
        self.token = token
        headers = {"authorization": f"Bearer {token}"} if token else {}
        self._http = httpx.Client(base_url=self.base_url, headers=headers, timeout=timeout)

    def close(self) -> None:
        self._http.close()

    def __enter__(self: ClientT) -> ClientT:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ plumbing

    def _request(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        response = self._http.request(method, path, **kwargs)
        if response.status_code >= 400:
            raise ApiError.from_response(response.status_code, response.reason_phrase, response.content)
        return response

    def _json(self, method: str, path: str, **kwargs: Any) -> Any:
        return self._request(method, path, **kwargs).json()

    @staticmethod
    def _name(name: str | None) -> dict[str, str]:
        return {"name": name} if name is not None else {}

    @staticmethod
    def _body(source: Mapping[str, Any] | PathLike) -> tuple[bytes, str]:
        """A JSON document (dict) or a `.json` / `.csv` file as a body and its media type."""
        if isinstance(source, Mapping):
            return json.dumps(source).encode(), "application/json"
        path = Path(source)
        media = "text/csv" if path.suffix.lower() == ".csv" else "application/json"
        return path.read_bytes(), media

    # ------------------------------------------------------------------ ops

    def health(self) -> dict[str, Any]:
        """`GET /healthz`: `{"status": "ok"}` while the process answers."""
        health: dict[str, Any] = self._json("GET", "/healthz")
        return health

    def ready(self) -> Readiness:
        """`GET /readyz`: models by status, training sets, model files not loaded."""
        return Readiness(**self._json("GET", "/readyz"))

    def metrics(self) -> str:
        """`GET /metrics`: the Prometheus text exposition."""
        return self._request("GET", "/metrics").text

    def openapi(self) -> str:
        """`GET /openapi.yaml`: the contract, as the server has it built in."""
        return self._request("GET", "/openapi.yaml").text

    # ------------------------------------------------------------------ training sets

    def upload_training_set(
        self, source: Mapping[str, Any] | PathLike, name: str | None = None
    ) -> TrainingSet:
        """`POST /v1/training-sets` with a training-set document (dict, SPEC 4's JSON form) or
        a `.json` or `.csv` file; `name` replaces the document's name."""
        body, media = self._body(source)
        doc = self._json(
            "POST",
            "/v1/training-sets",
            content=body,
            headers={"content-type": media},
            params=self._name(name),
        )
        return TrainingSet.from_json(doc)

    def upload_trajectories(
        self, conditions: Mapping[str, Iterable[TrajectoryLike]], name: str | None = None
    ) -> TrainingSet:
        """Uploads `{label: [trajectory, ...]}`, each trajectory `{"t": (n,), "position": (n, 3),
        "orientation": (n, 4) [w, x, y, z]}` arrays (numpy or lists), `{"samples": [...]}` or a
        list of samples. Shapes are checked before sending (`ValueError`)."""
        return self.upload_training_set(training_set_json(conditions, name))

    def training_sets(self) -> list[TrainingSet]:
        """`GET /v1/training-sets`."""
        return [TrainingSet.from_json(d) for d in self._json("GET", "/v1/training-sets")["items"]]

    def training_set(self, training_set_id: str) -> TrainingSet:
        """`GET /v1/training-sets/{id}`."""
        return TrainingSet.from_json(self._json("GET", f"/v1/training-sets/{_seg(training_set_id)}"))

    def delete_training_set(self, training_set_id: str) -> None:
        """`DELETE /v1/training-sets/{id}` (models fitted from it are kept)."""
        self._request("DELETE", f"/v1/training-sets/{_seg(training_set_id)}")

    def trajectory(self, training_set_id: str, index: int) -> Trajectory:
        """`GET /v1/training-sets/{id}/trajectories/{index}`: one trajectory's samples, `index`
        counting from 0 through the conditions in order."""
        return Trajectory.from_json(
            self._json("GET", f"/v1/training-sets/{_seg(training_set_id)}/trajectories/{int(index)}")
        )

    # ------------------------------------------------------------------ models

    def fit(
        self,
        training_set: str | TrainingSet,
        name: str | None = None,
        options: Mapping[str, Any] | None = None,
        *,
        wait: bool = True,
        progress: Callable[[Model], None] | None = None,
        poll_s: float = 0.5,
        timeout_s: float | None = None,
    ) -> Model:
        """`POST /v1/models`: fits a model of a stored training set with `options` (the
        `ModelOptionsInput` schema: `fit`, `similarity`, `decision`, `calibrate`).

        With `wait` (the default) polls until the fit is done, calling `progress(model)` at
        each poll, and returns the ready model; a fit that ends `failed` or `interrupted`
        raises `FitFailed`, one still running after `timeout_s` raises `TimeoutError`.
        Without `wait`, returns the `queued` model at once.
        """
        body: dict[str, Any] = {
            "training_set": training_set.id if isinstance(training_set, TrainingSet) else training_set
        }
        if name is not None:
            body["name"] = name
        if options is not None:
            body["options"] = dict(options)
        model = Model.from_json(self._json("POST", "/v1/models", json=body))
        if not wait:
            return model
        return self.wait(model.id, progress=progress, poll_s=poll_s, timeout_s=timeout_s, first=model)

    def wait(
        self,
        model_id: str,
        *,
        progress: Callable[[Model], None] | None = None,
        poll_s: float = 0.5,
        timeout_s: float | None = None,
        first: Model | None = None,
    ) -> Model:
        """Polls `GET /v1/models/{id}` until the model is no longer `queued` or `fitting`
        (see `fit`)."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        model = first or self.model(model_id)
        while True:
            if progress is not None:
                progress(model)
            if model.finished:
                break
            if deadline is not None and time.monotonic() >= deadline:
                raise TimeoutError(f"model {model_id} still {model.status} after {timeout_s} s")
            time.sleep(poll_s)
            model = self.model(model_id)
        if model.status != "ready":
            raise FitFailed(model)
        return model

    def models(self) -> list[Model]:
        """`GET /v1/models`: every model in any status."""
        return [Model.from_json(d) for d in self._json("GET", "/v1/models")["items"]]

    def model(self, model_id: str) -> Model:
        """`GET /v1/models/{id}`."""
        return Model.from_json(self._json("GET", f"/v1/models/{_seg(model_id)}"))

    def delete_model(self, model_id: str) -> None:
        """`DELETE /v1/models/{id}` (a running fit's result is discarded)."""
        self._request("DELETE", f"/v1/models/{_seg(model_id)}")

    def export_model(self, model_id: str, path: PathLike | None = None) -> dict[str, Any]:
        """`GET /v1/models/{id}/export`: the model file (a dict); written to `path` as well
        when given."""
        response = self._request("GET", f"/v1/models/{_seg(model_id)}/export")
        if path is not None:
            Path(path).write_bytes(response.content)
        model_file: dict[str, Any] = response.json()
        return model_file

    def import_model(self, model_file: Mapping[str, Any] | PathLike, name: str | None = None) -> Model:
        """`POST /v1/models/import`: a model file (dict or path) stored under a new id, ready."""
        body, _ = self._body(model_file)
        doc = self._json(
            "POST",
            "/v1/models/import",
            content=body,
            headers={"content-type": "application/json"},
            params=self._name(name),
        )
        return Model.from_json(doc)

    def evaluate(self, model_id: str, test_set: Mapping[str, Any] | PathLike, **decision: Any) -> Report:
        """`POST /v1/models/{id}/evaluate`: labelled test trajectories (a training-set document
        or a `.json` / `.csv` file) through the streaming classifier; SPEC 7's metrics.
        Keyword arguments override decision parameters (`theta_nom=0.8`)."""
        body, media = self._body(test_set)
        doc = self._json(
            "POST",
            f"/v1/models/{_seg(model_id)}/evaluate",
            content=body,
            headers={"content-type": media},
            params=decision_query(decision),
        )
        return Report.from_json(doc)

    def predict(self, model_id: str, samples: Iterable[SampleLike], **decision: Any) -> PredictResult:
        """`POST /v1/models/{id}/predict`: a partial trajectory (oldest first) through a fresh
        classifier; its state, events and, once nominated, the prediction."""
        body: dict[str, Any] = {"samples": samples_json(samples)}
        if decision:
            decision_query(decision)  # names checked
            body["decision"] = decision
        doc = self._json("POST", f"/v1/models/{_seg(model_id)}/predict", json=body)
        return PredictResult.from_json(doc)

    # ------------------------------------------------------------------ sessions

    def sessions(self) -> list[SessionInfo]:
        """`GET /v1/sessions`: the open streaming sessions, oldest first."""
        return [SessionInfo(**d) for d in self._json("GET", "/v1/sessions")["items"]]

    def stream(self, model_id: str, *, reconnect: bool = False, **decision: Any) -> StreamSession:
        """Opens a streaming session on a ready model (blocking API); keyword arguments
        override decision parameters for the session. With `reconnect`, a lost connection
        (or a server restart) is reopened and the current trajectory re-sent (`StreamSession`)."""
        from .stream import StreamSession

        return StreamSession(
            self._ws_url(f"/v1/models/{_seg(model_id)}/stream"),
            self._ws_headers(),
            decision_query(decision),
            reconnect=reconnect,
        )

    def astream(self, model_id: str, *, reconnect: bool = False, **decision: Any) -> AsyncStreamSession:
        """The asyncio counterpart of `stream`: `async with client.astream("demo") as s:`."""
        from .aio import AsyncStreamSession

        return AsyncStreamSession(
            self._ws_url(f"/v1/models/{_seg(model_id)}/stream"),
            self._ws_headers(),
            decision_query(decision),
            reconnect=reconnect,
        )

    def watch(self, session_id: str) -> Watcher:
        """A read-only copy of an open session (`GET /v1/sessions/{id}/watch`), blocking API."""
        from .stream import Watcher

        return Watcher(self._ws_url(f"/v1/sessions/{_seg(session_id)}/watch"), self._ws_headers())

    def awatch(self, session_id: str) -> AsyncWatcher:
        """The asyncio counterpart of `watch`."""
        from .aio import AsyncWatcher

        return AsyncWatcher(self._ws_url(f"/v1/sessions/{_seg(session_id)}/watch"), self._ws_headers())

    def _ws_url(self, path: str) -> str:
        if self.base_url.startswith("https://"):
            return "wss://" + self.base_url[len("https://") :] + path
        if self.base_url.startswith("http://"):
            return "ws://" + self.base_url[len("http://") :] + path
        return self.base_url + path

    def _ws_headers(self) -> dict[str, str]:
        return {"authorization": f"Bearer {self.token}"} if self.token else {}


@dataclass(frozen=True)
class PredictResult:
    """`POST /v1/models/{id}/predict`'s answer: the classifier `state` after the last sample,
    every elimination and nomination (`events`, `Eliminated` / `Nominated`) and the
    `prediction` (`None` before a nomination)."""

    state: ClassifierState
    events: list[Message]
    prediction: Prediction | None
    raw: dict[str, Any] = field(repr=False, compare=False)

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> PredictResult:
        prediction = doc.get("prediction")
        return cls(
            ClassifierState(**doc["state"]),
            [parse_message(e) for e in doc["events"]],
            Prediction.from_json(prediction) if prediction else None,
            doc,
        )


def _seg(value: str) -> str:
    """One path segment, escaped."""
    return quote(str(value), safe="")
