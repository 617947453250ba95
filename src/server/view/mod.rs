//! `/view`: a browser page for looking at sessions (the paper's Fig. 2 live, beside the
//! observed and predicted hand path). The page and its script are plain HTML, SVG and
//! JavaScript embedded in the binary: nothing to build, nothing fetched from elsewhere. The
//! script talks only to the public API (REST and the stream and watch WebSockets), so it is
//! also a reference client of the streaming protocol.

use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};

const PAGE: &str = include_str!("index.html");
const SCRIPT: &str = include_str!("view.js");

/// Same-origin everything: the page loads nothing from elsewhere and talks only to this
/// server (`'self'` covers its `ws:`/`wss:` origin too).
const CSP: &str = "default-src 'self'; style-src 'self' 'unsafe-inline'; connect-src 'self'; \
                   img-src 'self' data:; frame-ancestors 'none'; base-uri 'none'; form-action 'none'";

fn asset(body: &'static str, content_type: &'static str) -> Response {
    (
        StatusCode::OK,
        [
            (header::CONTENT_TYPE, HeaderValue::from_static(content_type)),
            (
                header::CONTENT_SECURITY_POLICY,
                HeaderValue::from_static(CSP),
            ),
            (
                header::X_CONTENT_TYPE_OPTIONS,
                HeaderValue::from_static("nosniff"),
            ),
            (header::CACHE_CONTROL, HeaderValue::from_static("no-cache")),
        ],
        body,
    )
        .into_response()
}

/// `GET /view`.
pub async fn page() -> Response {
    asset(PAGE, "text/html; charset=utf-8")
}

/// `GET /view/view.js`.
pub async fn script() -> Response {
    asset(SCRIPT, "text/javascript; charset=utf-8")
}
