//! Using a ready model: `POST /v1/models/{id}/evaluate` (labelled test trajectories through the
//! streaming classifier, SPEC 7 metrics) and `POST /v1/models/{id}/predict` (a partial
//! trajectory: classifier state, events, and the prediction once nominated).

use axum::extract::rejection::QueryRejection;
use axum::extract::{Path, Query, Request};
use axum::http::{HeaderMap, StatusCode};
use axum::response::Response;
use serde::{Deserialize, Serialize};

use super::models::find_ready;
use super::{AppStateRef, cancelled, compute, json, parse_json, read_body, require_media_type};
use crate::classify::{DecisionOverrides, Event};
use crate::dataset::{Format, SampleDoc, read_training_set};
use crate::evaluate::report::{EvaluateError, evaluate_until};
use crate::server::problem::{FieldError, Kind, Problem};
use crate::session::{PredictionDoc, Session, StateDoc};

/// Query of `POST /v1/models/{id}/evaluate`: `baselines` and the decision overrides.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvaluateQuery {
    /// Also run DTW-1NN on the same test trajectories ([`crate::evaluate::baseline`]).
    #[serde(default)]
    pub baselines: bool,
    pub warmup: Option<usize>,
    pub theta_elim: Option<f64>,
    pub rho_elim: Option<f64>,
    pub theta_nom: Option<f64>,
    pub rho_nom: Option<f64>,
    pub window: Option<usize>,
    pub sharpness: Option<f64>,
    pub revoke_below: Option<f64>,
}

impl EvaluateQuery {
    fn overrides(&self) -> DecisionOverrides {
        DecisionOverrides {
            warmup: self.warmup,
            theta_elim: self.theta_elim,
            rho_elim: self.rho_elim,
            theta_nom: self.theta_nom,
            rho_nom: self.rho_nom,
            window: self.window,
            sharpness: self.sharpness,
            revoke_below: self.revoke_below,
        }
    }
}

/// `POST /v1/models/{id}/evaluate`: the body is a labelled test set (JSON or CSV); query
/// parameters override decision parameters (`?theta_nom=0.8`) and ask for the baselines
/// (`?baselines=true`).
pub async fn evaluate(
    state: AppStateRef,
    Path(id): Path<String>,
    query: Result<Query<EvaluateQuery>, QueryRejection>,
    headers: HeaderMap,
    request: Request,
) -> Result<Response, Problem> {
    let Query(query) = query.map_err(Problem::from)?;
    let overrides = query.overrides();
    let baselines = query.baselines;
    let ready = find_ready(&state, &id)?;
    let format = match require_media_type(&headers, &["application/json", "text/csv"])?.as_str() {
        "text/csv" => Format::Csv,
        _ => Format::Json,
    };
    let params = ready
        .model
        .options
        .decision
        .with(&overrides)
        .map_err(|e| Problem::invalid_param("?", e))?;
    let limits = state.config.limits.limits();
    let body = read_body(&state, request).await?;
    let report = compute(&state, move |cancel| {
        let test = read_training_set(&body.bytes, format, &limits).map_err(Problem::from)?;
        drop(body);
        evaluate_until(&ready.model, &test, params, baselines, cancel).map_err(|e| match e {
            EvaluateError::Cancelled => cancelled(),
            EvaluateError::UnknownLabel { index, .. } => {
                Problem::invalid_field(format!("/conditions/{index}/label"), e.to_string())
            }
            other => Problem::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                Kind::Validation,
                other.to_string(),
            ),
        })
    })
    .await??;
    Ok(json(StatusCode::OK, &report))
}

/// Most sample errors listed in one response; the rest are counted in `omitted`.
pub const MAX_LISTED_ERRORS: usize = 100;

/// Most samples in one predict request.
pub const MAX_PREDICT_SAMPLES: usize = 20_000;

/// Body of `POST /v1/models/{id}/predict`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PredictRequest {
    /// The trajectory so far, oldest first.
    pub samples: Vec<SampleDoc>,
    /// Overrides of the model's decision parameters.
    #[serde(default)]
    pub decision: DecisionOverrides,
}

/// What `POST /v1/models/{id}/predict` answers.
#[derive(Debug, Serialize)]
pub struct PredictResponse {
    pub state: StateDoc,
    /// Every elimination and nomination, in order.
    pub events: Vec<Event>,
    /// The rollout from the last sample, when a condition is nominated.
    pub prediction: Option<PredictionDoc>,
}

/// `POST /v1/models/{id}/predict`.
pub async fn predict(
    state: AppStateRef,
    Path(id): Path<String>,
    headers: HeaderMap,
    request: Request,
) -> Result<Response, Problem> {
    let ready = find_ready(&state, &id)?;
    require_media_type(&headers, &["application/json"])?;
    let body = read_body(&state, request).await?;
    // Parsed in the slot, off the async workers.
    let (n, response) = compute(&state, move |cancel| {
        let request: PredictRequest = parse_json(&body.bytes)?;
        drop(body);
        if request.samples.is_empty() || request.samples.len() > MAX_PREDICT_SAMPLES {
            return Err(Problem::invalid_field(
                "/samples".into(),
                format!(
                    "{} samples; a request has 1 to {MAX_PREDICT_SAMPLES}",
                    request.samples.len()
                ),
            ));
        }
        let params = ready
            .model
            .options
            .decision
            .with(&request.decision)
            .map_err(|e| Problem::invalid_param("/decision/", e))?;
        let n = request.samples.len() as u64;
        let mut session = Session::new(ready, params);
        let mut events = Vec::new();
        let mut errors = Vec::new();
        for (s, sample) in request.samples.iter().enumerate() {
            if cancel.is_cancelled() {
                return Err(cancelled());
            }
            match session.push(sample) {
                Ok(()) => events.extend(session.events()),
                Err(issues) => errors.extend(issues.into_iter().map(|i| FieldError {
                    pointer: format!("/samples/{s}/{}", i.field),
                    detail: i.message,
                    line: None,
                })),
            }
        }
        if !errors.is_empty() {
            let total = errors.len();
            let omitted = total.saturating_sub(MAX_LISTED_ERRORS);
            errors.truncate(MAX_LISTED_ERRORS);
            let mut problem = Problem::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                Kind::Validation,
                format!(
                    "{total} problem{} in the samples",
                    if total == 1 { "" } else { "s" }
                ),
            )
            .with_errors(errors);
            problem.omitted = omitted;
            return Err(problem);
        }
        let prediction = session.prediction();
        Ok((
            n,
            PredictResponse {
                state: session.state(),
                events,
                prediction,
            },
        ))
    })
    .await??;
    state
        .metrics
        .samples_total
        .fetch_add(n, std::sync::atomic::Ordering::Relaxed);
    Ok(json(StatusCode::OK, &response))
}
