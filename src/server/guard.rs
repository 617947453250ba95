//! Checks at the trust boundary, before authentication and before any body is read:
//!
//! - `Host` must be one of [`AllowedHosts`] (403 otherwise): a page that rebinds its own DNS
//!   name to 127.0.0.1 still sends its own name as `Host`.
//! - A WebSocket upgrade's `Origin`, when there is one, must be the server's own origin (same
//!   authority as `Host`) or one of `--cors-origins` (403 otherwise): browsers do not apply
//!   CORS to WebSockets, so a page on another site could otherwise open a stream. Clients
//!   that are not browsers send no `Origin` and pass.
//! - A `Content-Length` above twice `--max-body-bytes` is answered 413 at once, without reading the
//!   body, and the connection is closed.

use std::net::SocketAddr;
use std::sync::Arc;

use axum::extract::{Request, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use super::AppState;
use super::problem::{Kind, Problem};

/// The `Host` values the server answers.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum AllowedHosts {
    /// Any `Host` (a wildcard bind without `--allowed-hosts`, or `--allowed-hosts '*'`).
    Any,
    /// These hosts; a `None` port matches any port.
    List(Vec<(String, Option<u16>)>),
}

impl AllowedHosts {
    /// From `--allowed-hosts` (`host` or `host:port`, `[v6]` or `[v6]:port`, or `*`); when it
    /// is empty, the bound address, `localhost`, `127.0.0.1` and `[::1]`, each with or without
    /// the bound port, or any host for a wildcard bind (0.0.0.0, [::]).
    pub fn new(configured: &[String], bound: SocketAddr) -> Result<Self, String> {
        if configured.iter().any(|h| h.trim() == "*") {
            return Ok(Self::Any);
        }
        if !configured.is_empty() {
            let mut list = Vec::new();
            for entry in configured {
                let parsed = split_host_port(entry.trim()).ok_or_else(|| {
                    format!("--allowed-hosts: {entry:?} is not host or host:port")
                })?;
                list.push(parsed);
            }
            return Ok(Self::List(list));
        }
        if bound.ip().is_unspecified() {
            return Ok(Self::Any);
        }
        let port = Some(bound.port());
        let own = match bound {
            SocketAddr::V4(a) => a.ip().to_string(),
            SocketAddr::V6(a) => format!("[{}]", a.ip()),
        };
        let mut list: Vec<(String, Option<u16>)> = ["localhost", "127.0.0.1", "[::1]"]
            .iter()
            .map(|h| (h.to_string(), port))
            .collect();
        if !list.iter().any(|(h, _)| *h == own) {
            list.push((own, port));
        }
        Ok(Self::List(list))
    }

    /// These hosts, also on the port of a second listener bound to `also` (the rosbridge
    /// listener): each default host is answered on both ports.
    pub fn also_on(self, also: SocketAddr) -> Self {
        match self {
            Self::List(list) => {
                let mut extra: Vec<(String, Option<u16>)> = list
                    .iter()
                    .filter(|(_, port)| port.is_some())
                    .map(|(host, _)| (host.clone(), Some(also.port())))
                    .collect();
                extra.retain(|e| !list.contains(e));
                Self::List(list.into_iter().chain(extra).collect())
            }
            any => any,
        }
    }

    /// Whether a request with this `Host` is answered.
    pub fn allows(&self, host: &str) -> bool {
        let list = match self {
            Self::Any => return true,
            Self::List(list) => list,
        };
        let Some((name, port)) = split_host_port(host) else {
            return false;
        };
        list.iter().any(|(allowed, allowed_port)| {
            *allowed == name && (allowed_port.is_none() || port.is_none() || port == *allowed_port)
        })
    }
}

/// `host[:port]` or `[v6][:port]`, host lower-cased; `None` when malformed.
fn split_host_port(value: &str) -> Option<(String, Option<u16>)> {
    let value = value.to_ascii_lowercase();
    let (host, port) = if let Some(rest) = value.strip_prefix('[') {
        let (v6, after) = rest.split_once(']')?;
        let port = match after {
            "" => None,
            p => Some(p.strip_prefix(':')?),
        };
        (format!("[{v6}]"), port)
    } else {
        match value.rsplit_once(':') {
            Some((h, p)) => (h.to_string(), Some(p)),
            None => (value.clone(), None),
        }
    };
    if host.is_empty() || host.contains(['/', '@', ' ']) {
        return None;
    }
    let port = match port {
        None => None,
        Some(p) => Some(p.parse::<u16>().ok()?),
    };
    Some((host, port))
}

/// Whether a WebSocket upgrade from `origin` may proceed: same authority as `host`, or one of
/// the CORS origins (`*` among them allows all). `null` (sandboxed pages, files) never does.
pub fn origin_allowed(origin: &str, host: Option<&str>, cors_origins: &[String]) -> bool {
    let origin = origin.trim().to_ascii_lowercase();
    if cors_origins
        .iter()
        .any(|o| o == "*" || o.trim().trim_end_matches('/').eq_ignore_ascii_case(&origin))
    {
        return true;
    }
    let authority = origin
        .strip_prefix("http://")
        .or_else(|| origin.strip_prefix("https://"));
    match (authority, host) {
        (Some(authority), Some(host)) => authority == host.to_ascii_lowercase(),
        _ => false,
    }
}

fn is_websocket_upgrade(headers: &HeaderMap) -> bool {
    headers
        .get(header::UPGRADE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.eq_ignore_ascii_case("websocket"))
}

