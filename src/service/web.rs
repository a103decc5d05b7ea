//! The web page at `/` (files of `web/`, embedded in the binary) and the example cases it offers
//! (`GET /v1/fixtures`, `GET /v1/fixtures/{name}`, a chosen set of `fixtures/*.json`).
//!
//! The page is static and fetches nothing but this server's own routes, so `crashfit serve`
//! needs no other files and the page works without network access. It needs no token; the `/v1`
//! calls it makes carry the token the user types into it.

use axum::extract::Path;
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use serde::Serialize;
use utoipa::ToSchema;

use super::error::{ApiError, Problem};
use super::AppState;

/// A file of the page: its name under `/web/`, media type and content.
struct Asset {
    name: &'static str,
    content_type: &'static str,
    body: &'static str,
}

/// The page's scripts and styles, served at `/web/{name}`.
const ASSETS: &[Asset] = &[
    Asset { name: "app.js", content_type: "text/javascript; charset=utf-8", body: include_str!("../../web/app.js") },
    Asset { name: "api.js", content_type: "text/javascript; charset=utf-8", body: include_str!("../../web/api.js") },
    Asset {
        name: "scene.js",
        content_type: "text/javascript; charset=utf-8",
        body: include_str!("../../web/scene.js"),
    },
    Asset {
        name: "editor.js",
        content_type: "text/javascript; charset=utf-8",
        body: include_str!("../../web/editor.js"),
    },
    Asset {
        name: "units.js",
        content_type: "text/javascript; charset=utf-8",
        body: include_str!("../../web/units.js"),
    },
    Asset {
        name: "uncertainty.js",
        content_type: "text/javascript; charset=utf-8",
        body: include_str!("../../web/uncertainty.js"),
    },
    Asset { name: "style.css", content_type: "text/css; charset=utf-8", body: include_str!("../../web/style.css") },
];

const INDEX_HTML: &str = include_str!("../../web/index.html");

/// Everything the page loads comes from this origin; inline scripts are never needed.
const CONTENT_SECURITY_POLICY: &str =
    "default-src 'self'; img-src 'self' data: blob:; object-src 'none'; base-uri 'none'; frame-ancestors 'none'";

/// An example case shipped with the binary.
struct Fixture {
    name: &'static str,
    json: &'static str,
}

/// The example cases, in the order the page lists them.
const FIXTURES: &[Fixture] = &[
    Fixture { name: "flagship_scene", json: include_str!("../../fixtures/flagship_scene.json") },
    Fixture { name: "flagship", json: include_str!("../../fixtures/flagship.json") },
    Fixture { name: "flagship_tuned", json: include_str!("../../fixtures/flagship_tuned.json") },
    Fixture { name: "flagship_no_steering", json: include_str!("../../fixtures/flagship_no_steering.json") },
    Fixture { name: "fit_paper_steering_free", json: include_str!("../../fixtures/fit_paper_steering_free.json") },
    Fixture { name: "fit_paper_half_steering", json: include_str!("../../fixtures/fit_paper_half_steering.json") },
    Fixture { name: "fit_paper_no_steering", json: include_str!("../../fixtures/fit_paper_no_steering.json") },
    Fixture { name: "spin_check", json: include_str!("../../fixtures/spin_check.json") },
    Fixture { name: "spin_check_cg_height", json: include_str!("../../fixtures/spin_check_cg_height.json") },
    Fixture { name: "braked_steered", json: include_str!("../../fixtures/braked_steered.json") },
    Fixture { name: "straight_skid", json: include_str!("../../fixtures/straight_skid.json") },
    Fixture { name: "barrier_and_pole", json: include_str!("../../fixtures/barrier_and_pole.json") },
    Fixture { name: "secondary_rear_end", json: include_str!("../../fixtures/secondary_rear_end.json") },
];

/// One shipped example case.
#[derive(Clone, Debug, PartialEq, Serialize, ToSchema)]
pub struct FixtureSummary {
    /// Name to fetch it by (`GET /v1/fixtures/{name}`).
    pub name: String,
    /// The case's own `name`.
    pub title: String,
    /// Number of vehicles (1: a run-out case, 2: a collision).
    pub vehicles: usize,
    /// True when the case has an `evidence` block.
    pub has_evidence: bool,
    /// True when the case has a `fit` block (it can be submitted to `POST /v1/fits`).
    pub has_fit: bool,
}

/// The shipped example cases.
#[derive(Clone, Debug, PartialEq, Serialize, ToSchema)]
pub struct FixtureList {
    /// The cases, in the order the web page lists them.
    pub items: Vec<FixtureSummary>,
}

