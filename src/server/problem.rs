//! Errors as `application/problem+json` (RFC 9457): `type`, `title`, `status`, `detail`, and
//! for input errors an `errors` list naming each offending field by RFC 6901 pointer (and
//! line, for CSV).
//!
//! Handlers return [`Problem`]; [`problem_fallback`] turns any other error response (unknown
//! route, wrong method, timeout) into one too, so a client only ever parses one error shape.

use axum::body::Body;
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;

use crate::dataset::{LoadError, ValidationErrors, json_pointer};

/// Media type of every error body.
pub const PROBLEM_JSON: &str = "application/problem+json";

/// One offending field of a request.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FieldError {
    /// RFC 6901 pointer into the request body (for CSV: into the equivalent JSON document).
    pub pointer: String,
    pub detail: String,
    /// 1-based line, for CSV bodies.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub line: Option<u64>,
}

/// An RFC 9457 problem document.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Problem {
    /// `urn:handover:problem:{kind}`, one per kind of failure (listed in openapi.yaml).
    #[serde(rename = "type")]
    pub type_uri: String,
    pub title: String,
    pub status: u16,
    pub detail: String,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub errors: Vec<FieldError>,
    /// Issues found beyond those listed in `errors`.
    #[serde(skip_serializing_if = "is_zero")]
    pub omitted: usize,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

impl Problem {
    pub fn new(status: StatusCode, kind: &str, detail: impl Into<String>) -> Self {
        Self {
            type_uri: format!("urn:handover:problem:{kind}"),
            title: status.canonical_reason().unwrap_or("Error").to_string(),
            status: status.as_u16(),
            detail: detail.into(),
            errors: Vec::new(),
            omitted: 0,
        }
    }

    pub fn with_errors(mut self, errors: Vec<FieldError>) -> Self {
        self.errors = errors;
        self
    }

    pub fn not_found(what: &str, id: &str) -> Self {
        Self::new(
            StatusCode::NOT_FOUND,
            "not-found",
            format!("no {what} with id {id:?}"),
        )
    }

    /// A request body that is not valid JSON of the expected shape.
    pub fn malformed_json(e: &serde_path_to_error::Error<serde_json::Error>) -> Self {
        let pointer = json_pointer(e.path());
        let inner = e.inner();
        Self::new(
            StatusCode::BAD_REQUEST,
            "malformed-json",
            format!("request body is not valid JSON of the expected shape: {inner}"),
        )
        .with_errors(vec![FieldError {
            pointer,
            detail: inner.to_string(),
            line: None,
        }])
    }

    /// A value that parsed but is out of range.
    pub fn invalid_field(pointer: String, detail: String) -> Self {
        Self::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "validation",
            format!("{pointer}: {detail}"),
        )
        .with_errors(vec![FieldError {
            pointer,
            detail,
            line: None,
        }])
    }

    pub fn internal(detail: impl Into<String>) -> Self {
        Self::new(StatusCode::INTERNAL_SERVER_ERROR, "internal", detail)
    }
}

impl From<axum::extract::rejection::QueryRejection> for Problem {
    fn from(e: axum::extract::rejection::QueryRejection) -> Self {
        Problem::new(StatusCode::BAD_REQUEST, "query", e.body_text())
    }
}

impl Problem {
    /// A decision parameter out of range, at `pointer_base` + its name (`?` for the query
    /// string, `/decision/` for a body).
    pub fn invalid_param(pointer_base: &str, e: crate::classify::InvalidParam) -> Self {
        Problem::invalid_field(
            format!("{pointer_base}{}", e.field),
            format!("{} {}", e.value, e.reason),
        )
    }
}

impl From<ValidationErrors> for Problem {
    fn from(e: ValidationErrors) -> Self {
        let total = e.total();
        let mut p = Problem::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "validation",
            format!(
                "the training set has {total} problem{}",
                if total == 1 { "" } else { "s" }
            ),
        );
        p.errors = e
            .issues
            .into_iter()
            .map(|i| FieldError {
                pointer: i.pointer,
                detail: i.message,
                line: i.line,
            })
            .collect();
        p.omitted = e.omitted;
        p
    }
}

impl From<LoadError> for Problem {
    fn from(e: LoadError) -> Self {
        match e {
            LoadError::Invalid(v) => v.into(),
            LoadError::Json {
                line,
                column,
                pointer,
                message,
            } => Problem::new(
                StatusCode::BAD_REQUEST,
                "malformed-json",
                format!("invalid JSON at line {line}, column {column}: {message}"),
            )
            .with_errors(vec![FieldError {
                pointer,
                detail: message,
                line: Some(line as u64),
            }]),
            LoadError::Csv {
                line,
                column,
                message,
            } => {
                let detail = match &column {
                    Some(c) => format!("column {c}: {message}"),
                    None => message.clone(),
                };
                Problem::new(
                    StatusCode::BAD_REQUEST,
                    "malformed-csv",
                    format!("invalid CSV: {detail}"),
                )
                .with_errors(vec![FieldError {
                    pointer: String::new(),
                    detail,
                    line,
                }])
            }
            LoadError::Io { .. } => Problem::internal(e.to_string()),
        }
    }
}

impl IntoResponse for Problem {
    fn into_response(self) -> Response {
        let status = StatusCode::from_u16(self.status).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR);
        let body = serde_json::to_vec(&self).unwrap_or_default();
        let mut response = (status, body).into_response();
        response
            .headers_mut()
            .insert(header::CONTENT_TYPE, HeaderValue::from_static(PROBLEM_JSON));
        response
    }
}

/// Replaces the body of an error response that is not already a problem document (from the
/// router, a timeout or a body limit) with one naming the status.
pub async fn problem_fallback(response: Response) -> Response {
    let status = response.status();
    if !(status.is_client_error() || status.is_server_error()) {
        return response;
    }
    let is_problem = response
        .headers()
        .get(header::CONTENT_TYPE)
        .is_some_and(|v| v.as_bytes().starts_with(PROBLEM_JSON.as_bytes()));
    if is_problem {
        return response;
    }
    let (kind, detail) = match status {
        StatusCode::NOT_FOUND => ("no-route", "no such route (see /openapi.yaml)".to_string()),
        StatusCode::METHOD_NOT_ALLOWED => (
            "method-not-allowed",
            "this route does not accept that method (see /openapi.yaml)".to_string(),
        ),
        StatusCode::REQUEST_TIMEOUT => (
            "timeout",
            "the request took longer than the server's request timeout".to_string(),
        ),
        StatusCode::PAYLOAD_TOO_LARGE => (
            "too-large",
            "request body exceeds the server's body limit".to_string(),
        ),
        _ => (
            "http",
            status.canonical_reason().unwrap_or("error").to_string(),
        ),
    };
    let (mut parts, _) = response.into_parts();
    let problem = Problem::new(status, kind, detail);
    parts
        .headers
        .insert(header::CONTENT_TYPE, HeaderValue::from_static(PROBLEM_JSON));
    parts.headers.remove(header::CONTENT_LENGTH);
    Response::from_parts(
        parts,
        Body::from(serde_json::to_vec(&problem).unwrap_or_default()),
    )
}
