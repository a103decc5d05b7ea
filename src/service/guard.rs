//! Cross-site protection, applied to every request before routing.
//!
//! - **Host**: without a token, a page on any web site could reach a server on the user's own
//!   machine through DNS rebinding (a name the attacker controls, re-pointed at 127.0.0.1), so the
//!   server then answers only `Host` headers naming a loopback address (`localhost` and
//!   `*.localhost`, 127.0.0.0/8, `[::1]`, any port) or one of the allowed hosts
//!   (`--allowed-host`); anything else is 421. With a token any host is answered, unless allowed
//!   hosts are configured, which are then enforced too. A request without `Host` (HTTP/1.0, or an
//!   in-process call) is not a browser's and passes.
//! - **Origin**: a write (any method but `GET`, `HEAD`, `OPTIONS`) carrying an `Origin` that is
//!   neither this server's own (same host and port as `Host`) nor the configured CORS origin is
//!   403: a foreign page may not submit or cancel jobs, even where the browser would send it
//!   without asking.
//! - **Body type**: a request with a body must declare it `application/json` (415), which a
//!   foreign page cannot do without a CORS preflight that this server does not grant.

use std::net::IpAddr;
use std::sync::Arc;

use axum::extract::{Request, State};
use axum::http::{header, HeaderMap, Method};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use super::body::require_json;
use super::error::ApiError;

/// What the guard lets through.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct GuardConfig {
    /// Answer only loopback hosts and `allowed_hosts` (set when no token is configured).
    pub loopback_only: bool,
    /// Host names (or IP literals) answered besides the loopback ones, lower case, without port.
    pub allowed_hosts: Vec<String>,
    /// The CORS origin, allowed to write cross-origin.
    pub cors_origin: Option<String>,
}

impl GuardConfig {
    /// The guard for a server with or without a token, the allowed hosts and the CORS origin.
    pub fn new(token: bool, allowed_hosts: &[String], cors_origin: Option<&str>) -> Self {
        Self {
            loopback_only: !token,
            allowed_hosts: allowed_hosts.iter().map(|h| normalise_host(h)).filter(|h| !h.is_empty()).collect(),
            cors_origin: cors_origin.map(|o| o.trim_end_matches('/').to_ascii_lowercase()),
        }
    }

    fn enforces_host(&self) -> bool {
        self.loopback_only || !self.allowed_hosts.is_empty()
    }

    /// True when `host` (a `Host` header value) may be answered.
    pub fn host_allowed(&self, host: &str) -> bool {
        if !self.enforces_host() {
            return true;
        }
        let name = normalise_host(split_port(host).0);
        is_loopback_name(&name) || self.allowed_hosts.contains(&name)
    }
}

/// Lower case, brackets of an IPv6 literal and a trailing dot removed.
fn normalise_host(host: &str) -> String {
    let h = host.trim().trim_end_matches('.').to_ascii_lowercase();
    match h.strip_prefix('[').and_then(|v| v.strip_suffix(']')) {
        Some(inner) => inner.to_string(),
        None => h,
    }
}

/// `host[:port]` or `[v6][:port]` into the host and the port text.
fn split_port(authority: &str) -> (&str, Option<&str>) {
    if authority.starts_with('[') {
        return match authority.find(']') {
            Some(end) => {
                let port = authority[end + 1..].strip_prefix(':');
                (&authority[..=end], port)
            }
            None => (authority, None),
        };
    }
    match authority.rsplit_once(':') {
        // More than one colon without brackets: a bare IPv6 address, no port.
        Some((host, _)) if host.contains(':') => (authority, None),
        Some((host, port)) => (host, Some(port)),
        None => (authority, None),
    }
}

fn is_loopback_name(name: &str) -> bool {
    if name == "localhost" || name.ends_with(".localhost") {
        return true;
    }
    name.parse::<IpAddr>().is_ok_and(is_loopback_addr)
}

/// The authority of an origin (`scheme://host[:port]`), default port dropped, lower case.
fn origin_authority(origin: &str) -> Option<String> {
    let origin = origin.trim().to_ascii_lowercase();
    let (scheme, rest) = origin.split_once("://")?;
    let authority = rest.trim_end_matches('/');
    let default = match scheme {
        "http" => "80",
        "https" => "443",
        _ => return None,
    };
    Some(without_default_port(authority, default))
}

