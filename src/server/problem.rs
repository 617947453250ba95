//! Errors as `application/problem+json` (RFC 9457): `type`, `title`, `status`, `detail`, and
//! for input errors an `errors` list naming each offending field by RFC 6901 pointer (and
//! line, for CSV).
//!
//! Handlers return [`Problem`]; [`problem_fallback`] turns any other error response (unknown
//! route, wrong method, timeout) into one too, so a client only ever parses one error shape.
//! Kinds are the [`Kind`] enum. Internal details never reach a client: [`log_server_errors`]
//! logs every 5xx with its cause and answers a 500 with a generic message and the request id.

use axum::body::Body;
use axum::extract::Request;
use axum::http::{HeaderValue, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use serde::Serialize;

use crate::dataset::{LoadError, ValidationErrors, json_pointer};

/// What a client is told of an internal error.
pub const INTERNAL_DETAIL: &str = "internal error";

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

/// Every kind of problem the service answers with: `type` is `urn:handover:problem:{name}`.
/// openapi.yaml lists the same kinds (a test checks both ways).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    Validation,
    MalformedJson,
    MalformedCsv,
    InvalidModel,
    Query,
    Path,
    Body,
    UnsupportedMediaType,
    NotFound,
    Unauthorized,
    Forbidden,
    WebsocketRequired,
    TooManySessions,
    Overloaded,
    NoRoute,
    MethodNotAllowed,
    ModelNotReady,
    TooLarge,
    Timeout,
    FitQueueFull,
    Internal,
    Http,
}

impl Kind {
    pub const ALL: [Kind; 22] = [
        Kind::Validation,
        Kind::MalformedJson,
        Kind::MalformedCsv,
        Kind::InvalidModel,
        Kind::Query,
        Kind::Path,
        Kind::Body,
        Kind::UnsupportedMediaType,
        Kind::NotFound,
        Kind::Unauthorized,
        Kind::Forbidden,
        Kind::WebsocketRequired,
        Kind::TooManySessions,
        Kind::Overloaded,
        Kind::NoRoute,
        Kind::MethodNotAllowed,
        Kind::ModelNotReady,
        Kind::TooLarge,
        Kind::Timeout,
        Kind::FitQueueFull,
        Kind::Internal,
        Kind::Http,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Kind::Validation => "validation",
            Kind::MalformedJson => "malformed-json",
            Kind::MalformedCsv => "malformed-csv",
            Kind::InvalidModel => "invalid-model",
            Kind::Query => "query",
            Kind::Path => "path",
            Kind::Body => "body",
            Kind::UnsupportedMediaType => "unsupported-media-type",
            Kind::NotFound => "not-found",
            Kind::Unauthorized => "unauthorized",
            Kind::Forbidden => "forbidden",
            Kind::WebsocketRequired => "websocket-required",
            Kind::TooManySessions => "too-many-sessions",
            Kind::Overloaded => "overloaded",
            Kind::NoRoute => "no-route",
            Kind::MethodNotAllowed => "method-not-allowed",
            Kind::ModelNotReady => "model-not-ready",
            Kind::TooLarge => "too-large",
            Kind::Timeout => "timeout",
            Kind::FitQueueFull => "fit-queue-full",
            Kind::Internal => "internal",
            Kind::Http => "http",
        }
    }
}

/// The cause of a server error, attached to its response for [`log_server_errors`], which
/// logs it (for a 500 the client only sees a generic message and the request id).
#[derive(Debug, Clone)]
pub struct ServerErrorCause(pub String);

/// An RFC 9457 problem document.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Problem {
    /// `urn:handover:problem:{kind}`, one per kind of failure (listed in openapi.yaml).
    #[serde(rename = "type")]
    pub type_uri: String,
    pub title: &'static str,
    pub status: u16,
    pub detail: String,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub errors: Vec<FieldError>,
    /// Issues found beyond those listed in `errors`.
    #[serde(skip_serializing_if = "is_zero")]
    pub omitted: usize,
    /// What went wrong inside, for the log only (internal errors).
    #[serde(skip)]
    pub cause: Option<Box<str>>,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

impl Problem {
    pub fn new(status: StatusCode, kind: Kind, detail: impl Into<String>) -> Self {
        Self {
            type_uri: format!("urn:handover:problem:{}", kind.name()),
            title: status.canonical_reason().unwrap_or("Error"),
            status: status.as_u16(),
            detail: detail.into(),
            errors: Vec::new(),
            omitted: 0,
            cause: None,
        }
    }

