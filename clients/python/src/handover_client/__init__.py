"""Python client of the handover service.

    from handover_client import Client

    with Client("http://127.0.0.1:8080") as client:
        with client.stream("demo") as session:
            session.send(0.0, [0.2, -0.2, 0.9], [1, 0, 0, 0])

`Client` covers the REST API (training sets, models, evaluation, prediction, export and
import, sessions, health); `Client.stream` / `Client.astream` open streaming sessions and
`Client.watch` / `Client.awatch` watchers, whose frames are the typed messages below.
Conventions are the service's: metres, seconds, quaternions `[w, x, y, z]`.
"""

from .client import DECISION_PARAMETERS, Client, PredictResult
from .errors import (
    ApiError,
    ConnectionLost,
    FieldError,
    FitFailed,
    IdleTimeout,
    InternalServerError,
    MessageTooBig,
    RateLimited,
    ServerOverloaded,
    ServerShuttingDown,
    StreamClosed,
    UnsupportedData,
)
from .messages import (
    Closed,
    Eliminated,
    Error,
    Lagged,
    Lagging,
    Message,
    Nominated,
    ObservedSample,
    PredictedPose,
    Prediction,
    Probabilities,
    Reset,
    Revoked,
    Session,
    SettingsApplied,
    StreamState,
    Unknown,
    Watching,
    parse_message,
)
from .samples import sample_json, training_set_json, trajectory_json
from .types import (
    ClassifierState,
    ConditionMetrics,
    ConditionSummary,
    Model,
    Readiness,
    Report,
    Sample,
    SessionInfo,
    TrainingSet,
    Trajectory,
)

__all__ = [
    "DECISION_PARAMETERS",
    "ApiError",
    "ClassifierState",
    "Client",
    "Closed",
    "ConditionMetrics",
    "ConditionSummary",
    "ConnectionLost",
    "Eliminated",
    "Error",
    "FieldError",
    "FitFailed",
    "IdleTimeout",
    "InternalServerError",
    "Lagged",
    "Lagging",
    "Message",
    "MessageTooBig",
    "Model",
    "Nominated",
    "ObservedSample",
    "PredictResult",
    "PredictedPose",
    "Prediction",
    "Probabilities",
    "RateLimited",
    "Readiness",
    "Report",
    "Reset",
    "Revoked",
    "Sample",
    "ServerOverloaded",
    "ServerShuttingDown",
    "Session",
    "SessionInfo",
    "SettingsApplied",
    "StreamClosed",
    "StreamState",
    "TrainingSet",
    "Trajectory",
    "Unknown",
    "UnsupportedData",
    "Watching",
    "parse_message",
    "sample_json",
    "training_set_json",
    "trajectory_json",
]
__version__ = "0.1.0"
