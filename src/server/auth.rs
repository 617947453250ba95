//! Optional bearer-token authentication (RFC 6750).
//!
//! With tokens configured (`HANDOVER_API_TOKEN`, or `HANDOVER_API_TOKEN_FILE` with one token
//! per line), every mutating request (`POST`, `DELETE`, ...) needs `Authorization: Bearer
//! TOKEN`; with `HANDOVER_AUTH_READS` set, so do reads and streams, except `/healthz`,
//! `/readyz`, `/openapi.yaml` and the `/view` page (probes, the contract and a page without
//! data stay open). A WebSocket client that
//! cannot set headers (a browser) may pass `?access_token=TOKEN` on the stream, watch and rosbridge routes; it is
//! removed from the URI before anything else sees it, percent-decoded. `OPTIONS` (CORS preflights)
//! never needs a token. Tokens are compared in constant time
//! (`subtle`) and never logged. A refusal is 401 problem+json with `WWW-Authenticate`.

use std::sync::Arc;

use axum::extract::{Request, State};
use axum::http::{HeaderValue, Method, StatusCode, Uri, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use subtle::ConstantTimeEq;

use super::AppState;
use super::problem::{Kind, Problem};

/// Shortest token accepted, so that a token cannot be guessed.
pub const MIN_TOKEN_LEN: usize = 16;

/// The configured tokens and what they guard.
#[derive(Clone, Default)]
pub struct Auth {
    tokens: Vec<Vec<u8>>,
    reads: bool,
}

impl std::fmt::Debug for Auth {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Auth")
            .field("tokens", &self.tokens.len())
            .field("reads", &self.reads)
            .finish()
    }
}

impl Auth {
    /// `tokens` empty: no authentication.
    pub fn new(tokens: &[crate::server::config::Secret], reads: bool) -> Self {
        Self {
            tokens: tokens.iter().map(|t| t.0.as_bytes().to_vec()).collect(),
            reads,
        }
    }

    pub fn enabled(&self) -> bool {
        !self.tokens.is_empty()
    }

    pub fn guards_reads(&self) -> bool {
        self.enabled() && self.reads
    }

    /// Whether `presented` is one of the tokens; every token is compared in full.
    pub fn accepts(&self, presented: &[u8]) -> bool {
        let mut ok = subtle::Choice::from(0);
        for token in &self.tokens {
            ok |= token.as_slice().ct_eq(presented);
        }
        ok.into()
    }

    fn needed(&self, method: &Method, path: &str) -> bool {
        if !self.enabled() {
            return false;
        }
        // A CORS preflight carries no credentials by design and reads nothing.
        if *method == Method::OPTIONS {
            return false;
        }
        let read = matches!(*method, Method::GET | Method::HEAD);
        if !read {
            return true;
        }
        self.reads
            && !matches!(
                path,
                "/healthz" | "/readyz" | "/openapi.yaml" | "/view" | "/view/view.js"
            )
    }
}

/// Reads tokens from a file: one per line, blank lines and `#` comments ignored.
pub fn read_token_file(path: &std::path::Path) -> std::io::Result<Vec<String>> {
    Ok(std::fs::read_to_string(path)?
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(str::to_owned)
        .collect())
}

/// Splits `access_token` off a query string; returns the token and the rest.
fn take_query_token(uri: &Uri) -> (Option<String>, Option<Uri>) {
    let Some(query) = uri.query() else {
        return (None, None);
    };
    let mut token = None;
    let rest: Vec<&str> = query
        .split('&')
        .filter(|kv| match kv.strip_prefix("access_token=") {
            Some(t) => {
                // Percent-decoded like any query value (`+` is a space in a form query).
                let decoded: String = form_urlencoded::parse(format!("t={t}").as_bytes())
                    .next()
                    .map(|(_, v)| v.into_owned())
                    .unwrap_or_default();
                token = Some(decoded);
                false
            }
            None => true,
        })
        .collect();
    if token.is_none() {
        return (None, None);
    }
    let path_and_query = if rest.is_empty() {
        uri.path().to_string()
    } else {
        format!("{}?{}", uri.path(), rest.join("&"))
    };
    let mut parts = uri.clone().into_parts();
    parts.path_and_query = path_and_query.parse().ok();
    (token, Uri::from_parts(parts).ok())
}

