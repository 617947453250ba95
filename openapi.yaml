openapi: 3.1.0
jsonSchemaDialect: https://json-schema.org/draft/2020-12/schema
info:
  title: handover
  version: 0.1.0
  summary: Gaussian-process models of human handover trajectories; early classification of pose streams.
  description: |
    The `handover` service learns one Gaussian-process model per *condition* (a handover
    configuration such as `b-l`: bottom grasp, handed over to the left) from recorded 6D hand
    trajectories, classifies a partial hand-pose trajectory as early as possible, and predicts
    the rest of the trajectory and the final hand pose with uncertainty (Lang et al., *Object
    Handover Prediction using Gaussian Processes clustered with Trajectory Classification*).

    ## Workflow

    1. Upload a training set: `POST /v1/training-sets` with the JSON form (`application/json`)
       or the CSV form (`text/csv`). The answer (201) is the stored set with its id.
    2. Start a fit: `POST /v1/models` with `{"training_set": "<id>"}` and optional `options`.
       The answer is 202 at once, with the model resource in status `queued` and a `Location`.
    3. Poll `GET /v1/models/{id}` until `status` is `ready` (or `failed`); `progress` goes
       from 0 to 1 while `fitting`.
    4. Use the ready model: `POST /v1/models/{id}/evaluate` (labelled test trajectories, SPEC 7
       metrics), `POST /v1/models/{id}/predict` (a partial trajectory: classifier state, events,
       and the predicted rest once a condition is nominated), `GET /v1/models/{id}/export` (the
       model file) and `POST /v1/models/import` (a model file from elsewhere, ready at once under
       a new id). Any of these on a model that is not `ready` answers 409.

    ## Conventions

    - Positions `[x, y, z]` are in metres (world frame); orientations are Hamilton unit
      quaternions `[w, x, y, z]`, body-to-world; times `t` are in seconds.
    - Input quaternions whose norm is within 1e-3 of 1 are normalised silently; any other
      norm, a zero quaternion or a non-finite number is a validation error (422) naming the
      sample by JSON pointer.
    - Velocity outputs are ordered `[rot x, rot y, rot z, trans x, trans y, trans z]`, per second.
    - JSON cannot carry NaN or infinity: a number that may be undefined is `null`.
    - Every response carries an `X-Request-Id` header (taken from the request when it has one).

    ## Errors

    Every error (4xx, 5xx), including unknown routes (404), wrong methods (405), timeouts (408)
    and oversized bodies (413), is an RFC 9457 problem document, media type
    `application/problem+json`, see the `Problem` schema. `type` is
    `urn:handover:problem:{kind}`; input errors list each offending field in `errors` by
    RFC 6901 pointer into the request body (with the 1-based `line` for CSV bodies; query
    parameters are named `?name`).

    ## Limits

    - Request body: at most `HANDOVER_MAX_BODY_BYTES` bytes (default 64 MiB, 67108864);
      larger bodies answer 413.
    - Fit queue: at most `HANDOVER_FIT_QUEUE` fits (default 8) wait for a worker; beyond that
      `POST /v1/models` answers 429.
    - Request time: at most `HANDOVER_REQUEST_TIMEOUT_S` seconds (default 120); slower
      requests answer 408, and their evaluation, import or parse stops (within about a second)
      instead of running on unseen. A client that hangs up stops its request's work the same
      way.
    - Bodies larger than 256 KiB (or of unannounced length) are read at most
      `HANDOVER_COMPUTE_SLOTS` at a time; others wait before being read.
    - `POST /v1/models/{id}/predict` takes 1 to 20000 samples per request.
    - Training sets: at most 64 conditions, 1000 trajectories per condition, 20000 samples per
      trajectory and 2000000 samples in all; a validation error lists at most 100 issues and
      counts the rest in `omitted`.
servers:
  - url: http://127.0.0.1:8080
    description: Default address of `handover serve`.
tags:
  - name: ops
    description: Liveness, readiness, metrics and this contract.
  - name: training-sets
    description: Uploaded training sets.
  - name: models
    description: Fitted models, their fits, export and import.
  - name: inference
    description: Evaluation and prediction with a ready model; streaming sessions and watching them.
  - name: view
    description: The browser view of sessions.