    /// What the log says of a server error (see [`log_server_errors`]).
    pub fn with_cause(mut self, cause: impl Into<String>) -> Self {
        self.cause = Some(cause.into().into_boxed_str());
        self
    }

    pub fn with_errors(mut self, errors: Vec<FieldError>) -> Self {
        self.errors = errors;
        self
    }

    pub fn not_found(what: &str, id: &str) -> Self {
        Self::new(
            StatusCode::NOT_FOUND,
            Kind::NotFound,
            format!("no {what} with id {id:?}"),
        )
    }

    /// A request body that is not valid JSON of the expected shape.
    pub fn malformed_json(e: &serde_path_to_error::Error<serde_json::Error>) -> Self {
        let pointer = json_pointer(e.path());
        let inner = e.inner();
        Self::new(
            StatusCode::BAD_REQUEST,
            Kind::MalformedJson,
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
            Kind::Validation,
            format!("{pointer}: {detail}"),
        )
        .with_errors(vec![FieldError {
            pointer,
            detail,
            line: None,
        }])
    }

    /// An internal error: the client gets [`INTERNAL_DETAIL`] (and the request id, added by
    /// [`log_server_errors`]), the log gets `cause`.
    pub fn internal(cause: impl Into<String>) -> Self {
        Self::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            Kind::Internal,
            INTERNAL_DETAIL,
        )
        .with_cause(cause)
    }
}

impl From<axum::extract::rejection::QueryRejection> for Problem {
    fn from(e: axum::extract::rejection::QueryRejection) -> Self {
        Problem::new(StatusCode::BAD_REQUEST, Kind::Query, e.body_text())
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
            Kind::Validation,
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
                Kind::MalformedJson,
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
                    Kind::MalformedCsv,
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
        if let Some(cause) = self.cause {
            response
                .extensions_mut()
                .insert(ServerErrorCause(cause.into()));
        }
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
        StatusCode::NOT_FOUND => (
            Kind::NoRoute,
            "no such route (see /openapi.yaml)".to_string(),
        ),
        StatusCode::METHOD_NOT_ALLOWED => (
            Kind::MethodNotAllowed,
            "this route does not accept that method (see /openapi.yaml)".to_string(),
        ),
        StatusCode::REQUEST_TIMEOUT => (
            Kind::Timeout,
            "the request took longer than the server's request timeout".to_string(),
        ),
        StatusCode::PAYLOAD_TOO_LARGE => (
            Kind::TooLarge,
            "request body exceeds the server's body limit".to_string(),
        ),
        _ => (
            Kind::Http,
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

/// Logs every 5xx response once, with its cause where the handler gave one; an internal
/// error's body becomes [`INTERNAL_DETAIL`] and the request id to quote (the cause stays in
/// the log).
pub async fn log_server_errors(request: Request, next: Next) -> Response {
    let id = request
        .headers()
        .get("x-request-id")
        .and_then(|v| v.to_str().ok())
        .unwrap_or("-")
        .to_owned();
    let method = request.method().clone();
    let path = request.uri().path().to_owned();
    let response = next.run(request).await;
    let status = response.status();
    if !status.is_server_error() {
        return response;
    }
    let cause = response.extensions().get::<ServerErrorCause>().cloned();
    let cause = cause.map_or_else(|| "(none given)".to_string(), |c| c.0);
    if status != StatusCode::INTERNAL_SERVER_ERROR {
        // 503 and the like: the server is busy, not broken.
        tracing::warn!(request_id = %id, %method, %path, status = status.as_u16(), %cause, "refused");
        return response;
    }
    tracing::error!(request_id = %id, %method, %path, status = status.as_u16(), %cause, "internal error");
    let problem = Problem::new(
        status,
        Kind::Internal,
        format!("{INTERNAL_DETAIL}; request id {id}"),
    );
    let (mut parts, _) = response.into_parts();
    parts
        .headers
        .insert(header::CONTENT_TYPE, HeaderValue::from_static(PROBLEM_JSON));
    parts.headers.remove(header::CONTENT_LENGTH);
    Response::from_parts(
        parts,
        Body::from(serde_json::to_vec(&problem).unwrap_or_default()),
    )
}