/// The middleware.
pub async fn require(
    State(state): State<Arc<AppState>>,
    mut request: Request,
    next: Next,
) -> Response {
    let path = request.uri().path();
    let websocket = path.ends_with("/stream")
        || path.ends_with("/watch")
        || path == "/rosbridge"
        || path == "/";
    let (query_token, stripped) = if websocket {
        take_query_token(request.uri())
    } else {
        (None, None)
    };
    if let Some(uri) = stripped {
        *request.uri_mut() = uri;
    }
    let auth = &state.auth;
    if !auth.needed(request.method(), request.uri().path()) {
        return next.run(request).await;
    }
    let header_token = request
        .headers()
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| {
            let (scheme, token) = v.split_once(' ')?;
            scheme
                .eq_ignore_ascii_case("bearer")
                .then(|| token.trim().to_string())
        });
    let presented = header_token.or(query_token);
    match presented {
        Some(t) if auth.accepts(t.as_bytes()) => next.run(request).await,
        presented => {
            let detail = if presented.is_some() {
                "the bearer token is not valid"
            } else {
                "this request needs an Authorization: Bearer token (HANDOVER_API_TOKEN)"
            };
            let mut response =
                Problem::new(StatusCode::UNAUTHORIZED, Kind::Unauthorized, detail).into_response();
            response.headers_mut().insert(
                header::WWW_AUTHENTICATE,
                HeaderValue::from_static("Bearer realm=\"handover\""),
            );
            response
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::server::config::Secret;

    #[test]
    fn tokens_guard_writes_and_optionally_reads() {
        let open = Auth::new(&[], true);
        assert!(!open.needed(&Method::POST, "/v1/models"));
        let writes = Auth::new(&[Secret("a".repeat(16))], false);
        assert!(writes.needed(&Method::POST, "/v1/models"));
        assert!(writes.needed(&Method::DELETE, "/v1/models/x"));
        assert!(!writes.needed(&Method::GET, "/v1/models"));
        let all = Auth::new(&[Secret("a".repeat(16))], true);
        assert!(all.needed(&Method::GET, "/v1/models/x/stream"));
        assert!(!all.needed(&Method::GET, "/healthz"));
        assert!(all.accepts("a".repeat(16).as_bytes()));
        assert!(!all.accepts("a".repeat(15).as_bytes()));
        assert!(!all.accepts(b""));
    }

    #[test]
    fn the_query_token_is_removed_from_the_uri() {
        let uri: Uri = "/v1/models/m/stream?theta_nom=0.8&access_token=secret"
            .parse()
            .expect("uri");
        let (token, rest) = take_query_token(&uri);
        assert_eq!(token.as_deref(), Some("secret"));
        assert_eq!(
            rest.expect("uri").to_string(),
            "/v1/models/m/stream?theta_nom=0.8"
        );
        let uri: Uri = "/v1/models/m/stream?access_token=secret"
            .parse()
            .expect("uri");
        assert_eq!(
            take_query_token(&uri).1.expect("uri").to_string(),
            "/v1/models/m/stream"
        );
        let uri: Uri = "/v1/models/m/stream?access_token=a%2Bb%3D%26c+d"
            .parse()
            .expect("uri");
        assert_eq!(take_query_token(&uri).0.as_deref(), Some("a+b=&c d"));
        let uri: Uri = "/v1/models/m/stream?theta_nom=0.8".parse().expect("uri");
        assert_eq!(take_query_token(&uri), (None, None));
    }
}