paths:
  /healthz:
    get:
      tags: [ops]
      operationId: healthz
      summary: Liveness
      description: The process answers.
      responses:
        '403':
          $ref: '#/components/responses/Forbidden'
        '200':
          description: The process is alive.
          headers:
            X-Request-Id:
              $ref: '#/components/headers/X-Request-Id'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Health'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '500':
          $ref: '#/components/responses/InternalError'

  /readyz:
    get:
      tags: [ops]
      operationId: readyz
      summary: Readiness
      description: >
        The registry is loaded: counts of models by status and of training sets, and the files
        of the models directory that were not loaded at start-up.
      responses:
        '403':
          $ref: '#/components/responses/Forbidden'
        '200':
          description: Ready.
          headers:
            X-Request-Id:
              $ref: '#/components/headers/X-Request-Id'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Readiness'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '500':
          $ref: '#/components/responses/InternalError'

  /metrics:
    get:
      tags: [ops]
      operationId: metrics
      summary: Prometheus metrics
      description: >
        Prometheus text exposition format 0.0.4 (`text/plain; version=0.0.4; charset=utf-8`):
        requests by method, route template and status, request time, fit queue and fit
        outcomes, models by status, samples classified.
      responses:
        '403':
          $ref: '#/components/responses/Forbidden'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '200':
          description: The metrics.
          headers:
            X-Request-Id:
              $ref: '#/components/headers/X-Request-Id'
          content:
            text/plain:
              schema:
                type: string
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '500':
          $ref: '#/components/responses/InternalError'

  /openapi.yaml:
    get:
      tags: [ops]
      operationId: openapi
      summary: This contract
      description: This OpenAPI document, as built into the server.
      responses:
        '403':
          $ref: '#/components/responses/Forbidden'
        '200':
          description: The OpenAPI document.
          headers:
            X-Request-Id:
              $ref: '#/components/headers/X-Request-Id'
          content:
            application/yaml:
              schema:
                description: This document, as YAML.
                type: object
                required: [openapi, info, paths]
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '500':
          $ref: '#/components/responses/InternalError'

  /v1/training-sets:
    post:
      tags: [training-sets]
      operationId: createTrainingSet
      summary: Upload a training set
      description: >
        Validates and stores a training set (SPEC 4), in the JSON form or the CSV form. Every
        problem is reported at once (422), each with the JSON pointer of the offending field
        (for CSV: into the equivalent JSON document, plus the line).
      parameters:
        - $ref: '#/components/parameters/Name'
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/TrainingSetDoc'
          text/csv:
            schema:
              $ref: '#/components/schemas/TrainingSetCsv'
      responses:
        '403':
          $ref: '#/components/responses/Forbidden'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '201':
          description: Stored.
          headers:
            Location:
              $ref: '#/components/headers/Location'
            X-Request-Id:
              $ref: '#/components/headers/X-Request-Id'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/TrainingSet'
        '400':
          $ref: '#/components/responses/BadRequest'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '413':
          $ref: '#/components/responses/PayloadTooLarge'
        '415':
          $ref: '#/components/responses/UnsupportedMediaType'
        '422':
          $ref: '#/components/responses/ValidationFailed'
        '500':
          $ref: '#/components/responses/InternalError'
    get:
      tags: [training-sets]
      operationId: listTrainingSets
      summary: List training sets
      responses:
        '403':
          $ref: '#/components/responses/Forbidden'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '200':
          description: Every stored training set, by id.
          headers:
            X-Request-Id:
              $ref: '#/components/headers/X-Request-Id'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/TrainingSetList'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '500':
          $ref: '#/components/responses/InternalError'

  /v1/training-sets/{id}:
    parameters:
      - $ref: '#/components/parameters/TrainingSetId'
    get:
      tags: [training-sets]
      operationId: getTrainingSet
      summary: Get a training set
      responses:
        '403':
          $ref: '#/components/responses/Forbidden'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '200':
          description: The training set's summary.
          headers:
            X-Request-Id:
              $ref: '#/components/headers/X-Request-Id'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/TrainingSet'
        '404':
          $ref: '#/components/responses/NotFound'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '500':
          $ref: '#/components/responses/InternalError'
    delete:
      tags: [training-sets]
      operationId: deleteTrainingSet
      summary: Delete a training set
      description: Models fitted from it are kept.
      responses:
        '403':
          $ref: '#/components/responses/Forbidden'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '204':
          description: Deleted.
          headers:
            X-Request-Id:
              $ref: '#/components/headers/X-Request-Id'
        '404':
          $ref: '#/components/responses/NotFound'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '500':
          $ref: '#/components/responses/InternalError'

  /v1/training-sets/{id}/trajectories/{index}:
    parameters:
      - $ref: '#/components/parameters/TrainingSetId'
      - name: index
        in: path
        required: true
        description: Position of the trajectory in the set, counting from 0 through the conditions in order.
        schema:
          type: integer
          minimum: 0
    get:
      tags: [training-sets]
      operationId: getTrajectory
      summary: One trajectory's samples
      description: What a replay client streams (the `/view` page does).
      responses:
        '403':
          $ref: '#/components/responses/Forbidden'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '200':
          description: The trajectory, validated (orientations sign-continuous).
          headers:
            X-Request-Id:
              $ref: '#/components/headers/X-Request-Id'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Trajectory'
        '400':
          $ref: '#/components/responses/BadRequest'
        '404':
          $ref: '#/components/responses/NotFound'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '500':
          $ref: '#/components/responses/InternalError'

  /v1/models:
    post:
      tags: [models]
      operationId: createModel
      summary: Start a fit
      description: >
        Queues the fit of a model from a stored training set and answers 202 at once with the
        model resource (status `queued`). Poll the `Location` until `status` is `ready` or
        `failed`. Options are checked before queueing (422); a full fit queue answers 429.
        A fit whose largest possible model (`min(max_points, samples)` GP inputs per
        condition) is over the memory budget answers 422 with both numbers; a fitted model
        over it, or one whose file would not read back, is `failed` with the reason.
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/CreateModel'
      responses:
        '403':
          $ref: '#/components/responses/Forbidden'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '202':
          description: Fit queued.
          headers:
            Location:
              $ref: '#/components/headers/Location'
            Retry-After:
              description: Seconds to wait before polling the model.
              schema:
                type: integer
                minimum: 0
            X-Request-Id:
              $ref: '#/components/headers/X-Request-Id'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ModelResource'
        '400':
          $ref: '#/components/responses/BadRequest'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '413':
          $ref: '#/components/responses/PayloadTooLarge'
        '415':
          $ref: '#/components/responses/UnsupportedMediaType'
        '422':
          $ref: '#/components/responses/ValidationFailed'
        '429':
          $ref: '#/components/responses/FitQueueFull'
        '500':
          $ref: '#/components/responses/InternalError'
    get:
      tags: [models]
      operationId: listModels
      summary: List models
      responses:
        '403':
          $ref: '#/components/responses/Forbidden'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '200':
          description: Every model, in any status, by id.
          headers:
            X-Request-Id:
              $ref: '#/components/headers/X-Request-Id'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ModelList'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '500':
          $ref: '#/components/responses/InternalError'

  /v1/models/import:
    post:
      tags: [models]
      operationId: importModel
      summary: Import a model file
      description: >
        Stores a model file (as returned by `GET /v1/models/{id}/export`) under a new id,
        ready at once. A file of another `format_version`, or one that is not internally
        consistent, answers 422; a body that is not a model file answers 400. A model whose
        estimated memory (from the sizes the file declares, before anything is built) is over
        `--max-model-bytes`, or over what `--max-models-bytes` leaves, answers 413 with both
        numbers.
      parameters:
        - $ref: '#/components/parameters/Name'
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/ModelFile'
      responses:
        '403':
          $ref: '#/components/responses/Forbidden'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '201':
          description: Imported.
          headers:
            Location:
              $ref: '#/components/headers/Location'
            X-Request-Id:
              $ref: '#/components/headers/X-Request-Id'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ModelResource'
        '400':
          $ref: '#/components/responses/BadRequest'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '413':
          $ref: '#/components/responses/PayloadTooLarge'
        '415':
          $ref: '#/components/responses/UnsupportedMediaType'
        '422':
          $ref: '#/components/responses/ValidationFailed'
        '500':
          $ref: '#/components/responses/InternalError'

  /v1/models/{id}:
    parameters:
      - $ref: '#/components/parameters/ModelId'
    get:
      tags: [models]
      operationId: getModel
      summary: Get a model
      description: The model resource in any status; poll it while a fit is `queued` or `fitting`.
      responses:
        '403':
          $ref: '#/components/responses/Forbidden'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '200':
          description: The model.
          headers:
            X-Request-Id:
              $ref: '#/components/headers/X-Request-Id'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ModelResource'
        '404':
          $ref: '#/components/responses/NotFound'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '500':
          $ref: '#/components/responses/InternalError'
    delete:
      tags: [models]
      operationId: deleteModel
      summary: Delete a model
      description: A running fit is stopped (within about a second) and nothing of it is kept.
      responses:
        '403':
          $ref: '#/components/responses/Forbidden'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '204':
          description: Deleted.
          headers:
            X-Request-Id:
              $ref: '#/components/headers/X-Request-Id'
        '404':
          $ref: '#/components/responses/NotFound'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '500':
          $ref: '#/components/responses/InternalError'

  /v1/models/{id}/export:
    parameters:
      - $ref: '#/components/parameters/ModelId'
    get:
      tags: [models]
      operationId: exportModel
      summary: Export a ready model
      description: The model file as stored, for `POST /v1/models/import` elsewhere.
      responses:
        '403':
          $ref: '#/components/responses/Forbidden'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '200':
          description: The model file.
          headers:
            Content-Disposition:
              description: '`attachment; filename="{id}.model.json"`'
              schema:
                type: string
            X-Request-Id:
              $ref: '#/components/headers/X-Request-Id'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ModelFile'
        '404':
          $ref: '#/components/responses/NotFound'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '409':
          $ref: '#/components/responses/ModelNotReady'
        '500':
          $ref: '#/components/responses/InternalError'

  /v1/models/{id}/evaluate:
    parameters:
      - $ref: '#/components/parameters/ModelId'
    post:
      tags: [inference]
      operationId: evaluateModel
      summary: Evaluate a ready model on labelled test trajectories
      description: >
        Streams every trajectory of a labelled test set (same JSON or CSV form as a training
        set; its condition labels must be the model's) through the classifier, sample by
        sample, and reports the SPEC 7 metrics: accuracy, nomination point, accuracy at observed
        fractions, one-step velocity error and final-pose error after nomination. Query
        parameters override the model's decision parameters for this evaluation;
        `baselines=true` adds the DTW-1NN baseline measured on the same test trajectories
        against the model's training trajectories (`baselines` in the report).
      parameters:
        - name: baselines
          in: query
          required: false
          description: >
            Also run DTW-1NN on the observed prefix (open-end DTW, `d_mag` over positions and
            orientations, against every training trajectory of the model) and report its
            accuracy at the same observed fractions.
          schema:
            type: boolean
            default: false
        - $ref: '#/components/parameters/Warmup'
        - $ref: '#/components/parameters/ThetaElim'
        - $ref: '#/components/parameters/RhoElim'
        - $ref: '#/components/parameters/ThetaNom'
        - $ref: '#/components/parameters/RhoNom'
        - $ref: '#/components/parameters/Window'
        - $ref: '#/components/parameters/Sharpness'
        - $ref: '#/components/parameters/RevokeBelow'
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/TrainingSetDoc'
          text/csv:
            schema:
              $ref: '#/components/schemas/TrainingSetCsv'
      responses:
        '403':
          $ref: '#/components/responses/Forbidden'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '200':
          description: The evaluation report.
          headers:
            X-Request-Id:
              $ref: '#/components/headers/X-Request-Id'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Report'
        '400':
          $ref: '#/components/responses/BadRequest'
        '404':
          $ref: '#/components/responses/NotFound'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '409':
          $ref: '#/components/responses/ModelNotReady'
        '413':
          $ref: '#/components/responses/PayloadTooLarge'
        '415':
          $ref: '#/components/responses/UnsupportedMediaType'
        '422':
          $ref: '#/components/responses/ValidationFailed'
        '500':
          $ref: '#/components/responses/InternalError'

  /v1/models/{id}/predict:
    parameters:
      - $ref: '#/components/parameters/ModelId'
    post:
      tags: [inference]
      operationId: predict
      summary: Classify a partial trajectory and predict the rest
      description: >
        Replays the samples (oldest first) through a fresh classifier stream on the model and
        answers its state after the last sample, every elimination and nomination, and, once a
        condition is nominated, the rollout of its GP from the last sample over the
        phase-estimated horizon. Invalid samples are all reported at once (422).
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/PredictRequest'
      responses:
        '403':
          $ref: '#/components/responses/Forbidden'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '200':
          description: State, events and prediction.
          headers:
            X-Request-Id:
              $ref: '#/components/headers/X-Request-Id'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/PredictResponse'
        '400':
          $ref: '#/components/responses/BadRequest'
        '404':
          $ref: '#/components/responses/NotFound'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '409':
          $ref: '#/components/responses/ModelNotReady'
        '413':
          $ref: '#/components/responses/PayloadTooLarge'
        '415':
          $ref: '#/components/responses/UnsupportedMediaType'
        '422':
          $ref: '#/components/responses/ValidationFailed'
        '500':
          $ref: '#/components/responses/InternalError'

  /v1/models/{id}/stream:
    parameters:
      - $ref: '#/components/parameters/ModelId'
    get:
      tags: [inference]
      operationId: streamModel
      summary: Stream poses over a WebSocket and receive probabilities, events and predictions
      description: |
        A WebSocket (RFC 6455) session on a ready model: the client sends hand poses as they
        arrive (typically 100-240 Hz), the server answers each with the classifier's state,
        then any eliminations and nominations, and after nomination the rollout of the
        nominated condition's GP. Query parameters override the model's decision parameters
        for this session. An unknown or unready model is refused before the upgrade (404,
        409); so is a session beyond `HANDOVER_MAX_SESSIONS` (503 `too-many-sessions`), and
        any new session while the server is over capacity (503 `overloaded`, see **Overload**).
        Every frame is JSON text.

        **Client to server**
        - one sample: `{"t": 0.004, "position": [0.18, -0.22, 0.92], "orientation": [1, 0, 0, 0]}`
          (seconds, metres, unit quaternion `[w, x, y, z]`; `"type": "sample"` is optional);
          `t` must increase within a trajectory;
        - a batch: `{"samples": [sample, ...]}` (at most 1000);
        - `{"type": "reset"}`: start a new trajectory on the same model;
        - `{"type": "settings", "decision": {"theta_nom": 0.8}, "reply_every": 4}`: decision-rule
          overrides and how often to answer, before the first sample of a trajectory (after
          opening or a reset); both are optional. `reply_every` (1 to 1000, default 1, kept
          across resets): `probabilities` only for every k-th accepted sample (`step` a multiple
          of k) and for every sample that causes an event; a value out of range gets
          `invalid-settings` with `field` `reply_every`.

        **Server to client**, each with a `type`:
        - `session`, once on open: `{"type": "session", "model": "demo", "session_id": "s1", "conditions": ["b-r", ...],
          "decision": {...}, "max_batch": 1000, "max_message_bytes": 1048576,
          "idle_timeout_s": 30, "max_messages_per_s": 1000, "prediction_refresh_steps": 24,
          "reply_every": 1, "max_reply_lag_ms": 100}`
          (`session_id` names the session in `GET /v1/sessions`; `max_messages_per_s` is the rate
          limit below, 0 for none; `max_reply_lag_ms` the lag bound of **Overload**, 0 for none);
        - `probabilities`, one per accepted sample (with `reply_every` k: for every k-th and every one with an event):
          `{"type": "probabilities", "step": 12, "t": 0.05, "probabilities": {"b-r": 0.61, "t-r": 0.39}, "eliminated": ["b-u"], "server_us": 41}`
          (probabilities of the active conditions, eq. 12; `step` counts accepted samples from 1;
          `server_us`: microseconds from receiving the sample's message to encoding this reply);
        - `eliminated` / `nominated`, after the `probabilities` of the sample that caused them:
          `{"type": "nominated", "condition": "b-r", "rule": "window_nomination", "step": 131, "t": 0.546, "phase": 0.31}`;
        - `revoked` (only with `revoke_below > 0`), when the nominated condition's probability
          stayed below `revoke_below` for `window` samples:
          `{"type": "revoked", "condition": "b-r", "rule": "revocation", "step": 170, "t": 0.708, "phase": 0.44}`.
          The nomination and its prediction are void (a prediction still being computed is
          dropped); the rules run again and may nominate again;
        - `prediction`, at nomination and then every `prediction_refresh_steps` samples (computed
          off the session loop, so it may arrive a few samples later; its `from_step` says which
          sample it starts from): the `Prediction` schema plus `"type": "prediction"`;
        - `reset` / `settings`: acknowledgements with the decision parameters and `reply_every`
          in force: `{"type": "settings", "decision": {...}, "reply_every": 4}`;
        - `error`: `{"type": "error", "code": "invalid-sample", "message": "...", "step": 13, "field": "orientation"}`.
          Codes: `malformed-json`, `invalid-message`, `unknown-type`, `batch-too-large`,
          `invalid-sample` (with `step`, the step the sample would have had, and `field`),
          `invalid-settings`, `settings-too-late`. The session goes on; a refused sample changes nothing;
        - `lagging`, once when the replies fall behind (see **Overload**):
          `{"type": "lagging", "step": 310, "lag_ms": 104.2, "max_lag_ms": 100, "close_lag_ms": 200, "grace_s": 1}`.

        **Close codes**: 1000 normal; 1001 server shutting down; 1003 a binary frame; 1009 a
        message over 1 MiB; 1011 internal error; 4408 no message for the idle timeout
        (`HANDOVER_SESSION_IDLE_TIMEOUT_S`, default 30 s); 4429 more samples (a batch counts its samples) or other messages per second than
        `HANDOVER_MAX_MESSAGES_PER_S` (default 1000); 1013 (try again later) the replies fell
        too far behind (see **Overload**).

        **Overload**: a reply's *lag* is how much later than the samples' own clock allows it
        goes out: while the session keeps up (it waited at least 1 ms for the message) it is the receive-to-send time;
        while messages are found queued it also counts how far the queue has grown against
        the samples' `t` (of a batch, its newest sample's). A client that sends slower than its
        clock is never late. Past `HANDOVER_MAX_REPLY_LAG_MS` (default 100 ms) the session is
        sent one `lagging`; past twice that, or still past it 10x that after the warning, it is
        closed with 1013 instead of that reply. A reply back under the bound ends the lagging
        spell. The server is over capacity while at least one open session, and at least one
        in ten, is lagging: new sessions get 503 `overloaded` with `Retry-After` until then.

        **Backpressure**: the session reads the next message only after its replies to the
        previous one are written; a client that does not read its replies stops being read
        (bounded buffers, nothing dropped). A client that takes no frame for the idle timeout
        is disconnected (no close frame: none could reach it).
      parameters:
        - $ref: '#/components/parameters/Warmup'
        - $ref: '#/components/parameters/ThetaElim'
        - $ref: '#/components/parameters/RhoElim'
        - $ref: '#/components/parameters/ThetaNom'
        - $ref: '#/components/parameters/RhoNom'
        - $ref: '#/components/parameters/Window'
        - $ref: '#/components/parameters/Sharpness'
        - $ref: '#/components/parameters/RevokeBelow'
      responses:
        '403':
          $ref: '#/components/responses/Forbidden'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '101':
          description: Switching to the WebSocket protocol; the session begins with a `session` message.
        '400':
          $ref: '#/components/responses/BadRequest'
        '404':
          $ref: '#/components/responses/NotFound'
        '409':
          $ref: '#/components/responses/ModelNotReady'
        '422':
          $ref: '#/components/responses/ValidationFailed'
        '426':
          description: Not a WebSocket upgrade request (`websocket-required`).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '500':
          $ref: '#/components/responses/InternalError'
        '503':
          description: The server holds its limit of concurrent sessions (`too-many-sessions`), or is over capacity (`overloaded`); retry later.
          headers:
            Retry-After:
              description: Seconds to wait before trying again.
              schema:
                type: integer
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'

  /v1/sessions:
    get:
      tags: [inference]
      operationId: listSessions
      summary: Open streaming sessions
      description: Every WebSocket session open on `/v1/models/{id}/stream`, with its watch link.
      responses:
        '403':
          $ref: '#/components/responses/Forbidden'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '200':
          description: The open sessions, oldest first.
          headers:
            X-Request-Id:
              $ref: '#/components/headers/X-Request-Id'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/SessionList'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '500':
          $ref: '#/components/responses/InternalError'

  /v1/sessions/{id}/watch:
    parameters:
      - name: id
        in: path
        required: true
        description: Id of an open session (`session_id` of its `session` message).
        schema:
          type: string
        example: s1
    get:
      tags: [inference]
      operationId: watchSession
      summary: Watch an open session over a WebSocket
      description: |
        A read-only WebSocket on another client's session. The first frame is
        `{"type": "watching", "session": "s1", "model": "demo", "conditions": [...], "decision": {...}, "samples": 120}`
        (`samples`: accepted so far), then the current trajectory's `eliminated` and `nominated`
        events so far and its latest `prediction`, if any. From then on the watcher gets a copy of every frame the
        session sends its client (`probabilities`, `eliminated`, `nominated`, `prediction`,
        `reset`, `settings`, `error`), each accepted sample as
        `{"type": "sample", "step": 121, "t": 0.5, "position": [...], "orientation": [...]}`
        before its `probabilities`, and `{"type": "closed", "code": 4408, "reason": "..."}` if the
        server closes the session. The session never waits for its watchers: one that falls more
        than 1024 frames behind gets `{"type": "lagged", "skipped": n}` and continues with the
        newest. When the session ends the watcher is closed with 1000. Text a watcher sends is
        ignored. Each watcher counts against `HANDOVER_MAX_SESSIONS`.
      responses:
        '403':
          $ref: '#/components/responses/Forbidden'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '101':
          description: Switching to the WebSocket protocol; the first message is `watching`.
        '404':
          $ref: '#/components/responses/NotFound'
        '426':
          description: Not a WebSocket upgrade request (`websocket-required`).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '500':
          $ref: '#/components/responses/InternalError'
        '503':
          description: The server holds its limit of concurrent sessions and watchers (`too-many-sessions`); retry later.
          headers:
            Retry-After:
              description: Seconds to wait before trying again.
              schema:
                type: integer
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'

  /rosbridge:
    get:
      tags: [inference]
      operationId: rosbridge
      summary: Stream poses and receive results over the rosbridge v2 protocol
      description: |
        A WebSocket speaking the rosbridge v2 protocol (JSON text frames with an `op` field), as
        the `roslibpy` and `roslibjs` clients do; `handover serve --rosbridge-addr HOST:PORT`
        (`HANDOVER_ROSBRIDGE_ADDR`) serves the same endpoint at `/` of a second listener, where
        rosbridge clients connect by default (`ws://HOST:9090/`). Authentication as for the
        stream route (bearer header, or `?access_token=`).

        Topics, per ready model `{model}`: a client publishes `geometry_msgs/PoseStamped` on
        `/handover/{model}/pose` (`t` is the header stamp `{sec, nanosec}`, ROS 1's
        `{secs, nsecs}` accepted; the orientation is ROS's `{x, y, z, w}`) and `std_msgs/Empty`
        on `/handover/{model}/reset` (a new trajectory), and subscribes to
        `/handover/{model}/probabilities` (`handover_msgs/Probabilities`:
        `{header, step, labels: [...], probabilities: [...], eliminated: [...]}`, one per
        accepted pose), `/handover/{model}/events` (`handover_msgs/Event`: the stream's
        `eliminated` / `nominated` frame with `type` renamed `kind` and a `header`) and
        `/handover/{model}/prediction` (`nav_msgs/Path`: the rollout after nomination and at
        each refresh, a `geometry_msgs/PoseStamped` per step). Every pose is validated as a
        stream sample is.

        Ops: `advertise`, `unadvertise` (ends the model's session), `publish` (advertises
        implicitly), `subscribe`, `unsubscribe`; `set_level` is ignored and `call_service` is
        answered with a failed `service_response`. A bad message is answered with
        `{"op": "status", "level": "error", "id": "<the message's id>", "msg": "..."}` and the
        connection goes on. Replies in flight when a topic is unsubscribed are dropped.

        Limits: 64 topics (advertised plus subscribed) and 8 models per connection, messages up
        to 1 MiB (close 1009), `HANDOVER_MAX_MESSAGES_PER_S` ops per second (close 4429), no
        message for the session idle timeout closes with 4408 (a model's session that gets no pose
        for that long ends quietly; the next pose starts a new trajectory), shutdown closes with
        1001, binary frames with 1003. A connection counts once against `HANDOVER_MAX_SESSIONS`.
      responses:
        '401':
          $ref: '#/components/responses/Unauthorized'
        '101':
          description: Switching to the WebSocket protocol (rosbridge v2).
        '426':
          description: Not a WebSocket upgrade request (`websocket-required`).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '500':
          $ref: '#/components/responses/InternalError'
        '503':
          description: The server holds its limit of concurrent sessions and watchers (`too-many-sessions`); retry later.
          headers:
            Retry-After:
              description: Seconds to wait before trying again.
              schema:
                type: integer
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'

  /view:
    get:
      tags: [view]
      operationId: view
      summary: The browser view
      description: |
        A page for looking at sessions: pick a ready model, then replay a stored training-set
        trajectory through a streaming session (at recorded speed or faster) or watch an open
        session. It plots each condition's probability over time with elimination and
        nomination markers (the paper's Fig. 2), the observed hand path and the predicted
        remainder with its velocity uncertainty in two projections (top, x-y; side, x-z), and
        the predicted final pose. It uses only the public API, so it doubles as a reference
        client. With tokens configured, give one in the page's token field.
      security:
        - {}
      responses:
        '403':
          $ref: '#/components/responses/Forbidden'
        '200':
          description: The page.
          headers:
            X-Request-Id:
              $ref: '#/components/headers/X-Request-Id'
          content:
            text/html:
              schema:
                type: string
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '500':
          $ref: '#/components/responses/InternalError'

  /view/view.js:
    get:
      tags: [view]
      operationId: viewScript
      summary: The browser view's script
      security:
        - {}
      responses:
        '403':
          $ref: '#/components/responses/Forbidden'
        '200':
          description: The script.
          headers:
            X-Request-Id:
              $ref: '#/components/headers/X-Request-Id'
          content:
            text/javascript:
              schema:
                type: string
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '500':
          $ref: '#/components/responses/InternalError'

security:
  - {}
  - bearerAuth: []

components:
  securitySchemes:
    bearerAuth:
      type: http
      scheme: bearer
      description: >
        Optional. With `HANDOVER_API_TOKEN` (or `HANDOVER_API_TOKEN_FILE`) set, mutating requests
        need `Authorization: Bearer TOKEN`; with `HANDOVER_AUTH_READS`, reads and streams too
        (`/healthz`, `/readyz`, `/openapi.yaml` and the `/view` page stay open). The stream
        and watch routes also accept `?access_token=TOKEN` for clients that cannot set headers.
  parameters:
    TrainingSetId:
      name: id
      in: path
      required: true
      description: Id of a training set (`ts-` and 16 hex digits).
      schema:
        type: string
      example: ts-2aef5a8cf65e2bbe
    ModelId:
      name: id
      in: path
      required: true
      description: Id of a model (`m-` and 16 hex digits, or the stem of a model file placed in the models directory).
      schema:
        type: string
      example: m-753c70551d9a47cc
    Name:
      name: name
      in: query
      required: false
      description: >
        Name to store under, replacing the name in the body (a CSV body has no place for one;
        without either a training set is named `unnamed`). 1 to 200 characters, no control
        characters (else 422). Any other query parameter is refused with 400.
      schema:
        type: string
        minLength: 1
        maxLength: 200
    Warmup:
      name: warmup
      in: query
      required: false
      description: No decision rule fires before this many samples.
      schema:
        type: integer
        minimum: 0
    ThetaElim:
      name: theta_elim
      in: query
      required: false
      description: Absolute elimination threshold on a condition's probability.
      schema:
        type: number
        minimum: 0
        maximum: 1
    RhoElim:
      name: rho_elim
      in: query
      required: false
      description: Window elimination ratio against the best window sum (finite, >= 0).
      schema:
        type: number
        minimum: 0
    ThetaNom:
      name: theta_nom
      in: query
      required: false
      description: Absolute nomination threshold on the largest probability.
      schema:
        type: number
        minimum: 0
        maximum: 1
    RhoNom:
      name: rho_nom
      in: query
      required: false
      description: Window nomination ratio of the best to the second-best window sum (finite, >= 1).
      schema:
        type: number
        minimum: 1
    Window:
      name: window
      in: query
      required: false
      description: Window length in samples.
      schema:
        type: integer
        minimum: 1
        maximum: 10000
    RevokeBelow:
      name: revoke_below
      in: query
      required: false
      description: >
        Revoke a nomination when the nominated condition's probability stays below this for
        `window` samples (0: never, the paper's final nominations).
      schema:
        type: number
        minimum: 0
        exclusiveMaximum: 1
    Sharpness:
      name: sharpness
      in: query
      required: false
      description: Exponent applied to the similarity before normalising (1 is the paper's eq. 12).
      schema:
        type: number
        exclusiveMinimum: 0
        maximum: 100

  headers:
    Location:
      description: Path of the created resource.
      schema:
        type: string
    X-Request-Id:
      description: Id of the request (the request's own `X-Request-Id`, else a new UUID).
      schema:
        type: string

  responses:
    Forbidden:
      description: >
        The `Host` is not one this server answers (`HANDOVER_ALLOWED_HOSTS`), or a WebSocket
        upgrade's `Origin` is neither this server's own origin nor one of
        `HANDOVER_CORS_ORIGINS` (`forbidden`).
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    Unauthorized:
      description: >
        Authentication is configured and the request carries no valid `Authorization: Bearer`
        token (`unauthorized`). Mutating requests need one whenever tokens are configured;
        reads and streams only with `HANDOVER_AUTH_READS`.
      headers:
        WWW-Authenticate:
          description: '`Bearer realm="handover"`.'
          schema:
            type: string
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    BadRequest:
      description: >
        The request could not be read: malformed JSON or JSON of the wrong shape
        (`malformed-json`, with the pointer of the offending value), malformed CSV
        (`malformed-csv`, with the line), an unknown or unparsable query parameter (`query`),
        a body that is not a model file (`invalid-model`), or a body that could not be received
        (`body`).
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    NotFound:
      description: No resource with that id (`not-found`).
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    NoRoute:
      description: No such route (`no-route`); answered for any path not in this document.
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    MethodNotAllowed:
      description: The route does not accept that method (`method-not-allowed`); answered on every path for a method it does not list.
      headers:
        Allow:
          description: The methods the route accepts.
          schema:
            type: string
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    RequestTimeout:
      description: The request took longer than the server's request timeout (`timeout`; `HANDOVER_REQUEST_TIMEOUT_S`, default 120 s).
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    ModelNotReady:
      description: The model exists but its status is not `ready` (`model-not-ready`).
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    PayloadTooLarge:
      description: The body exceeds `HANDOVER_MAX_BODY_BYTES` (default 64 MiB) (`too-large`).
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    UnsupportedMediaType:
      description: The `Content-Type` is missing or not one this operation accepts (`unsupported-media-type`).
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    ValidationFailed:
      description: >
        The request parsed but breaks a rule (`validation`): every offending field is listed in
        `errors` by pointer (for CSV bodies also by line; query parameters as `?name`), and
        issues beyond those listed are counted in `omitted`.
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    FitQueueFull:
      description: '`HANDOVER_FIT_QUEUE` fits (default 8) are already waiting for a worker (`fit-queue-full`); try again when one has started.'
      headers:
        Retry-After:
          description: Seconds to wait before trying again.
          schema:
            type: integer
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    InternalError:
      description: An internal error (`internal`), e.g. the models directory could not be written.
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'

  schemas:
    # ---------------------------------------------------------------- errors
    Problem:
      type: object
      description: |
        An RFC 9457 problem document (`application/problem+json`). `type` is
        `urn:handover:problem:{kind}`, one kind per kind of failure:

        | kind | status | meaning |
        |---|---|---|
        | `validation` | 422 | the body or a query parameter parsed but breaks a rule; `errors` lists each field |
        | `malformed-json` | 400 | not JSON, or JSON of the wrong shape (wrong type, unknown field, wrong array length) |
        | `malformed-csv` | 400 | a CSV body that cannot be read |
        | `invalid-model` | 400 | an import body that is not a model file |
        | `query` | 400 | an unknown or unparsable query parameter |
        | `path` | 400 | an unparsable path parameter (a trajectory index) |
        | `body` | 400 | the request body could not be received |
        | `unsupported-media-type` | 415 | missing or unaccepted `Content-Type` |
        | `not-found` | 404 | no training set, model, trajectory or open session with that id |
        | `no-route` | 404 | no such route |
        | `method-not-allowed` | 405 | the route does not accept that method |
        | `model-not-ready` | 409 | the model is not `ready` |
        | `too-large` | 413 | the body exceeds the body limit |
        | `timeout` | 408 | the request took longer than the request timeout |
        | `fit-queue-full` | 429 | the fit queue is full |
        | `unauthorized` | 401 | no valid bearer token where one is required |
        | `forbidden` | 403 | a `Host` not answered, or a WebSocket `Origin` not allowed |
        | `websocket-required` | 426 | a plain request to a WebSocket route |
        | `too-many-sessions` | 503 | the server holds its limit of streaming sessions and watchers |
        | `overloaded` | 503 | the server is over capacity: one in ten open streaming sessions has late replies |
        | `internal` | 500 | an internal error |
        | `http` | any | any other error status produced below the handlers |
      required: [type, title, status, detail]
      additionalProperties: false
      properties:
        type:
          type: string
          enum:
            - urn:handover:problem:validation
            - urn:handover:problem:malformed-json
            - urn:handover:problem:malformed-csv
            - urn:handover:problem:invalid-model
            - urn:handover:problem:query
            - urn:handover:problem:path
            - urn:handover:problem:body
            - urn:handover:problem:unsupported-media-type
            - urn:handover:problem:not-found
            - urn:handover:problem:unauthorized
            - urn:handover:problem:forbidden
            - urn:handover:problem:websocket-required
            - urn:handover:problem:too-many-sessions
            - urn:handover:problem:overloaded
            - urn:handover:problem:no-route
            - urn:handover:problem:method-not-allowed
            - urn:handover:problem:model-not-ready
            - urn:handover:problem:too-large
            - urn:handover:problem:timeout
            - urn:handover:problem:fit-queue-full
            - urn:handover:problem:internal
            - urn:handover:problem:http
        title:
          type: string
          description: The status's reason phrase, e.g. `Unprocessable Entity`.
        status:
          type: integer
          minimum: 400
          maximum: 599
        detail:
          type: string
          description: What went wrong, for a human.
        errors:
          type: array
          description: Each offending field (omitted when there are none).
          minItems: 1
          items:
            $ref: '#/components/schemas/FieldError'
        omitted:
          type: integer
          minimum: 1
          description: Issues found beyond those listed in `errors` (omitted when 0).
    FieldError:
      type: object
      description: One offending field of a request.
      required: [pointer, detail]
      additionalProperties: false
      properties:
        pointer:
          type: string
          description: >
            RFC 6901 pointer into the request body (for CSV: into the equivalent JSON
            document; empty for the document itself); `?name` for the query parameter `name`.
        detail:
          type: string
        line:
          type: integer
          minimum: 1
          description: 1-based line of the body, for CSV bodies and JSON syntax errors.

    # ---------------------------------------------------------------- ops
    Health:
      type: object
      required: [status]
      additionalProperties: false
      properties:
        status:
          const: ok
    Readiness:
      type: object
      required: [status, models, training_sets, skipped_files]
      additionalProperties: false
      properties:
        status:
          const: ready
        models:
          type: object
          description: Number of models in each status.
          required: [queued, fitting, ready, failed, interrupted]
          additionalProperties: false
          properties:
            queued:
              type: integer
              minimum: 0
            fitting:
              type: integer
              minimum: 0
            ready:
              type: integer
              minimum: 0
            failed:
              type: integer
              minimum: 0
            interrupted:
              type: integer
              minimum: 0
        training_sets:
          type: integer
          minimum: 0
          description: Number of stored training sets.
        skipped_files:
          type: array
          description: Files of the models directory found at start-up and not loaded, and why.
          items:
            $ref: '#/components/schemas/SkippedFile'
    SkippedFile:
      type: object
      required: [file, error]
      additionalProperties: false
      properties:
        file:
          type: string
          description: Path relative to the models directory.
        error:
          type: string

    # ---------------------------------------------------------------- geometry
    Position:
      type: array
      description: '`[x, y, z]`, metres, world frame.'
      items:
        type: number
      minItems: 3
      maxItems: 3
    Quaternion:
      type: array
      description: '`[w, x, y, z]`, Hamilton unit quaternion, body-to-world.'
      items:
        type: number
      minItems: 4
      maxItems: 4
    VelocityStd:
      type: array
      description: Per-second standard deviation of `[rot x, rot y, rot z, trans x, trans y, trans z]` velocity.
      items:
        type: number
      minItems: 6
      maxItems: 6
    Sample:
      type: object
      description: One pose sample.
      required: [t, position, orientation]
      properties:
        t:
          type: number
          description: Seconds; strictly increasing within a trajectory.
        position:
          $ref: '#/components/schemas/Position'
        orientation:
          $ref: '#/components/schemas/Quaternion'
    TimedPose:
      type: object
      description: A pose with its time.
      required: [t, position, orientation]
      additionalProperties: false
      properties:
        t:
          type: number
          description: Seconds.
        position:
          $ref: '#/components/schemas/Position'
        orientation:
          $ref: '#/components/schemas/Quaternion'
    PoseSpread:
      type: object
      description: >
        Spread of final poses: mean distance to their centroid (metres) and mean rotation angle
        to their mean orientation (degrees).
      required: [position_m, rotation_deg]
      additionalProperties: false
      properties:
        position_m:
          type: number
          minimum: 0
        rotation_deg:
          type: number
          minimum: 0

    # ---------------------------------------------------------------- training sets
    TrainingSetDoc:
      type: object
      description: >
        A training set in the JSON form (SPEC 4); also the body of an evaluation (labelled test
        trajectories). Rules checked at upload (422): at least one condition, labels non-empty
        and unique, at least 2 trajectories per condition, at least 3 samples per trajectory,
        `t` strictly increasing, every number finite, quaternion norms within 1e-3 of 1,
        trajectory ids (where given) non-empty and unique within the condition.
      required: [conditions]
      properties:
        name:
          type: string
          description: Name of the set (default `unnamed`; the `name` query parameter overrides it).
        source:
          type: string
        note:
          type: string
        conditions:
          type: array
          minItems: 1
          maxItems: 64
          items:
            $ref: '#/components/schemas/ConditionDoc'
    ConditionDoc:
      type: object
      required: [label, trajectories]
      properties:
        label:
          type: string
          minLength: 1
          description: Condition label, e.g. `b-l`.
        trajectories:
          type: array
          minItems: 2
          maxItems: 1000
          items:
            $ref: '#/components/schemas/TrajectoryDoc'
    TrajectoryDoc:
      type: object
      required: [samples]
      properties:
        id:
          type: string
          minLength: 1
          description: Trajectory id, unique within the condition (default `{label}-{index}`).
        samples:
          type: array
          minItems: 3
          maxItems: 20000
          items:
            $ref: '#/components/schemas/Sample'
    TrainingSetCsv:
      type: string
      description: |
        The CSV form of a training set: a header row naming the columns
        `condition,trajectory,t,x,y,z,qw,qx,qy,qz` (any order), then one row per sample. Rows
        are grouped by condition, then by trajectory, in order of first appearance; samples keep
        their row order. An empty `trajectory` cell means no id (`{label}-{index}` is given).
        Cells are trimmed. `t` in seconds, `x,y,z` in metres, `qw,qx,qy,qz` the orientation.
        The set's name comes from the `name` query parameter (default `unnamed`).
      example: |
        condition,trajectory,t,x,y,z,qw,qx,qy,qz
        b-r,b-r-000,0,0.2058,-0.2442,0.9126,0.9783,0.1078,0.1765,-0.0085
    TrainingSet:
      type: object
      description: A stored training set.
      required: [id, name, created_at, conditions, trajectories, samples, links]
      additionalProperties: false
      properties:
        id:
          type: string
        name:
          type: string
        created_at:
          type: string
          format: date-time
        conditions:
          type: array
          items:
            $ref: '#/components/schemas/ConditionSummary'
        trajectories:
          type: integer
          minimum: 0
          description: Trajectories over all conditions.
        samples:
          type: integer
          minimum: 0
          description: Samples over all trajectories.
        links:
          type: object
          required: [self]
          additionalProperties: false
          properties:
            self:
              type: string
    ConditionSummary:
      type: object
      required: [label, trajectories, samples, median_rate_hz]
      additionalProperties: false
      properties:
        label:
          type: string
        trajectories:
          type: integer
          minimum: 0
        samples:
          type: integer
          minimum: 0
        median_rate_hz:
          type: number
          description: '`1 / median sample period`, Hz.'
    Trajectory:
      type: object
      description: One trajectory of a stored training set.
      required: [training_set, index, condition, id, samples]
      additionalProperties: false
      properties:
        training_set:
          type: string
        index:
          type: integer
          minimum: 0
        condition:
          type: string
        id:
          type: string
        samples:
          type: array
          items:
            $ref: '#/components/schemas/Sample'
    TrainingSetList:
      type: object
      required: [items]
      additionalProperties: false
      properties:
        items:
          type: array
          items:
            $ref: '#/components/schemas/TrainingSet'
    SessionList:
      type: object
      required: [items]
      additionalProperties: false
      properties:
        items:
          type: array
          items:
            type: object
            required: [id, model, opened_at, samples, watchers, links]
            additionalProperties: false
            properties:
              id:
                type: string
              model:
                type: string
              opened_at:
                type: string
                format: date-time
              samples:
                type: integer
                minimum: 0
                description: Samples the session has accepted, over all its trajectories.
              watchers:
                type: integer
                minimum: 0
              links:
                type: object
                required: [watch, model]
                additionalProperties: false
                properties:
                  watch:
                    type: string
                  model:
                    type: string

    # ---------------------------------------------------------------- options
    KernelKind:
      type: string
      description: >
        Covariance function: `paper` (paper eq. 10, `exp(-d_mag^2 / (2 l^2))`), `product`
        (`exp(-d_arc^2 / (2 l_r^2) - |dp|^2 / (2 l_p^2))`), `chordal`
        (`exp(-(1 - <q, q'>^2) / l_r^2 - |dp|^2 / (2 l_p^2))`), or, as a fit option only,
        `auto` (`paper` where its Gram matrices factor within the jitter rule, else
        `product`, else `chordal`; a fitted condition records the kernel chosen).
      enum: [paper, product, chordal, auto]
    Subsample:
      type: string
      description: >
        How the `max_points` subset of a condition's GP inputs is chosen: `stride` (evenly
        spaced) or `farthest_point` (greedy farthest-point sampling by `d_mag`).
      enum: [stride, farthest_point]
    Similarity:
      description: >
        How closest-pose distances become condition probabilities, tagged by `kind`: `paper`
        (inverse Mahalanobis distance, eq. 12), `nearest` (inverse distance to the closest
        training pose), `softmax` (`exp(-min d / temperature)`), `dtw` (open-end DTW cost per
        sample, `exp(-c / temperature)`), `kinematic` (nearest with the velocity over the last
        `lag_s` seconds weighted by `weight_s`, 1 and 0.1 by default; the default of a fit),
        `auto` (one of `kinematic`, `dtw`, `nearest`, `softmax` with their defaults, chosen by
        the calibration's cross-validation; `calibration.similarity` names the one chosen and
        `calibration.similarities` holds every candidate's scores).
      oneOf:
        - type: object
          title: auto
          required: [kind]
          additionalProperties: false
          properties:
            kind:
              const: auto
        - type: object
          title: paper
          required: [kind]
          additionalProperties: false
          properties:
            kind:
              const: paper
        - type: object
          title: nearest
          required: [kind]
          additionalProperties: false
          properties:
            kind:
              const: nearest
        - type: object
          title: softmax
          required: [kind, temperature]
          additionalProperties: false
          properties:
            kind:
              const: softmax
            temperature:
              type: number
              exclusiveMinimum: 0
        - type: object
          title: dtw
          required: [kind, temperature]
          additionalProperties: false
          properties:
            kind:
              const: dtw
            temperature:
              type: number
              exclusiveMinimum: 0
        - type: object
          title: kinematic
          required: [kind, weight_s, lag_s]
          additionalProperties: false
          properties:
            kind:
              const: kinematic
            weight_s:
              type: number
              minimum: 0
              description: Weight of the velocity difference, seconds.
            lag_s:
              type: number
              exclusiveMinimum: 0
              maximum: 10
              description: Velocity lag, seconds.
    FitOptions:
      type: object
      description: How a model's GPs were fitted (as emitted; every field present).
      required: [kernel, max_points, subsample, hyper_points, dedup, resample_hz, starts, max_iter, sparse]
      additionalProperties: false
      properties:
        kernel:
          $ref: '#/components/schemas/KernelKind'
        max_points:
          type: [integer, 'null']
          minimum: 0
          description: Most inputs a condition's GPs condition on.
        subsample:
          $ref: '#/components/schemas/Subsample'
        hyper_points:
          type: [integer, 'null']
          minimum: 0
          description: Inputs the hyperparameters are optimised on (`null`, the model's inputs).
        dedup:
          type: boolean
          description: Samples repeating the previous pose exactly were dropped before computing targets.
        resample_hz:
          type: [number, 'null']
          description: Uniform rate trajectories were resampled to (`null`, as recorded).
        starts:
          type: integer
          minimum: 0
          description: Deterministic optimiser starts per output.
        max_iter:
          type: integer
          minimum: 0
          description: Iteration limit of each optimiser run.
        sparse:
          oneOf:
            - $ref: '#/components/schemas/SparseOptions'
            - type: 'null'
          description: The sparse predictor every prediction comes from (`null`, the exact GP on `max_points` inputs).
    FitOptionsInput:
      type: object
      description: How to fit a model's GPs. Every field has a default.
      additionalProperties: false
      properties:
        kernel:
          allOf:
            - $ref: '#/components/schemas/KernelKind'
          default: auto
        max_points:
          type: integer
          minimum: 2
          maximum: 5000
          default: 800
          description: Most inputs a condition's GPs condition on (must be set; `null` is refused with 422).
        subsample:
          allOf:
            - $ref: '#/components/schemas/Subsample'
          default: stride
        hyper_points:
          type: [integer, 'null']
          minimum: 2
          maximum: 5000
          default: 300
          description: Inputs the hyperparameters are optimised on, a stride subset of the model's inputs (`null`, the model's inputs).
        dedup:
          type: boolean
          default: false
          description: Drop samples that repeat the previous sample's pose exactly before computing targets.
        resample_hz:
          type: [number, 'null']
          exclusiveMinimum: 0
          maximum: 10000
          default: null
          description: Resample every trajectory to this uniform rate (Hz) before computing targets, after `dedup` (`null`, as recorded).
        starts:
          type: integer
          minimum: 1
          maximum: 16
          default: 3
        max_iter:
          type: integer
          minimum: 1
          maximum: 10000
          default: 100
        sparse:
          oneOf:
            - $ref: '#/components/schemas/SparseOptions'
            - type: 'null'
          default: {method: vfe, inducing: 150, training_points: 10000}
          description: Predict with a sparse GP (VFE or FITC) from `inducing` poses on up to `training_points` inputs per condition, with the hyperparameters of the exact fit (`null`, the exact GP on `max_points` inputs).
    SparseOptions:
      type: object
      description: A sparse predictor (VFE, Titsias 2009, or FITC, Snelson 2006). Every field has a default.
      additionalProperties: false
      properties:
        method:
          type: string
          enum: [vfe, fitc]
          default: vfe
        inducing:
          type: integer
          minimum: 2
          maximum: 1000
          default: 150
          description: Inducing poses, chosen from the inputs by farthest-point sampling in d_mag.
        training_points:
          type: integer
          minimum: 2
          maximum: 50000
          default: 10000
          description: Most inputs the predictor conditions on (a stride subset when there are more).
    DecisionParams:
      type: object
      description: Every parameter of the decision rules (paper section III-B, SPEC 6).
      required: [warmup, theta_elim, rho_elim, theta_nom, rho_nom, window, sharpness, revoke_below]
      additionalProperties: false
      properties:
        warmup:
          type: integer
          minimum: 0
          description: No rule fires before this many samples.
        theta_elim:
          type: number
          description: Absolute elimination threshold on `p_n`.
        rho_elim:
          type: number
          description: Window elimination ratio against the best window sum.
        theta_nom:
          type: number
          description: Absolute nomination threshold on `max p_n`.
        rho_nom:
          type: number
          description: Window nomination ratio of best to second-best window sum.
        window:
          type: integer
          minimum: 0
          description: Window length in samples.
        sharpness:
          type: number
          description: Exponent applied to the similarity before normalising.
        revoke_below:
          type: number
          description: Revocation threshold (0 never revokes, the paper's rule).
    DecisionOverrides:
      type: object
      description: >
        A partial override of the decision parameters (a model's defaults, or those a fit
        starts from). Out-of-range values answer 422.
      additionalProperties: false
      properties:
        warmup:
          type: integer
          minimum: 0
          description: No rule fires before this many samples (default 10).
        theta_elim:
          type: number
          minimum: 0
          maximum: 1
          description: Absolute elimination threshold on `p_n` (default 0.02).
        rho_elim:
          type: number
          minimum: 0
          description: Window elimination ratio against the best window sum (default 0.3).
        theta_nom:
          type: number
          minimum: 0
          maximum: 1
          description: Absolute nomination threshold on `max p_n` (default 0.9).
        rho_nom:
          type: number
          minimum: 1
          description: Window nomination ratio of best to second-best window sum (default 3).
        window:
          type: integer
          minimum: 1
          maximum: 10000
          description: Window length in samples (default 20).
        sharpness:
          type: number
          exclusiveMinimum: 0
          maximum: 100
          description: Exponent `s` applied to the similarity before normalising (default 1, the paper's eq. 12).
        revoke_below:
          type: number
          minimum: 0
          exclusiveMaximum: 1
          description: >
            Revoke a nomination when the nominated condition's probability stays below this
            for `window` samples (default 0: never, the paper's final nominations).
    ModelOptions:
      type: object
      description: Everything that decides how a model is fitted and classifies (as emitted).
      required: [fit, similarity, decision, calibrate, target_precision]
      additionalProperties: false
      properties:
        fit:
          $ref: '#/components/schemas/FitOptions'
        similarity:
          $ref: '#/components/schemas/Similarity'
        decision:
          $ref: '#/components/schemas/DecisionParams'
        calibrate:
          type: boolean
          description: Decision parameters (and for `auto` the similarity) are chosen by cross-validation on the training set, each condition's earlier and later half (in id order) held out in turn (the command line's `--calibration-method` also offers leave-one-trajectory-out and 5 blocks).
        target_precision:
          type: number
          exclusiveMinimum: 0
          maximum: 1
          description: Calibration picks the earliest setting whose Wilson lower bound of nomination precision reaches this.
    ModelOptionsInput:
      type: object
      description: Options of a fit; every field has a default, so `{}` is valid.
      additionalProperties: false
      properties:
        fit:
          $ref: '#/components/schemas/FitOptionsInput'
        similarity:
          $ref: '#/components/schemas/Similarity'
        decision:
          allOf:
            - $ref: '#/components/schemas/DecisionOverrides'
          description: >
            Decision parameters of the model's sessions (fields left out take their
            defaults); with `calibrate`, the starting point that calibration compares against.
        calibrate:
          type: boolean
          default: true
          description: >
            Choose the decision parameters (and for `auto` the similarity) by cross-validation
            on the training set: each condition's trajectories in id order are cut into an
            earlier and a later half, each held out in turn (the command line's
            `--calibration-method` also offers leave-one-trajectory-out, the former rule, and 5
            consecutive blocks).
        target_precision:
          type: number
          exclusiveMinimum: 0
          maximum: 1
          default: 0.95
          description: >
            Calibration picks the earliest-nominating setting whose Wilson lower bound
            (one-sided 95 %) of nomination precision, over the setting and its grid
            neighbours, reaches this; when none does (with m held-out nominations, all
            correct, the bound is m / (m + 2.71): below 0.95 for m < 52), the one with the
            highest bound, and the model's `calibration.target_met` is false.

    # ---------------------------------------------------------------- models
    CreateModel:
      type: object
      description: Body of `POST /v1/models`.
      required: [training_set]
      additionalProperties: false
      properties:
        training_set:
          type: string
          description: Id of a stored training set (an unknown id answers 422).
        name:
          type: [string, 'null']
          minLength: 1
          maxLength: 200
          description: Name of the model (default, the training set's name).
        options:
          $ref: '#/components/schemas/ModelOptionsInput'
    Status:
      type: string
      description: >
        Where a model is in its life: `queued` (waiting for a fit worker), `fitting`, `ready`,
        `failed` (see `error`), `interrupted` (the server stopped before the fit finished).
      enum: [queued, fitting, ready, failed, interrupted]
    ModelResource:
      type: object
      description: A model as the API shows it.
      required:
        - id
        - name
        - training_set
        - status
        - progress
        - created_at
        - updated_at
        - error
        - options
        - decision
        - calibration
        - fit_seconds
        - memory_bytes
        - conditions
        - links
      additionalProperties: false
      properties:
        id:
          type: string
        name:
          type: string
        training_set:
          type: [string, 'null']
          description: Id of the training set it was fitted from; `null` for an imported model.
        status:
          $ref: '#/components/schemas/Status'
        progress:
          type: number
          minimum: 0
          maximum: 1
          description: Fraction of the fit done.
        created_at:
          type: string
          format: date-time
        updated_at:
          type: string
          format: date-time
        error:
          type: [string, 'null']
          description: Why the fit failed or was interrupted.
        options:
          allOf:
            - $ref: '#/components/schemas/ModelOptions'
          description: Options as requested (for an imported model, those of its file).
        decision:
          description: Decision parameters sessions start with (after calibration); `null` unless ready.
          oneOf:
            - $ref: '#/components/schemas/DecisionParams'
            - type: 'null'
        calibration:
          description: What calibration chose; `null` unless ready and calibrated.
          oneOf:
            - $ref: '#/components/schemas/Calibration'
            - type: 'null'
        fit_seconds:
          type: [number, 'null']
          minimum: 0
          description: Wall time of the fit and calibration; `null` unless ready.
        memory_bytes:
          type: integer
          minimum: 0
          description: >-
            Estimated resident bytes of the served model (per condition: six n x n Cholesky
            factors of the GP inputs, the inputs and targets, the training poses and the
            classifier's index of them, the final-pose bins); 0 unless ready. Counted against
            `--max-model-bytes` and `--max-models-bytes`.
        conditions:
          type: array
          description: One entry per condition of a ready model; empty otherwise.
          items:
            $ref: '#/components/schemas/ModelCondition'
        links:
          $ref: '#/components/schemas/ModelLinks'
    ModelLinks:
      type: object
      required: [self, export, evaluate, predict, stream]
      additionalProperties: false
      properties:
        self:
          type: string
        export:
          type: string
        evaluate:
          type: string
        predict:
          type: string
        stream:
          type: string
          description: The WebSocket session route (`GET`, upgrade).
    ModelCondition:
      type: object
      description: One condition of a ready model.
      required:
        - label
        - trajectories
        - kernel
        - kernel_reason
        - points_used
        - points_total
        - hyper_points
        - hyperparameters
        - jitter
        - log_marginal_likelihood
        - dt
        - final_pose_spread
      additionalProperties: false
      properties:
        label:
          type: string
        trajectories:
          type: integer
          minimum: 0
        kernel:
          allOf:
            - $ref: '#/components/schemas/KernelKind'
          description: Covariance function used (`auto` is resolved; see `kernel_reason`).
        kernel_reason:
          type: string
          description: Why this kernel (what `auto` chose and why).
        points_used:
          type: integer
          minimum: 0
          description: Inputs the GPs condition on.
        points_total:
          type: integer
          minimum: 0
          description: Training inputs available.
        hyper_points:
          type: integer
          minimum: 0
          description: Inputs the hyperparameters were optimised on.
        hyperparameters:
          type: array
          description: Per output `[rot x, rot y, rot z, trans x, trans y, trans z]`.
          items:
            $ref: '#/components/schemas/Hyperparameters'
          minItems: 6
          maxItems: 6
        jitter:
          type: array
          description: Diagonal jitter the Cholesky factorisation needed, per output.
          items:
            type: number
            minimum: 0
          minItems: 6
          maxItems: 6
        log_marginal_likelihood:
          type: array
          description: Log marginal likelihood at the fitted hyperparameters, per output.
          items:
            type: number
          minItems: 6
          maxItems: 6
        dt:
          type: number
          description: Rollout step (the condition's median training sample period), seconds.
        final_pose_spread:
          $ref: '#/components/schemas/PoseSpread'
    Hyperparameters:
      type: object
      description: >
        Hyperparameters of one output's GP. For the `paper` kernel `length_rot == length_pos`
        (one length scale in the mixed unit of `d_mag`).
      required: [sigma_f, length_rot, length_pos, sigma_n]
      additionalProperties: false
      properties:
        sigma_f:
          type: number
        length_rot:
          type: number
        length_pos:
          type: number
        sigma_n:
          type: number
    Calibration:
      type: object
      description: >
        What calibration chose and how the choice scored on held-out blocks of the training
        set. Models fitted before blocked cross-validation carry `method: leave-one-out` and
        only the fields they had.
      required:
        - params
        - method
        - cv_accuracy
        - cv_mean_nomination_fraction
        - default_cv_accuracy
        - default_cv_mean_nomination_fraction
        - trajectories
        - candidates
      additionalProperties: false
      properties:
        params:
          $ref: '#/components/schemas/DecisionParams'
        similarity:
          anyOf:
            - $ref: '#/components/schemas/Similarity'
            - type: 'null'
          description: The similarity chosen (the one requested unless `auto`).
        method:
          type: string
          enum: [leave-one-out, blocked-accuracy, blocked-bound, blocked-bound-plateau, halves-accuracy, halves-bound-plateau]
          description: How trajectories were held out and the setting chosen.
        target_precision:
          type: [number, 'null']
        target_met:
          type: [boolean, 'null']
          description: Whether the chosen setting's credited precision bound meets `target_precision`.
        cv_accuracy:
          type: number
          description: Held-out accuracy with the chosen parameters.
        cv_mean_nomination_fraction:
          type: number
        scores:
          anyOf:
            - $ref: '#/components/schemas/CalibrationScores'
            - type: 'null'
        default_cv_accuracy:
          type: number
          description: Held-out accuracy with the built-in defaults, for comparison.
        default_cv_mean_nomination_fraction:
          type: number
        similarities:
          type: array
          description: "`auto` only: each candidate similarity's best setting and its scores."
          items:
            type: object
            required: [similarity, params, scores]
            additionalProperties: false
            properties:
              similarity:
                $ref: '#/components/schemas/Similarity'
              params:
                $ref: '#/components/schemas/DecisionParams'
              scores:
                $ref: '#/components/schemas/CalibrationScores'
        trajectories:
          type: integer
          minimum: 0
          description: Held-out trajectories.
        candidates:
          type: integer
          minimum: 0
          description: Candidate parameter sets tried per similarity.
    CalibrationScores:
      type: object
      description: How one setting scored on the held-out trajectories of calibration.
      required: [accuracy, accuracy_at, mean_nomination_fraction, nominated_fraction, nomination_precision, precision_lower_bound, revocations_per_trajectory]
      additionalProperties: false
      properties:
        accuracy:
          type: number
        accuracy_at:
          type: object
          additionalProperties:
            type: number
        mean_nomination_fraction:
          type: number
        nominated_fraction:
          type: number
        nomination_precision:
          type: number
        precision_lower_bound:
          type: number
          description: Wilson lower bound (one-sided 95 %) of nomination precision credited to the setting (the lowest over it and its grid neighbours).
        revocations_per_trajectory:
          type: number
    ModelList:
      type: object
      required: [items]
      additionalProperties: false
      properties:
        items:
          type: array
          items:
            $ref: '#/components/schemas/ModelResource'
    ModelFile:
      type: object
      description: >
        A fitted model file (versioned), exactly as stored in the models directory: name,
        options (with the calibrated decision parameters), fit time, calibration, and per
        condition the GP (inputs, targets, factors, hyperparameters), the classifier kernel
        and the training poses. Its internals are not part of this contract; a file of another
        `format_version` is refused on import.
      required: [format_version, conditions]
      additionalProperties: true
      properties:
        format_version:
          type: integer
          minimum: 0
          description: Version of the model file format (this build reads and writes 1).
        name:
          type: string
        training_set:
          type: string
          description: Name of the training set it was fitted from.
        options:
          type: object
        fit_seconds:
          type: number
        calibration:
          type: [object, 'null']
        conditions:
          type: array
          items:
            type: object
            additionalProperties: true

    # ---------------------------------------------------------------- evaluation
    Report:
      type: object
      description: >
        The evaluation of a model on labelled test trajectories (SPEC 7). Metrics of the rollout
        after nomination are `null` when nothing was nominated.
      required:
        - n_test
        - accuracy
        - mean_nomination_fraction
        - accuracy_at
        - nominated_fraction
        - nomination_precision
        - revocations_per_trajectory
        - velocity_rmse_dmag
        - final_position_error_m
        - final_rotation_error_deg
        - stand_still_position_error_m
        - final_position_error_at
        - rollout_final_position_error_m
        - rollout_final_rotation_error_deg
        - rollout_final_position_error_at
        - final_pose_spread
        - fit_seconds
        - classify_us_per_sample
        - per_condition
        - settings
      additionalProperties: false
      properties:
        n_test:
          type: integer
          minimum: 0
          description: Test trajectories.
        accuracy:
          type: number
          minimum: 0
          maximum: 1
        mean_nomination_fraction:
          type: number
          minimum: 0
          maximum: 1
          description: Mean nomination point as a fraction of the trajectory length (1 when never nominated).
        accuracy_at:
          type: object
          description: Accuracy after observing the first `ceil(f T)` samples, by fraction `f`.
          required: ['0.2', '0.4', '0.6', '0.8', '1.0']
          additionalProperties: false
          properties:
            '0.2':
              type: number
            '0.4':
              type: number
            '0.6':
              type: number
            '0.8':
              type: number
            '1.0':
              type: number
        nominated_fraction:
          type: number
          minimum: 0
          maximum: 1
          description: Fraction of trajectories nominated at all.
        nomination_precision:
          type: number
          minimum: 0
          maximum: 1
          description: Among nominated trajectories, the fraction nominated correctly (0 when none); with revocation, the nomination in force at the end.
        revocations_per_trajectory:
          type: number
          minimum: 0
          description: Nominations revoked per test trajectory (0 with revocation off).
        velocity_rmse_dmag:
          type: [number, 'null']
          description: One-step velocity RMSE in `d_mag` after nomination.
        final_position_error_m:
          type: [number, 'null']
          description: Error of the predicted final position (the final-pose regression where the model has one, else the rollout's last pose) at nomination, metres.
        final_rotation_error_deg:
          type: [number, 'null']
          description: The same for the final orientation, degrees.
        rollout_final_position_error_m:
          type: [number, 'null']
          description: Final position error of the GP rollout's last pose from the nomination, metres.
        rollout_final_rotation_error_deg:
          type: [number, 'null']
          description: Final rotation error of the GP rollout's last pose from the nomination, degrees.
        rollout_final_position_error_at:
          type: object
          description: The rollout's final position error refreshed after `ceil(f T)` samples, by fraction `f`.
          required: ['0.2', '0.4', '0.6', '0.8', '1.0']
          additionalProperties: false
          properties:
            '0.2':
              type: [number, 'null']
            '0.4':
              type: [number, 'null']
            '0.6':
              type: [number, 'null']
            '0.8':
              type: [number, 'null']
            '1.0':
              type: [number, 'null']
        stand_still_position_error_m:
          type: [number, 'null']
          description: Position error of "the hand stays at its pose at nomination", metres.
        final_position_error_at:
          type: object
          description: >
            Error of the predicted final position refreshed after `ceil(f T)` samples
            (trajectories nominated by then), by fraction `f`; `null` where none was.
          required: ['0.2', '0.4', '0.6', '0.8', '1.0']
          additionalProperties: false
          properties:
            '0.2':
              type: [number, 'null']
            '0.4':
              type: [number, 'null']
            '0.6':
              type: [number, 'null']
            '0.8':
              type: [number, 'null']
            '1.0':
              type: [number, 'null']
        final_pose_spread:
          allOf:
            - $ref: '#/components/schemas/PoseSpread'
          description: Mean training final-pose spread of the test trajectories' true conditions.
        fit_seconds:
          type: number
          minimum: 0
          description: Fitting wall time of the model (0 for a model read from disk).
        classify_us_per_sample:
          $ref: '#/components/schemas/Timing'
        per_condition:
          type: array
          items:
            $ref: '#/components/schemas/ConditionMetrics'
        settings:
          $ref: '#/components/schemas/Settings'
        baselines:
          $ref: '#/components/schemas/Baselines'
    Baselines:
      type: object
      description: >
        Baselines measured on the same test trajectories in the same run (only with
        `baselines=true`). `dtw_1nn`: the label of the training trajectory with the smallest
        open-end DTW cost of the observed prefix (`d_mag` local distance).
      required: [dtw_1nn]
      additionalProperties: false
      properties:
        dtw_1nn:
          type: object
          required: [n_test, accuracy_at]
          additionalProperties: false
          properties:
            n_test:
              type: integer
              minimum: 0
            accuracy_at:
              type: object
              description: Accuracy after observing the first `ceil(f T)` samples, by fraction `f`.
              required: ['0.2', '0.4', '0.6', '0.8', '1.0']
              additionalProperties: false
              properties:
                '0.2':
                  type: number
                '0.4':
                  type: number
                '0.6':
                  type: number
                '0.8':
                  type: number
                '1.0':
                  type: number
    Timing:
      type: object
      description: Per-sample classification time, microseconds.
      required: [median, p99]
      additionalProperties: false
      properties:
        median:
          type: number
          minimum: 0
        p99:
          type: number
          minimum: 0
    ConditionMetrics:
      type: object
      required: [label, n, accuracy, mean_nomination_fraction]
      additionalProperties: false
      properties:
        label:
          type: string
        n:
          type: integer
          minimum: 0
          description: Test trajectories of this condition.
        accuracy:
          type: number
          minimum: 0
          maximum: 1
        mean_nomination_fraction:
          type: number
          minimum: 0
          maximum: 1
    Settings:
      type: object
      description: Settings the evaluation ran with.
      required: [kernel, similarity, thresholds, calibrated, max_points]
      additionalProperties: false
      properties:
        kernel:
          type: array
          description: Kernel of each condition's GP.
          items:
            $ref: '#/components/schemas/KernelKind'
        similarity:
          $ref: '#/components/schemas/Similarity'
        thresholds:
          allOf:
            - $ref: '#/components/schemas/DecisionParams'
          description: Decision parameters used (the model's, with the query overrides).
        calibrated:
          type: boolean
          description: Whether the model's thresholds were chosen by calibration.
        max_points:
          type: [integer, 'null']
          minimum: 0
        split:
          type: string
          enum: [folds, ordered]
          description: Held-out evaluation of a training set only (never set by this endpoint).
        train_fraction:
          type: number
          description: Time-ordered split only (never set by this endpoint).
        folds:
          type: integer
          minimum: 0
          description: Cross-validation only (never set by this endpoint).
        seed:
          type: integer
          minimum: 0
          description: Cross-validation only (never set by this endpoint).
        fold_thresholds:
          type: array
          description: Cross-validation only (never set by this endpoint).
          items:
            $ref: '#/components/schemas/DecisionParams'

    # ---------------------------------------------------------------- prediction
    PredictRequest:
      type: object
      description: Body of `POST /v1/models/{id}/predict`.
      required: [samples]
      additionalProperties: false
      properties:
        samples:
          type: array
          description: The trajectory so far, oldest first (1 to 20000 samples, else 422).
          minItems: 1
          maxItems: 20000
          items:
            $ref: '#/components/schemas/Sample'
        decision:
          $ref: '#/components/schemas/DecisionOverrides'
    PredictResponse:
      type: object
      required: [state, events, prediction]
      additionalProperties: false
      properties:
        state:
          $ref: '#/components/schemas/ClassifierState'
        events:
          type: array
          description: Every elimination and nomination, in order.
          items:
            $ref: '#/components/schemas/Event'
        prediction:
          description: The rollout from the last sample once a condition is nominated; `null` before.
          oneOf:
            - $ref: '#/components/schemas/Prediction'
            - type: 'null'
    ClassifierState:
      type: object
      description: The classifier's state after the latest sample.
      required: [step, t, probabilities, eliminated, nominated, answer, phase]
      additionalProperties: false
      properties:
        step:
          type: integer
          minimum: 0
          description: Samples seen.
        t:
          type: [number, 'null']
          description: Time of the latest sample, seconds.
        probabilities:
          type: object
          description: Probabilities of the active conditions (eq. 12), by label.
          additionalProperties:
            type: number
        eliminated:
          type: array
          description: Labels of the eliminated conditions.
          items:
            type: string
        nominated:
          type: [string, 'null']
          description: Label of the nominated condition.
        answer:
          type: [string, 'null']
          description: Best answer now; the nominated condition, else the argmax of the integrated probabilities (eq. 13).
        phase:
          type: [number, 'null']
          description: Phase estimate (0 to 1) of the answer's condition.
    Event:
      type: object
      description: A decision of the classifier.
      required: [type, condition, rule, step, t, phase]
      additionalProperties: false
      properties:
        type:
          type: string
          enum: [eliminated, nominated, revoked]
        condition:
          type: string
          description: Label of the condition.
        rule:
          type: string
          description: Which rule fired.
          enum: [absolute_elimination, window_elimination, absolute_nomination, window_nomination, last_remaining, revocation]
        step:
          type: integer
          minimum: 0
          description: 1-based sample count at the event.
        t:
          type: number
          description: Time of that sample, seconds.
        phase:
          type: number
          description: Phase estimate of the condition at the event.
    Prediction:
      type: object
      description: >
        The rollout of the nominated condition's GP from the latest pose (the predicted
        trajectory), and the predicted final hand pose.
      required: [condition, from_step, from_t, horizon_steps, horizon_s, dt, phase, poses, final_pose, final_pose_source, final_position_rmse_m, final_rotation_rmse_deg, rollout_final_pose]
      additionalProperties: false
      properties:
        condition:
          type: string
          description: Label of the nominated condition.
        from_step:
          type: integer
          minimum: 0
          description: Step (1-based sample count) of the pose the rollout starts from.
        from_t:
          type: number
          description: Time of that pose, seconds.
        horizon_steps:
          type: integer
          minimum: 0
          description: Steps predicted, `(1 - phase)` times the mean training length.
        horizon_s:
          type: number
          minimum: 0
          description: Seconds predicted.
        dt:
          type: number
          description: Rollout step (the condition's median training sample period), seconds.
        phase:
          type: number
          description: Phase estimate at the latest sample.
        poses:
          type: array
          description: One predicted pose per step.
          items:
            $ref: '#/components/schemas/PredictedPose'
        final_pose:
          allOf:
            - $ref: '#/components/schemas/TimedPose'
          description: >
            The predicted final hand pose at the end of the horizon: the condition's
            final-pose regression on the observed motion (start pose, current pose, velocity,
            elapsed time, per phase bin) where the model has one, else the rollout's last pose.
        final_pose_source:
          type: string
          enum: [regression, rollout]
          description: Which estimate `final_pose` is.
        final_position_rmse_m:
          type: [number, 'null']
          description: Leave-one-trajectory-out RMS position error of the regression at this phase on the training set, metres (`null` for the rollout).
        final_rotation_rmse_deg:
          type: [number, 'null']
          description: The same for the rotation, degrees.
        rollout_final_pose:
          allOf:
            - $ref: '#/components/schemas/TimedPose'
          description: The rollout's last pose (the current pose when the horizon is 0).
    PredictedPose:
      type: object
      required: [t, position, orientation, velocity_std]
      additionalProperties: false
      properties:
        t:
          type: number
          description: Seconds, on the stream's clock.
        position:
          $ref: '#/components/schemas/Position'
        orientation:
          $ref: '#/components/schemas/Quaternion'
        velocity_std:
          $ref: '#/components/schemas/VelocityStd'
