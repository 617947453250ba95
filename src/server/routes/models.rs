//! `/v1/models`: start a fit (202, pollable), list, get, delete, export, import.

use std::sync::Arc;

use axum::extract::rejection::QueryRejection;
use axum::extract::{Path, Query, Request};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};

use super::training_sets::check_name;
use super::{
    AppStateRef, blocking, cancelled, compute, json, parse_json_body, read_body, require_media_type,
};
use crate::classify::DecisionParams;
use crate::classify::calibrate::Calibration;
use crate::gp::{Hyperparameters, OUTPUTS};
use crate::model::ReadyModel;
use crate::model::memory::{Counts, OverBudget};
use crate::model::{Model, ModelError, ModelOptions, PoseSpread};
use crate::server::fits::{FitJob, QueueFull};
use crate::server::problem::{Kind, Problem};
use crate::server::registry::{ModelEntry, NotImported, Status};

/// A model as the API shows it.
#[derive(Debug, Clone, Serialize)]
pub struct ModelResource {
    pub id: String,
    pub name: String,
    /// Id of the training set it was fitted from; `null` for an imported model.
    pub training_set: Option<String>,
    pub status: Status,
    /// Fraction of the fit done, 0 to 1.
    pub progress: f64,
    pub created_at: String,
    pub updated_at: String,
    pub error: Option<String>,
    /// Options as requested.
    pub options: ModelOptions,
    /// Decision parameters sessions start with (after calibration); ready models only.
    pub decision: Option<DecisionParams>,
    pub calibration: Option<Calibration>,
    pub fit_seconds: Option<f64>,
    /// Estimated resident bytes of the served model ([`crate::model::memory`]); 0 when not
    /// ready.
    pub memory_bytes: u64,
    pub conditions: Vec<ConditionResource>,
    pub links: ModelLinks,
}

/// One condition of a ready model.
#[derive(Debug, Clone, Serialize)]
pub struct ConditionResource {
    pub label: String,
    pub trajectories: usize,
    /// Covariance function used, and why (`auto` records its choice).
    pub kernel: String,
    pub kernel_reason: String,
    /// Inputs the GPs condition on, of the training poses available.
    pub points_used: usize,
    pub points_total: usize,
    pub hyper_points: usize,
    /// Per output `[rot x, rot y, rot z, trans x, trans y, trans z]`.
    pub hyperparameters: [Hyperparameters; OUTPUTS],
    pub jitter: [f64; OUTPUTS],
    pub log_marginal_likelihood: [f64; OUTPUTS],
    /// Rollout step, seconds.
    pub dt: f64,
    pub final_pose_spread: PoseSpread,
}

#[derive(Debug, Clone, Serialize)]
pub struct ModelLinks {
    #[serde(rename = "self")]
    pub self_: String,
    pub export: String,
    pub evaluate: String,
    pub predict: String,
    pub stream: String,
}

impl ModelResource {
    pub fn of(entry: &ModelEntry) -> Self {
        let record = entry.record();
        let ready = entry.ready();
        let base = format!("/v1/models/{}", record.id);
        let model = ready.as_deref().map(|r: &ReadyModel| &r.model);
        Self {
            id: record.id.clone(),
            name: record.name,
            training_set: record.training_set,
            status: record.status,
            progress: entry.progress(),
            created_at: record.created_at,
            updated_at: record.updated_at,
            error: record.error,
            options: record.options,
            decision: model.map(|m| m.options.decision),
            calibration: model.and_then(|m| m.calibration.clone()),
            fit_seconds: model.map(|m| m.fit_seconds),
            memory_bytes: entry.memory_bytes(),
            conditions: model.map_or_else(Vec::new, |m| {
                m.conditions
                    .iter()
                    .map(|c| ConditionResource {
                        label: c.label.clone(),
                        trajectories: c.trajectories.len(),
                        kernel: c.gp.kernel.name().to_string(),
                        kernel_reason: c.gp.kernel_reason.clone(),
                        points_used: c.gp.points_used,
                        points_total: c.gp.points_total,
                        hyper_points: c.gp.hyper_points,
                        hyperparameters: c.gp.hyper,
                        jitter: c.gp.jitter,
                        log_marginal_likelihood: c.gp.lml,
                        dt: c.gp.dt,
                        final_pose_spread: c.final_pose_spread,
                    })
                    .collect()
            }),
            links: ModelLinks {
                export: format!("{base}/export"),
                evaluate: format!("{base}/evaluate"),
                predict: format!("{base}/predict"),
                stream: format!("{base}/stream"),
                self_: base,
            },
        }
    }
}

