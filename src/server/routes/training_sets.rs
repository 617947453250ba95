//! `/v1/training-sets`: upload (JSON of SPEC 4 or CSV), list, get, delete, and one
//! trajectory's samples (for replay clients such as the `/view` page).

use std::sync::Arc;

use axum::extract::{Path, Query, Request};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};

use super::{AppStateRef, blocking, compute, json, read_body, require_media_type};
use crate::dataset::{ConditionSummary, Format, read_training_set};
use crate::server::problem::{Kind, Problem};
use crate::server::registry::StoredSet;

/// A stored training set as the API shows it.
#[derive(Debug, Clone, Serialize)]
pub struct TrainingSetResource {
    pub id: String,
    pub name: String,
    pub created_at: String,
    pub conditions: Vec<ConditionSummary>,
    pub trajectories: usize,
    pub samples: usize,
    pub links: Links,
}

#[derive(Debug, Clone, Serialize)]
pub struct Links {
    #[serde(rename = "self")]
    pub self_: String,
}

impl From<&StoredSet> for TrainingSetResource {
    fn from(s: &StoredSet) -> Self {
        Self {
            id: s.id.clone(),
            name: s.summary.name.clone(),
            created_at: s.created_at.clone(),
            trajectories: s.summary.conditions.iter().map(|c| c.trajectories).sum(),
            samples: s.summary.total_samples,
            conditions: s.summary.conditions.clone(),
            links: Links {
                self_: format!("/v1/training-sets/{}", s.id),
            },
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UploadQuery {
    /// Name of the set when the body does not give one (CSV has no place for it).
    pub name: Option<String>,
}

/// Checks a user-given name of a training set or model: the rule of labels and trajectory ids
/// ([`crate::dataset::check_name`], at most [`crate::dataset::MAX_NAME_BYTES`] bytes).
pub fn check_name(name: &str, pointer: &str) -> Result<(), Problem> {
    crate::dataset::check_name(name)
        .map_err(|why| Problem::invalid_field(pointer.to_string(), format!("the name {why}")))
}

/// `POST /v1/training-sets`.
pub async fn create(
    state: AppStateRef,
    query: Result<Query<UploadQuery>, axum::extract::rejection::QueryRejection>,
    headers: HeaderMap,
    request: Request,
) -> Result<Response, Problem> {
    let Query(query) = query.map_err(Problem::from)?;
    let format = match require_media_type(&headers, &["application/json", "text/csv"])?.as_str() {
        "text/csv" => Format::Csv,
        _ => Format::Json,
    };
    if let Some(name) = &query.name {
        check_name(name, "?name")?;
    }
    let body = read_body(&state, request).await?;
    let limits = state.config.limits.limits();
    let mut set = compute(&state, move |_| {
        read_training_set(&body.bytes, format, &limits)
    })
    .await?
    .map_err(Problem::from)?;
    if let Some(name) = query.name {
        set.name = name;
    }
    check_name(&set.name, "/name")?;
    let registry = state.registry.clone();
    let stored = blocking(move || registry.add_training_set(set)).await?;
    tracing::info!(training_set = %stored.id, name = %stored.summary.name, "training set stored");
    let resource = TrainingSetResource::from(stored.as_ref());
    let mut response = json(StatusCode::CREATED, &resource);
    if let Ok(v) = HeaderValue::from_str(&resource.links.self_) {
        response.headers_mut().insert(header::LOCATION, v);
    }
    Ok(response)
}

/// `GET /v1/training-sets`.
pub async fn list(state: AppStateRef) -> Response {
    let items: Vec<TrainingSetResource> = state
        .registry
        .training_sets()
        .iter()
        .map(|s| TrainingSetResource::from(s.as_ref()))
        .collect();
    json(StatusCode::OK, &serde_json::json!({ "items": items }))
}

fn find(state: &AppStateRef, id: &str) -> Result<Arc<StoredSet>, Problem> {
    state
        .registry
        .training_set(id)
        .ok_or_else(|| Problem::not_found("training set", id))
}

/// `GET /v1/training-sets/{id}`.
pub async fn get(state: AppStateRef, Path(id): Path<String>) -> Result<Response, Problem> {
    let set = find(&state, &id)?;
    Ok(json(
        StatusCode::OK,
        &TrainingSetResource::from(set.as_ref()),
    ))
}

/// One trajectory of a stored set, as `GET /v1/training-sets/{id}/trajectories/{index}` shows
/// it: the samples as uploaded (validated, orientations sign-continuous).
#[derive(Debug, Serialize)]
pub struct TrajectoryResource {
    pub training_set: String,
    /// Position in the set, counting through the conditions in order.
    pub index: usize,
    pub condition: String,
    pub id: String,
    pub samples: Vec<crate::dataset::SampleDoc>,
}

/// `GET /v1/training-sets/{id}/trajectories/{index}`: what a replay client streams.
pub async fn trajectory(
    state: AppStateRef,
    Path((id, index)): Path<(String, String)>,
) -> Result<Response, Problem> {
    let set = find(&state, &id)?;
    let total: usize = set.summary.conditions.iter().map(|c| c.trajectories).sum();
    let n: usize = index.parse().map_err(|_| {
        Problem::new(
            StatusCode::BAD_REQUEST,
            Kind::Path,
            format!(
                "a trajectory index is a whole number from 0 to {}, not {index:?}",
                total.saturating_sub(1)
            ),
        )
    })?;
    let found = set
        .set
        .conditions
        .iter()
        .flat_map(|c| c.trajectories.iter().map(move |tr| (c, tr)))
        .nth(n);
    let Some((condition, tr)) = found else {
        return Err(Problem::new(
            StatusCode::NOT_FOUND,
            Kind::NotFound,
            format!(
                "training set {id:?} has {total} trajectories (0 to {}), not {n}",
                total.saturating_sub(1)
            ),
        ));
    };
    let doc = tr.to_doc();
    Ok(json(
        StatusCode::OK,
        &TrajectoryResource {
            training_set: set.id.clone(),
            index: n,
            condition: condition.label.clone(),
            id: tr.id.clone(),
            samples: doc.samples,
        },
    ))
}

/// `DELETE /v1/training-sets/{id}`. Models fitted from it are kept.
pub async fn delete(state: AppStateRef, Path(id): Path<String>) -> Result<Response, Problem> {
    let registry = state.registry.clone();
    let id2 = id.clone();
    if blocking(move || registry.delete_training_set(&id2)).await? {
        tracing::info!(training_set = %id, "training set deleted");
        Ok(StatusCode::NO_CONTENT.into_response())
    } else {
        Err(Problem::not_found("training set", &id))
    }
}