fn summary(fixture: &Fixture) -> Result<FixtureSummary, ApiError> {
    let case: serde_json::Value = serde_json::from_str(fixture.json).map_err(ApiError::internal)?;
    Ok(FixtureSummary {
        name: fixture.name.to_string(),
        title: case["name"].as_str().unwrap_or(fixture.name).to_string(),
        vehicles: case["vehicles"].as_array().map_or(0, Vec::len),
        has_evidence: case.get("evidence").is_some_and(|e| !e.is_null()),
        has_fit: case.get("fit").is_some_and(|f| !f.is_null()),
    })
}

/// List the example cases shipped with the server.
#[utoipa::path(
    get,
    path = "/v1/fixtures",
    tag = "fixtures",
    responses(
        (status = 200, description = "The example cases", body = FixtureList),
        (status = 401, description = "Missing or wrong bearer token", body = Problem, content_type = "application/problem+json"),
    ),
    security((), ("bearer" = []))
)]
pub async fn list_fixtures() -> Result<Json<FixtureList>, ApiError> {
    Ok(Json(FixtureList { items: FIXTURES.iter().map(summary).collect::<Result<_, _>>()? }))
}

/// An example case, as a `crashfit.case/1` document.
#[utoipa::path(
    get,
    path = "/v1/fixtures/{name}",
    tag = "fixtures",
    params(("name" = String, Path, description = "Fixture name, from `GET /v1/fixtures`")),
    responses(
        (status = 200, description = "The `crashfit.case/1` document", body = crate::case::CaseSpec),
        (status = 401, description = "Missing or wrong bearer token", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "Unknown fixture", body = Problem, content_type = "application/problem+json"),
    ),
    security((), ("bearer" = []))
)]
pub async fn get_fixture(Path(name): Path<String>) -> Result<Response, ApiError> {
    let fixture = FIXTURES
        .iter()
        .find(|f| f.name == name)
        .ok_or_else(|| ApiError::NotFound(format!("no fixture named {name:?}; GET /v1/fixtures lists them")))?;
    Ok(([(header::CONTENT_TYPE, HeaderValue::from_static("application/json"))], fixture.json).into_response())
}

fn static_response(content_type: &'static str, body: &'static str) -> Response {
    (
        StatusCode::OK,
        [
            (header::CONTENT_TYPE, HeaderValue::from_static(content_type)),
            // The files change with the binary; revalidating keeps a new build's page consistent.
            (header::CACHE_CONTROL, HeaderValue::from_static("no-cache")),
            (header::X_CONTENT_TYPE_OPTIONS, HeaderValue::from_static("nosniff")),
            (header::CONTENT_SECURITY_POLICY, HeaderValue::from_static(CONTENT_SECURITY_POLICY)),
        ],
        body,
    )
        .into_response()
}

async fn index() -> Response {
    static_response("text/html; charset=utf-8", INDEX_HTML)
}

async fn asset(Path(name): Path<String>) -> Result<Response, ApiError> {
    ASSETS
        .iter()
        .find(|a| a.name == name)
        .map(|a| static_response(a.content_type, a.body))
        .ok_or_else(|| ApiError::NotFound(format!("no page file named {name:?}")))
}

/// The page's routes (`/`, `/web/{name}`), open to everyone: the token guards only `/v1`.
pub fn page_routes() -> Router<AppState> {
    Router::new().route("/", get(index)).route("/web/{name}", get(asset))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_fixture_is_a_valid_case_with_a_summary() {
        for fixture in FIXTURES {
            let spec = crate::case::parse_case(fixture.json).unwrap_or_else(|e| panic!("{}: {e}", fixture.name));
            let s = summary(fixture).unwrap();
            assert_eq!(s.vehicles, spec.vehicles.len(), "{}", fixture.name);
            assert_eq!(s.has_evidence, spec.evidence.is_some(), "{}", fixture.name);
            assert_eq!(s.has_fit, spec.fit.is_some(), "{}", fixture.name);
        }
    }

    #[test]
    fn the_page_names_only_files_that_are_served() {
        for name in ["web/app.js", "web/style.css"] {
            assert!(INDEX_HTML.contains(&format!("/{name}")), "index.html loads /{name}");
        }
        for a in ASSETS.iter().filter(|a| a.name.ends_with(".js")) {
            for line in a.body.lines().filter(|l| l.trim_start().starts_with("import ")) {
                let target = line.split(['"', '\'']).nth(1).unwrap_or("");
                let file = target.trim_start_matches("./");
                assert!(ASSETS.iter().any(|b| b.name == file), "{} imports {target}, which is not served", a.name);
            }
        }
    }
}