/// Body of `POST /v1/models`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CreateModel {
    pub training_set: String,
    pub name: Option<String>,
    #[serde(default)]
    pub options: ModelOptions,
}

fn with_location(mut response: Response, location: &str) -> Response {
    if let Ok(v) = HeaderValue::from_str(location) {
        response.headers_mut().insert(header::LOCATION, v);
    }
    response
}

/// `POST /v1/models`: queues a fit and answers 202 at once.
pub async fn create(
    state: AppStateRef,
    headers: HeaderMap,
    request: Request,
) -> Result<Response, Problem> {
    require_media_type(&headers, &["application/json"])?;
    let request: CreateModel = parse_json_body(read_body(&state, request).await?).await?;
    request
        .options
        .validate()
        .map_err(|e| Problem::invalid_field(format!("/options{}", e.pointer), e.message))?;
    let set = state
        .registry
        .training_set(&request.training_set)
        .ok_or_else(|| {
            Problem::invalid_field(
                "/training_set".into(),
                format!("no training set with id {:?}", request.training_set),
            )
        })?;
    let name = request.name.unwrap_or_else(|| set.summary.name.clone());
    check_name(&name, "/name")?;
    // The most the fit can keep, against the budget: a fit that cannot be served is not run.
    let needed = Counts::for_fit(&set.set, &request.options.fit).bytes();
    state.registry.admits(needed).map_err(|e| {
        Problem::invalid_field(
            "/options/fit/max_points".into(),
            format!("{e}; lower max_points or fit fewer conditions"),
        )
    })?;
    let registry = state.registry.clone();
    let set_id = set.id.clone();
    let options = request.options;
    // The place in the queue first: a refused fit writes nothing.
    let place = match state.fits.reserve() {
        Ok(place) => place,
        Err(QueueFull) => {
            let mut response = Problem::new(
                StatusCode::TOO_MANY_REQUESTS,
                Kind::FitQueueFull,
                format!(
                    "{} fits are already waiting (HANDOVER_FIT_QUEUE); try again when one has started",
                    state.fits.capacity()
                ),
            )
            .into_response();
            response
                .headers_mut()
                .insert(header::RETRY_AFTER, HeaderValue::from_static("10"));
            return Ok(response);
        }
    };
    let entry = blocking(move || registry.create_model(name, &set_id, options)).await?;
    let id = entry.id();
    place.submit(FitJob {
        entry: entry.clone(),
        set,
    });
    tracing::info!(model = %id, "fit queued");
    let resource = ModelResource::of(&entry);
    let location = resource.links.self_.clone();
    let mut response = json(StatusCode::ACCEPTED, &resource);
    response
        .headers_mut()
        .insert(header::RETRY_AFTER, HeaderValue::from_static("1"));
    Ok(with_location(response, &location))
}

/// `GET /v1/models`.
pub async fn list(state: AppStateRef) -> Response {
    let items: Vec<ModelResource> = state
        .registry
        .models()
        .iter()
        .map(|e| ModelResource::of(e))
        .collect();
    json(StatusCode::OK, &serde_json::json!({ "items": items }))
}

pub fn find(state: &AppStateRef, id: &str) -> Result<Arc<ModelEntry>, Problem> {
    state
        .registry
        .model(id)
        .ok_or_else(|| Problem::not_found("model", id))
}

/// The ready model `id`, or 404 / 409.
pub fn find_ready(state: &AppStateRef, id: &str) -> Result<Arc<ReadyModel>, Problem> {
    let entry = find(state, id)?;
    entry.ready().ok_or_else(|| {
        Problem::new(
            StatusCode::CONFLICT,
            Kind::ModelNotReady,
            format!("model {id:?} is {}, not ready", entry.status().name()),
        )
    })
}