fn without_default_port(authority: &str, default: &str) -> String {
    match split_port(authority) {
        (host, Some(port)) if port == default => host.to_string(),
        _ => authority.to_string(),
    }
}

/// The host the request names: its `Host` header, else the authority of its URI (HTTP/2).
fn request_host(req: &Request) -> Option<String> {
    match req.headers().get(header::HOST) {
        Some(v) => Some(String::from_utf8_lossy(v.as_bytes()).into_owned()),
        None => req.uri().authority().map(|a| a.as_str().to_string()),
    }
}

fn has_body(headers: &HeaderMap) -> bool {
    let declared_length = headers
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.trim().parse::<u64>().map_or(true, |n| n > 0));
    declared_length || headers.contains_key(header::TRANSFER_ENCODING)
}

/// Check one request; `Err` is the answer.
pub fn check(config: &GuardConfig, req: &Request) -> Result<(), ApiError> {
    let host = request_host(req);
    if let Some(host) = &host {
        if !config.host_allowed(host) {
            return Err(ApiError::MisdirectedRequest(host.clone()));
        }
    }
    let safe = matches!(*req.method(), Method::GET | Method::HEAD | Method::OPTIONS);
    if !safe {
        if let Some(origin) = req.headers().get(header::ORIGIN) {
            let origin = String::from_utf8_lossy(origin.as_bytes()).into_owned();
            let normalised = origin.trim().trim_end_matches('/').to_ascii_lowercase();
            let own = match (origin_authority(&origin), &host) {
                (Some(authority), Some(host)) => {
                    let host = host.trim().to_ascii_lowercase();
                    // `Host` carries no scheme: compare with the default port of either.
                    authority == host
                        || authority == without_default_port(&host, "80")
                        || authority == without_default_port(&host, "443")
                }
                _ => false,
            };
            if !own && config.cors_origin.as_deref() != Some(normalised.as_str()) {
                return Err(ApiError::CrossOrigin { method: req.method().to_string(), origin });
            }
        }
    }
    if has_body(req.headers()) {
        require_json(req.headers())?;
    }
    Ok(())
}

/// The middleware.
pub async fn guard(State(config): State<Arc<GuardConfig>>, req: Request, next: Next) -> Response {
    match check(&config, &req) {
        Ok(()) => next.run(req).await,
        Err(e) => {
            tracing::warn!(error = %e, "request refused");
            e.into_response()
        }
    }
}

/// True for an address only this machine can reach.
pub fn is_loopback_addr(ip: IpAddr) -> bool {
    match ip {
        IpAddr::V4(v4) => v4.is_loopback(),
        IpAddr::V6(v6) => v6.is_loopback() || v6.to_ipv4_mapped().is_some_and(|v4| v4.is_loopback()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loopback_names_pass_and_others_do_not() {
        let g = GuardConfig::new(false, &["crashfit.example".into()], None);
        for ok in [
            "localhost",
            "localhost:8080",
            "LOCALHOST.",
            "app.localhost:1",
            "127.0.0.1",
            "127.8.9.10:80",
            "[::1]",
            "[::1]:8080",
            "crashfit.example:443",
        ] {
            assert!(g.host_allowed(ok), "{ok}");
        }
        for bad in ["evil.example", "evil.example:8080", "10.0.0.1", "[::2]:80", "localhost.evil.example", ""] {
            assert!(!g.host_allowed(bad), "{bad}");
        }
        assert!(GuardConfig::new(true, &[], None).host_allowed("evil.example"));
        assert!(!GuardConfig::new(true, &["a.example".into()], None).host_allowed("evil.example"));
    }

    #[test]
    fn origins_compare_by_authority_with_default_ports() {
        assert_eq!(origin_authority("http://localhost:8080").as_deref(), Some("localhost:8080"));
        assert_eq!(origin_authority("https://x.example:443/").as_deref(), Some("x.example"));
        assert_eq!(origin_authority("null"), None);
        assert_eq!(split_port("[::1]:8080"), ("[::1]", Some("8080")));
        assert_eq!(split_port("::1"), ("::1", None));
    }
}