/// The request's `Host`: the header, or the authority of an absolute URI.
fn host_of(request: &Request) -> Option<String> {
    request
        .headers()
        .get(header::HOST)
        .and_then(|v| v.to_str().ok())
        .map(str::to_owned)
        .or_else(|| request.uri().authority().map(|a| a.as_str().to_owned()))
}

/// The request's `Content-Length`, when it is a number.
pub fn announced_length(headers: &HeaderMap) -> Option<u64> {
    headers
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.trim().parse::<u64>().ok())
}

/// The 413 for a body announced over `limit` bytes, answered before any of it is read.
pub fn announced_too_large(length: u64, limit: usize) -> Problem {
    Problem::new(
        StatusCode::PAYLOAD_TOO_LARGE,
        Kind::TooLarge,
        format!(
            "Content-Length {length} exceeds the limit of {limit} bytes \
             (HANDOVER_MAX_BODY_BYTES); the body was not read"
        ),
    )
}

fn forbidden(detail: String) -> Response {
    Problem::new(StatusCode::FORBIDDEN, Kind::Forbidden, detail).into_response()
}

/// The middleware.
pub async fn check(State(state): State<Arc<AppState>>, request: Request, next: Next) -> Response {
    let host = host_of(&request);
    if let Some(host) = &host
        && !state.allowed_hosts.allows(host)
    {
        return forbidden(format!(
            "Host {host:?} is not one this server answers (HANDOVER_ALLOWED_HOSTS)"
        ));
    }
    if is_websocket_upgrade(request.headers())
        && let Some(origin) = request.headers().get(header::ORIGIN)
    {
        let origin = origin.to_str().unwrap_or("");
        if !origin_allowed(origin, host.as_deref(), &state.config.cors_origins) {
            return forbidden(format!(
                "WebSocket Origin {origin:?} is neither this server nor one of the CORS origins \
                 (HANDOVER_CORS_ORIGINS)"
            ));
        }
    }
    let limit = state.config.max_body_bytes;
    let announced = announced_length(request.headers());
    // Up to twice the limit the body is still read (and discarded, `drain`) after the 413, so
    // that a client still uploading gets the answer; beyond that it is not read at all.
    if let Some(length) = announced
        && length > 2 * limit as u64
    {
        let mut response = announced_too_large(length, limit).into_response();
        // The unread body stays on the socket: the connection cannot carry another request.
        response
            .headers_mut()
            .insert(header::CONNECTION, HeaderValue::from_static("close"));
        return response;
    }
    next.run(request).await
}

#[cfg(test)]
mod tests {
    use super::*;

    fn addr(s: &str) -> SocketAddr {
        s.parse().expect("address")
    }

    #[test]
    fn default_hosts_are_loopback_names_and_the_bound_address() {
        let hosts = AllowedHosts::new(&[], addr("127.0.0.1:8080")).expect("hosts");
        for ok in [
            "localhost",
            "localhost:8080",
            "LOCALHOST:8080",
            "127.0.0.1:8080",
            "127.0.0.1",
            "[::1]:8080",
            "[::1]",
        ] {
            assert!(hosts.allows(ok), "{ok}");
        }
        for bad in [
            "attacker.example",
            "attacker.example:8080",
            "localhost:9090",
            "localhost.attacker.example",
            "127.0.0.1:8080@evil",
            "",
        ] {
            assert!(!hosts.allows(bad), "{bad}");
        }
        let both = AllowedHosts::new(&[], addr("127.0.0.1:8080"))
            .expect("hosts")
            .also_on(addr("127.0.0.1:9090"));
        assert!(both.allows("localhost:9090") && both.allows("127.0.0.1:8080"));
        assert!(!both.allows("localhost:9091"));
        let lan = AllowedHosts::new(&[], addr("10.1.2.3:80")).expect("hosts");
        assert!(lan.allows("10.1.2.3") && lan.allows("10.1.2.3:80") && lan.allows("localhost"));
        assert_eq!(
            AllowedHosts::new(&[], addr("0.0.0.0:8080")),
            Ok(AllowedHosts::Any)
        );
        assert_eq!(
            AllowedHosts::new(&[], addr("[::]:8080")),
            Ok(AllowedHosts::Any)
        );
    }

    #[test]
    fn configured_hosts_replace_the_defaults() {
        let hosts = AllowedHosts::new(
            &["lab-gpu.local".into(), "10.0.0.5:8080".into()],
            addr("0.0.0.0:8080"),
        )
        .expect("hosts");
        assert!(hosts.allows("lab-gpu.local:1234") && hosts.allows("10.0.0.5:8080"));
        assert!(!hosts.allows("10.0.0.5:9000") && !hosts.allows("localhost"));
        assert!(AllowedHosts::new(&["a b".into()], addr("0.0.0.0:1")).is_err());
        assert_eq!(
            AllowedHosts::new(&["*".into()], addr("127.0.0.1:1")),
            Ok(AllowedHosts::Any)
        );
    }

    #[test]
    fn websocket_origins_are_same_origin_or_listed() {
        let none: &[String] = &[];
        assert!(origin_allowed(
            "http://localhost:8080",
            Some("localhost:8080"),
            none
        ));
        assert!(!origin_allowed(
            "http://evil.example",
            Some("localhost:8080"),
            none
        ));
        assert!(!origin_allowed("null", Some("localhost:8080"), none));
        assert!(!origin_allowed("http://localhost:8080", None, none));
        let listed = ["http://lab.example:3000".to_string()];
        assert!(origin_allowed(
            "http://lab.example:3000",
            Some("x:1"),
            &listed
        ));
        assert!(origin_allowed("*", Some("x:1"), &["*".to_string()]));
    }
}