/// `GET /v1/models/{id}`.
pub async fn get(state: AppStateRef, Path(id): Path<String>) -> Result<Response, Problem> {
    let entry = find(&state, &id)?;
    Ok(json(StatusCode::OK, &ModelResource::of(&entry)))
}

/// `DELETE /v1/models/{id}`; a running fit's result is discarded.
pub async fn delete(state: AppStateRef, Path(id): Path<String>) -> Result<Response, Problem> {
    let registry = state.registry.clone();
    let id2 = id.clone();
    if blocking(move || registry.delete_model(&id2)).await? {
        tracing::info!(model = %id, "model deleted");
        Ok(StatusCode::NO_CONTENT.into_response())
    } else {
        Err(Problem::not_found("model", &id))
    }
}

/// `GET /v1/models/{id}/export`: the model file, as stored.
pub async fn export(state: AppStateRef, Path(id): Path<String>) -> Result<Response, Problem> {
    let ready = find_ready(&state, &id)?;
    let bytes = compute(&state, move |_| serde_json::to_vec(&ready.model))
        .await?
        .map_err(|e| Problem::internal(format!("cannot encode the model: {e}")))?;
    let disposition = format!("attachment; filename=\"{id}.model.json\"");
    let mut response = (
        StatusCode::OK,
        [(
            header::CONTENT_TYPE,
            HeaderValue::from_static("application/json"),
        )],
        bytes,
    )
        .into_response();
    if let Ok(v) = HeaderValue::from_str(&disposition) {
        response
            .headers_mut()
            .insert(header::CONTENT_DISPOSITION, v);
    }
    Ok(response)
}

fn not_a_model(e: ModelError) -> Problem {
    match e {
        ModelError::Version { .. } => {
            Problem::invalid_field("/format_version".into(), e.to_string())
        }
        e if e.is_cancelled() => cancelled(),
        other => Problem::new(
            StatusCode::BAD_REQUEST,
            Kind::InvalidModel,
            format!("not a model file: {other}"),
        ),
    }
}

fn over_budget(e: OverBudget) -> Problem {
    Problem::new(StatusCode::PAYLOAD_TOO_LARGE, Kind::TooLarge, e.to_string())
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImportQuery {
    pub name: Option<String>,
}

/// `POST /v1/models/import`: a model file exported elsewhere, ready at once under a new id.
pub async fn import(
    state: AppStateRef,
    query: Result<Query<ImportQuery>, QueryRejection>,
    headers: HeaderMap,
    request: Request,
) -> Result<Response, Problem> {
    let Query(query) = query.map_err(Problem::from)?;
    require_media_type(&headers, &["application/json"])?;
    if let Some(name) = &query.name {
        check_name(name, "?name")?;
    }
    let body = read_body(&state, request).await?;
    let registry = state.registry.clone();
    // One slot for the whole import: the factors are rebuilt while the file is read, the
    // classifier's index when it is stored.
    let entry = compute(&state, move |cancel| {
        // The version, then the declared sizes: nothing is built for a model over the budget.
        let bytes = &body.bytes;
        Model::check_version(bytes).map_err(not_a_model)?;
        let needed = Counts::from_json(bytes)
            .map_err(|e| not_a_model(e.into()))?
            .bytes();
        registry.admits(needed).map_err(over_budget)?;
        let model = Model::from_json_until(bytes, cancel).map_err(not_a_model)?;
        drop(body);
        model
            .check()
            .map_err(|e| Problem::invalid_field(e.pointer, e.message))?;
        if cancel.is_cancelled() {
            return Err(cancelled());
        }
        registry
            .import_model(model, query.name, cancel)
            .map_err(|e| Problem::internal(format!("models directory: {e}")))?
            .map_err(|e| match e {
                NotImported::OverBudget(e) => over_budget(e),
                NotImported::Cancelled => cancelled(),
            })
    })
    .await??;
    tracing::info!(model = %entry.id(), "model imported");
    let resource = ModelResource::of(&entry);
    let location = resource.links.self_.clone();
    Ok(with_location(
        json(StatusCode::CREATED, &resource),
        &location,
    ))
}
