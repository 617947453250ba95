"""Exceptions: one for every problem+json answer of the REST API, one family for the
close codes of a streaming session (README "Stream poses over a WebSocket")."""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

from .types import Model

PROBLEM_PREFIX = "urn:handover:problem:"


@dataclass(frozen=True)
class FieldError:
    """One offending field of a request: RFC 6901 `pointer` into the body (`?name` for a
    query parameter), what is wrong, and for CSV bodies the 1-based `line`."""

    pointer: str
    detail: str
    line: int | None = None


class ApiError(Exception):
    """An error answer of the service (RFC 9457 problem document, `application/problem+json`).

    `type` is `urn:handover:problem:{kind}` (`kind` is the part after the prefix), `errors`
    lists each offending field, `omitted` counts those beyond the list. An answer that is not
    a problem document (a proxy's HTML page, say) gets `type` `about:blank` and its body as
    `detail`.
    """

    def __init__(
        self,
        status: int,
        type: str,
        title: str,
        detail: str,
        errors: list[FieldError] | None = None,
        omitted: int = 0,
    ) -> None:
        self.status = status
        self.type = type
        self.title = title
        self.detail = detail
        self.errors = errors or []
        self.omitted = omitted
        super().__init__(f"{status} {title}: {detail}")

    @property
    def kind(self) -> str:
        """`validation`, `not-found`, `model-not-ready`, ... (the `type` without its prefix)."""
        return self.type.removeprefix(PROBLEM_PREFIX)

    @classmethod
    def from_response(cls, status: int, reason: str, body: bytes) -> ApiError:
        try:
            doc = json.loads(body)
        except ValueError:
            doc = None
        if not isinstance(doc, dict) or "type" not in doc:
            text = body.decode("utf-8", "replace").strip()
            return cls(status, "about:blank", reason, text or reason)
        errors = [
            FieldError(str(e.get("pointer", "")), str(e.get("detail", "")), e.get("line"))
            for e in doc.get("errors") or []
            if isinstance(e, dict)
        ]
        return cls(
            int(doc.get("status", status)),
            str(doc["type"]),
            str(doc.get("title", reason)),
            str(doc.get("detail", "")),
            errors,
            int(doc.get("omitted", 0)),
        )


class FitFailed(Exception):
    """A fit that ended `failed` or `interrupted`; `model` is its final resource."""

    def __init__(self, model: Model) -> None:
        self.model = model
        super().__init__(f"fit of {model.id} ended {model.status}: {model.error}")


class StreamClosed(Exception):
    """The service closed a streaming session or watcher; `code` is the WebSocket close code
    (1006 when the connection was lost without a close frame)."""

    def __init__(self, code: int, reason: str = "") -> None:
        self.code = code
        self.reason = reason
        super().__init__(f"closed with {code}" + (f": {reason}" if reason else ""))


class ServerShuttingDown(StreamClosed):
    """1001: the server is shutting down."""


class UnsupportedData(StreamClosed):
    """1003: a binary frame was sent; the protocol is JSON text."""


class MessageTooBig(StreamClosed):
    """1009: a message over the session's `max_message_bytes` (1 MiB)."""


class InternalServerError(StreamClosed):
    """1011: the server failed."""


class IdleTimeout(StreamClosed):
    """4408: no message for the session's `idle_timeout_s`."""


class RateLimited(StreamClosed):
    """4429: more samples (a batch counts its samples) or messages per second than the
    session's `max_messages_per_s`."""


class ServerOverloaded(StreamClosed):
    """1013 (try again later): the session's replies fell too far behind its samples (see
    `Lagging`); new sessions may be refused with 503 `overloaded` for a while."""


class ConnectionLost(StreamClosed):
    """1006: the connection ended without a close frame (network failure, or a client that
    took no frame for the idle timeout)."""


CLOSE_CODES: dict[int, type[StreamClosed]] = {
    1001: ServerShuttingDown,
    1003: UnsupportedData,
    1006: ConnectionLost,
    1009: MessageTooBig,
    1011: InternalServerError,
    1013: ServerOverloaded,
    4408: IdleTimeout,
    4429: RateLimited,
}


def closed_error(code: int, reason: str) -> StreamClosed:
    """The exception for close code `code`."""
    return CLOSE_CODES.get(code, StreamClosed)(code, reason)


def problem_from_handshake(exc: Any) -> ApiError | None:
    """The problem document of a refused WebSocket upgrade (404, 409, 401, 503, ...), from a
    `websockets.exceptions.InvalidStatus`; `None` for any other exception."""
    response = getattr(exc, "response", None)
    status = getattr(response, "status_code", None)
    if response is None or status is None:
        return None
    return ApiError.from_response(
        int(status), str(getattr(response, "reason_phrase", "")), bytes(response.body or b"")
    )
