//! The published contract says what the validation enforces.
//!
//! utoipa's attributes take only literals, so the ranges, fixed strings, list lengths and
//! alternatives that the validation checks are written into the generated OpenAPI document here,
//! from the same constants the validation reads. A rule whose target is missing from the
//! document (a renamed field) is reported by [`tighten`], and a test fails on it.
//!
//! Some rules relate two fields (a wheelbase no longer than the vehicle, a trajectory interval no
//! shorter than the time step, a motion entry per vehicle id, the simulation's cost budget, a
//! point of impact near both outlines). JSON Schema cannot state them; the schema states the
//! static bound of each field, and the server answers 422 naming the field when the relation
//! fails. `docs/service.md` lists them.

use serde_json::{json, Map, Value};

use crate::analysis::answer::{
    Quantity, DISTANCE, FRICTION, LOAD, MAX_YAW_RATE_DPS, POSITIVE_DISTANCE, POSITIVE_INERTIA, POSITIVE_MASS,
    SLIP_ANGLE_DEG, SPEED,
};
use crate::case::{
    ANGLE_DEG, BRAKE_FACTOR, MAX_STEERING_POINTS, MAX_TIME_S, MAX_VEHICLES, RESTITUTION, ROAD_FRICTION, SPEED_MPS,
    STEERING_TIME_S, TIME_STEP_S, TOLERANCE_M, TRAJECTORY_INTERVAL_S, YAW_RATE_DPS,
};
use crate::document::case::CASE_FORMAT;
use crate::evidence::{MAX_COORDINATE_M, MAX_EDR_MPS, MAX_HEADING_DEG, MAX_SIGMA, MAX_SIGMA_HEADING_DEG, MAX_WEIGHT};
use crate::fit::{MIN_MAX_EVALUATIONS, TIME_LIMIT_S};
use crate::study::STUDY_FORMAT;
use crate::uncertainty::{self, CREDIBLE_PERCENT, MAX_ENSEMBLES, MAX_WALKERS};
use crate::units::{KGM2_PER_LBFFTS2, KG_PER_LB, MPS_PER_MPH, M_PER_FT, N_PER_LBF};
use crate::validate::Bounds;
use crate::vehicle::{
    CG_HEIGHT_M, FRONT_ROLL_SHARE, HEIGHT_M, LENGTH_M, MASS_KG, MAX_ROAD_WHEEL_DEG, STEERING_RATIO, WIDTH_M,
    YAW_INERTIA_KGM2,
};

use super::handlers::MAX_PAGE;
use super::Limits;

/// What one rule adds to a schema.
#[derive(Clone)]
enum Rule {
    /// A number in the range (`minimum`/`exclusiveMinimum`, `maximum`).
    Number(Bounds),
    /// An integer in `[min, max]`.
    Integer { min: u64, max: u64 },
    /// An integer that is a multiple of this.
    MultipleOf(u64),
    /// A string with exactly this value (`const`).
    Const(&'static str),
    /// A list of `min..=max` items.
    Items { min: usize, max: usize },
    /// A string matching this regular expression.
    Pattern(&'static str),
    /// A pair `[a, b]` with `a` in the first range and `b` in the second (`prefixItems`).
    Pair(Bounds, Bounds),
    /// These keys must be given.
    Required(&'static [&'static str]),
    /// At most one of these two keys carries a number.
    AtMostOneOf(&'static str, &'static str),
    /// Exactly one of these keys carries a value of its type (`(key, JSON type)`; a `null`
    /// counts as absent).
    ExactlyOne(&'static [(&'static str, &'static str)]),
    /// At least one of these keys carries a number.
    AnyNumberOf(&'static [&'static str]),
    /// Exactly one of these keys carries a number (`oneOf` of one `required` each; a `null`
    /// value counts as absent).
    OneNumberOf(&'static [&'static str]),
}

/// Where a rule applies: a component schema and a path below it (`properties/…`, `items`).
struct Target {
    schema: &'static str,
    path: &'static [&'static str],
}

const fn at(schema: &'static str, path: &'static [&'static str]) -> Target {
    Target { schema, path }
}

/// A string with at least one character that is not white space (ids).
const NON_BLANK: Rule = Rule::Pattern(r"\S");
/// Positions and points are `[x, y]`.
const XY: Rule = Rule::Items { min: 2, max: 2 };
/// Coordinates of evidence, m.
const COORDINATE_M: Bounds = Bounds::symmetric(MAX_COORDINATE_M);

/// Every rule of the contract, with the server's own caps from `limits`.
fn rules(limits: &Limits) -> Vec<(Target, Rule)> {
    use Rule::*;
    let max_time_s = Bounds::above(MAX_TIME_S.min, MAX_TIME_S.max.min(limits.max_simulation_time_s));
    let fit_time_s = Bounds::above(TIME_LIMIT_S.min, TIME_LIMIT_S.max.min(limits.max_fit_time_s));
    let posterior_time_s = Bounds::above(TIME_LIMIT_S.min, TIME_LIMIT_S.max.min(limits.max_uncertainty_time_s));
    let posterior_budget = uncertainty::MAX_MAX_EVALUATIONS.min(limits.max_uncertainty_evaluations);
    let mut rules = vec![
        // The case.
        (at("CaseSpec", &["format"]), Const(CASE_FORMAT)),
        (at("CaseSpec", &["vehicles"]), Items { min: 1, max: MAX_VEHICLES }),
        (at("CaseSpec", &["motion"]), Items { min: 1, max: MAX_VEHICLES }),
        (at("RoadSpec", &["friction"]), Number(ROAD_FRICTION)),
        (at("VehicleSpec", &["id"]), NON_BLANK),
        (at("VehicleSpec", &["mass_kg"]), Number(MASS_KG)),
        (at("VehicleSpec", &["yaw_inertia_kgm2"]), Number(YAW_INERTIA_KGM2)),
        (at("VehicleSpec", &["length_m"]), Number(LENGTH_M)),
        (at("VehicleSpec", &["width_m"]), Number(WIDTH_M)),
        (at("VehicleSpec", &["height_m"]), Number(HEIGHT_M)),
        (at("VehicleSpec", &["wheelbase_m"]), Number(LENGTH_M)),
        (at("VehicleSpec", &["cg_to_front_axle_m"]), Number(LENGTH_M)),
        (at("VehicleSpec", &["front_overhang_m"]), Number(Bounds::closed(0.0, LENGTH_M.max))),
        (at("VehicleSpec", &["front_track_m"]), Number(WIDTH_M)),
        (at("VehicleSpec", &["rear_track_m"]), Number(WIDTH_M)),
        (at("VehicleSpec", &["cg_height_m"]), Number(CG_HEIGHT_M)),
        (at("VehicleSpec", &["steering_ratio"]), Number(STEERING_RATIO)),
        (at("VehicleSpec", &["max_road_wheel_deg"]), Number(MAX_ROAD_WHEEL_DEG)),
        (at("VehicleSpec", &["front_roll_share"]), Number(FRONT_ROLL_SHARE)),
        (at("VehicleSpec", &[]), AnyNumberOf(&["cg_height_m", "height_m"])),
        (at("MotionSpec", &["vehicle"]), NON_BLANK),
        (at("AtImpactSpec", &["position_m"]), XY),
        (at("AtImpactSpec", &["heading_deg"]), Number(ANGLE_DEG)),
        (at("AtImpactSpec", &["course_deg"]), Number(ANGLE_DEG)),
        (at("AtImpactSpec", &["speed_mps"]), Number(SPEED_MPS)),
        (at("AtImpactSpec", &["yaw_rate_dps"]), Number(YAW_RATE_DPS)),
        (at("BrakeFactorsSpec", &["front_left"]), Number(BRAKE_FACTOR)),
        (at("BrakeFactorsSpec", &["front_right"]), Number(BRAKE_FACTOR)),
        (at("BrakeFactorsSpec", &["rear_left"]), Number(BRAKE_FACTOR)),
        (at("BrakeFactorsSpec", &["rear_right"]), Number(BRAKE_FACTOR)),
        (at("AfterImpactSpec", &["steering_wheel_deg"]), Items { min: 0, max: MAX_STEERING_POINTS }),
        (at("AfterImpactSpec", &["steering_wheel_deg", "items"]), XY),
        (at("AfterImpactSpec", &["steering_wheel_deg", "items"]), Pair(STEERING_TIME_S, ANGLE_DEG)),
        (at("CollisionSpec", &["point_m"]), XY),
        (at("CollisionSpec", &["normal"]), XY),
        (at("CollisionSpec", &["normal_deg"]), Number(ANGLE_DEG)),
        (at("CollisionSpec", &["tangent_deg"]), Number(ANGLE_DEG)),
        (at("CollisionSpec", &["restitution"]), Number(RESTITUTION)),
        (
            at("CollisionSpec", &[]),
            ExactlyOne(&[("normal_deg", "number"), ("normal", "array"), ("tangent_deg", "number")]),
        ),
        (at("SimulationSpec", &["max_time_s"]), Number(max_time_s)),
        (at("SimulationSpec", &["time_step_s"]), Number(TIME_STEP_S)),
        (at("SimulationSpec", &["min_brake_factor"]), Number(BRAKE_FACTOR)),
        (at("SimulationSpec", &["trajectory_interval_s"]), Number(TRAJECTORY_INTERVAL_S)),
        (at("SimulationSpec", &["tolerance_m"]), Number(TOLERANCE_M)),
        // Evidence.
        (at("RestEvidence", &["vehicle"]), NON_BLANK),
        (at("RestEvidence", &["position_m"]), XY),
        (at("RestEvidence", &["position_m", "items"]), Number(COORDINATE_M)),
        (at("RestEvidence", &["heading_deg"]), Number(Bounds::symmetric(MAX_HEADING_DEG))),
        (at("RestEvidence", &["weight"]), Number(Bounds::closed(0.0, MAX_WEIGHT))),
        (at("IntermediateEvidence", &["vehicle"]), NON_BLANK),
        (at("IntermediateEvidence", &["position_m"]), XY),
        (at("IntermediateEvidence", &["position_m", "items"]), Number(COORDINATE_M)),
        (at("IntermediateEvidence", &["heading_deg"]), Number(Bounds::symmetric(MAX_HEADING_DEG))),
        (at("IntermediateEvidence", &["weight"]), Number(Bounds::closed(0.0, MAX_WEIGHT))),
        (at("TireMarkEvidence", &["points_m"]), Items { min: 2, max: usize::MAX }),
        (at("TireMarkEvidence", &["points_m", "items"]), XY),
        (at("TireMarkEvidence", &["points_m", "items", "items"]), Number(COORDINATE_M)),
        (at("TireMarkEvidence", &["weight"]), Number(Bounds::closed(0.0, MAX_WEIGHT))),
        (at("EdrEvidence", &["vehicle"]), NON_BLANK),
        (at("EdrEvidence", &["value"]), Number(Bounds::symmetric(MAX_EDR_MPS))),
        (at("EdrEvidence", &["tolerance"]), Number(Bounds::closed(0.0, MAX_EDR_MPS))),
        (at("EdrEvidence", &["weight"]), Number(Bounds::closed(0.0, MAX_WEIGHT))),
        (at("RestEvidence", &["sigma_position_m"]), Number(Bounds::above(0.0, MAX_SIGMA))),
        (at("RestEvidence", &["sigma_heading_deg"]), Number(Bounds::above(0.0, MAX_SIGMA_HEADING_DEG))),
        (at("IntermediateEvidence", &["sigma_position_m"]), Number(Bounds::above(0.0, MAX_SIGMA))),
        (at("IntermediateEvidence", &["sigma_heading_deg"]), Number(Bounds::above(0.0, MAX_SIGMA_HEADING_DEG))),
        (at("TireMarkEvidence", &["sigma_m"]), Number(Bounds::above(0.0, MAX_SIGMA))),
        (at("EdrEvidence", &["sigma_mps"]), Number(Bounds::above(0.0, MAX_SIGMA))),
        // The posterior.
        (at("UncertaintySpec", &["credible_percent"]), Number(CREDIBLE_PERCENT)),
        (at("UncertaintySpec", &["time_limit_s"]), Number(posterior_time_s)),
        (
            at("UncertaintySpec", &["max_evaluations"]),
            Integer { min: uncertainty::MIN_MAX_EVALUATIONS, max: posterior_budget },
        ),
        // At least 2·d + 2 for d ≥ 1 fitted parameters, and even.
        (at("UncertaintySpec", &["walkers"]), Integer { min: 4, max: MAX_WALKERS as u64 }),
        (at("UncertaintySpec", &["walkers"]), MultipleOf(2)),
        (at("UncertaintySpec", &["ensembles"]), Integer { min: 1, max: MAX_ENSEMBLES as u64 }),
        (at("UncertaintySpec", &["inputs"]), Items { min: 0, max: crate::fit::MAX_VARY }),
        // The fit.
        (at("FitSpec", &["vary"]), Items { min: 1, max: crate::fit::MAX_VARY }),
        (at("FitSpec", &["time_limit_s"]), Number(fit_time_s)),
        (at("FitSpec", &["max_evaluations"]), Integer { min: MIN_MAX_EVALUATIONS, max: limits.max_fit_evaluations }),
        (at("FitSpec", &["near_optimal_within_percent"]), Number(Bounds::above(0.0, 100.0))),
        (at("VarySpec", &["min"]), Number(ANGLE_DEG)),
        (at("VarySpec", &["max"]), Number(ANGLE_DEG)),
        // Studies.
        (at("StudySpec", &["format"]), Const(STUDY_FORMAT)),
        (at("MonteCarloSpec", &["runs"]), Integer { min: 1, max: limits.max_study_runs }),
        (at("EvidenceUncertaintySpec", &["refits"]), Integer { min: 1, max: limits.max_study_refits }),
        // The paper's equations: their ranges are in `analysis_ranges`.
        (at("DragFactorRequest", &[]), OneNumberOf(&["mass_kg", "weight_lb"])),
        (at("DragFactorRequest", &[]), OneNumberOf(&["yaw_inertia_kgm2", "yaw_inertia_lbfts2"])),
        (at("DragFactorRequest", &[]), OneNumberOf(&["cg_distance_m", "cg_distance_ft"])),
        (at("DragFactorRequest", &[]), OneNumberOf(&["friction", "road_friction"])),
        (at("DragFactorRequest", &[]), OneNumberOf(&["start_yaw_rate_dps"])),
        (at("DragFactorRequest", &["tires"]), Items { min: 1, max: crate::analysis::answer::MAX_TIRES }),
        (at("DragFactorRequest", &[]), Required(&["tires"])),
        (at("DragFactorRequest", &[]), AtMostOneOf("start_speed_mps", "start_speed_mph")),
        (at("DragFactorRequest", &[]), AtMostOneOf("end_speed_mps", "end_speed_mph")),
        (at("SegmentSpeedsRequest", &[]), Required(&["segments"])),
        (at("SegmentSpeedsRequest", &[]), AtMostOneOf("mass_kg", "weight_lb")),
        (at("SegmentSpeedsRequest", &[]), AtMostOneOf("yaw_inertia_kgm2", "yaw_inertia_lbfts2")),
        (at("TireInput", &[]), AtMostOneOf("distance_m", "distance_ft")),
        (at("SegmentSpeedsRequest", &["segments"]), Items { min: 1, max: crate::analysis::answer::MAX_SEGMENTS }),
        (at("SegmentSpeedsRequest", &[]), AtMostOneOf("end_speed_mps", "end_speed_mph")),
        (at("SegmentInput", &["tires"]), Items { min: 0, max: crate::analysis::answer::MAX_TIRES }),
        (at("SegmentInput", &[]), OneNumberOf(&["distance_m", "distance_ft"])),
        (at("SegmentInput", &[]), OneNumberOf(&["friction", "road_friction"])),
        (at("TireInput", &[]), OneNumberOf(&["load_n", "load_lb"])),
    ];
    rules.extend(analysis_ranges());
    rules
}

/// A path below a schema, as [`Target`] takes it.
type Path = &'static [&'static str];

/// The ranges of the paper's equations' inputs. Each quantity may be given in SI or in a US
/// unit, and is checked in the unit it is given in.
fn analysis_ranges() -> Vec<(Target, Rule)> {
    let mass = |schema| unit_pair(schema, &["mass_kg"], &["weight_lb"], POSITIVE_MASS, KG_PER_LB);
    let inertia =
        |schema| unit_pair(schema, &["yaw_inertia_kgm2"], &["yaw_inertia_lbfts2"], POSITIVE_INERTIA, KGM2_PER_LBFFTS2);
    let end_speed = |schema| unit_pair(schema, &["end_speed_mps"], &["end_speed_mph"], SPEED, MPS_PER_MPH);
    let distance = |schema| unit_pair(schema, &["distance_m"], &["distance_ft"], DISTANCE, M_PER_FT);
    let friction = |schema| {
        [(at(schema, &["friction"]), Rule::Number(FRICTION)), (at(schema, &["road_friction"]), Rule::Number(FRICTION))]
    };
    let yaw_rate = Rule::Number(Bounds::symmetric(MAX_YAW_RATE_DPS));
    let yaw_rates = |schema| {
        [(at(schema, &["start_yaw_rate_dps"]), yaw_rate.clone()), (at(schema, &["end_yaw_rate_dps"]), yaw_rate.clone())]
    };
    let mut rules = Vec::new();
    let drag = "DragFactorRequest";
    rules.extend(mass(drag));
    rules.extend(inertia(drag));
    rules.extend(unit_pair(drag, &["cg_distance_m"], &["cg_distance_ft"], POSITIVE_DISTANCE, M_PER_FT));
    rules.extend(friction(drag));
    rules.extend(eq1_inputs(drag));
    rules.extend(unit_pair(drag, &["start_speed_mps"], &["start_speed_mph"], SPEED, MPS_PER_MPH));
    rules.extend(end_speed(drag));
    rules.extend(yaw_rates(drag));
    let segments = "SegmentSpeedsRequest";
    rules.extend(mass(segments));
    rules.extend(inertia(segments));
    rules.extend(end_speed(segments));
    let segment = "SegmentInput";
    rules.extend(distance(segment));
    rules.extend(friction(segment));
    rules.extend(eq1_inputs(segment));
    rules.extend(yaw_rates(segment));
    let tire = "TireInput";
    rules.extend(distance(tire));
    rules.extend(unit_pair(tire, &["load_n"], &["load_lb"], LOAD, N_PER_LBF));
    rules.extend(eq1_inputs(tire));
    rules
}

/// The range of a quantity under its SI key and under its US key (`factor` SI per US unit).
fn unit_pair(schema: &'static str, si: Path, us: Path, valid: Quantity, factor: f64) -> [(Target, Rule); 2] {
    [(at(schema, si), Rule::Number(valid.bounds)), (at(schema, us), Rule::Number(valid.in_unit(factor)))]
}

/// Eq. (1)'s inputs: the slip angle and the braking level (at most the road's friction).
fn eq1_inputs(schema: &'static str) -> [(Target, Rule); 2] {
    [
        (at(schema, &["slip_angle_deg"]), Rule::Number(SLIP_ANGLE_DEG)),
        (at(schema, &["braking_level"]), Rule::Number(Bounds::closed(0.0, FRICTION.max))),
    ]
}

/// The list operations, whose page size and cursor the contract bounds.
const LIST_PATHS: [&str; 3] = ["/v1/fits", "/v1/studies", "/v1/uncertainties"];

/// Write the contract into `openapi` (the document as JSON) for a server with `limits`.
/// Returns the targets that are not in the document (empty when every rule applied).
pub fn tighten(openapi: &mut Value, limits: &Limits) -> Vec<String> {
    let mut missing = Vec::new();
    for (target, rule) in rules(limits) {
        let node = openapi
            .pointer_mut(&format!("/components/schemas/{}", target.schema))
            .and_then(|schema| descend(schema, target.path));
        match node {
            Some(Value::Object(node)) => apply(node, &rule),
            _ => missing.push(format!("{}/{}", target.schema, target.path.join("/"))),
        }
    }
    for path in LIST_PATHS {
        // A cursor is a positive sequence number (a decimal i64).
        let cursor = ("cursor", Rule::Pattern("^[1-9][0-9]{0,17}$"));
        for (name, rule) in [("limit", Rule::Integer { min: 1, max: MAX_PAGE as u64 }), cursor] {
            let schema = openapi
                .pointer_mut(&format!("/paths/{}/get/parameters", path.replace('/', "~1")))
                .and_then(Value::as_array_mut)
                .and_then(|params| params.iter_mut().find(|p| p["name"] == name))
                .and_then(|p| p.get_mut("schema"))
                .and_then(Value::as_object_mut);
            match schema {
                Some(schema) => apply(schema, &rule),
                None => missing.push(format!("{path} ?{name}")),
            }
        }
    }
    for (create, ops) in LINKS {
        for status in ["200", "202"] {
            let Some(response) = path_node(openapi, create, &format!("/post/responses/{status}")) else {
                missing.push(format!("{create} {status}"));
                continue;
            };
            let links: Map<String, Value> = ops
                .iter()
                .map(|op| {
                    ((*op).to_string(), json!({ "operationId": op, "parameters": { "id": "$response.body#/id" } }))
                })
                .collect();
            response.insert("links".into(), Value::Object(links));
        }
    }
    add_examples(openapi, &mut missing);
    unsigned_bounds(openapi);
    for path in EVENT_STREAMS {
        match path_node(openapi, path, "/get/responses/200/content/text~1event-stream") {
            Some(content) => {
                content.insert("schema".into(), sse_event_schema());
            }
            None => missing.push(format!("{path} event stream")),
        }
    }
    missing
}

/// utoipa writes a Rust `u64` as `format: int64, minimum: 0`, whose format caps it at 2⁶³ − 1,
/// below what the server takes (a seed may be any 64-bit unsigned integer). Such a schema without
/// a maximum of its own says `uint64` and carries `u64::MAX` as its maximum.
fn unsigned_bounds(node: &mut Value) {
    match node {
        Value::Object(map) => {
            let unsigned = map.get("format").and_then(Value::as_str) == Some("int64")
                && map.get("minimum").and_then(Value::as_f64) == Some(0.0)
                && !map.contains_key("maximum");
            if unsigned {
                map.insert("format".into(), json!("uint64"));
                map.insert("maximum".into(), json!(u64::MAX));
            }
            map.values_mut().for_each(unsigned_bounds);
        }
        Value::Array(items) => items.iter_mut().for_each(unsigned_bounds),
        _ => {}
    }
}

/// The job event streams.
const EVENT_STREAMS: [&str; 3] = ["/v1/fits/{id}/events", "/v1/studies/{id}/events", "/v1/uncertainties/{id}/events"];

/// One server-sent event of a job stream: its name, its optional `id` (progress and done events
/// carry the sequence number), and its data, a `JobEvent` as JSON.
fn sse_event_schema() -> Value {
    json!({
        "type": "object",
        "required": ["event", "data"],
        "properties": {
            "event": { "type": "string", "enum": ["snapshot", "progress", "done"] },
            "id": { "type": "string", "pattern": "^[0-9]+$" },
            "data": {
                "type": "string",
                "contentMediaType": "application/json",
                "contentSchema": { "$ref": "#/components/schemas/JobEvent" }
            }
        }
    })
}

/// A shipped example body for each operation that takes one: the reference shows it, and a
/// client (or a tester) has one valid request to start from. `(path, document, pointer of the
/// body in the document)`.
const EXAMPLES: [(&str, &str, &str); 6] = [
    ("/v1/simulate", include_str!("../../fixtures/flagship.json"), ""),
    ("/v1/fits", include_str!("../../fixtures/flagship_scene.json"), ""),
    ("/v1/uncertainties", include_str!("../../fixtures/uncertainty_paper_steering_free.json"), ""),
    ("/v1/studies", include_str!("../../fixtures/studies/figure3.json"), ""),
    ("/v1/analysis/drag-factor", include_str!("../../fixtures/analysis/spin_check_drag_factor.json"), "/drag_factor"),
    (
        "/v1/analysis/segment-speeds",
        include_str!("../../fixtures/analysis/spin_check_segment_speeds.json"),
        "/segment_speeds",
    ),
];

/// Add the [`EXAMPLES`] to their request bodies.
fn add_examples(openapi: &mut Value, missing: &mut Vec<String>) {
    for (path, document, pointer) in EXAMPLES {
        let example = serde_json::from_str::<Value>(document).ok().and_then(|d| d.pointer(pointer).cloned());
        match (path_node(openapi, path, "/post/requestBody/content/application~1json"), example) {
            (Some(media), Some(example)) => {
                media.insert("example".into(), example);
            }
            _ => missing.push(format!("{path} example")),
        }
    }
}

/// OpenAPI links from each job-creating operation to the operations on the job it created,
/// by the `id` of the answer's body: a client (or a stateful tester) follows them from a new
/// fit to its resource, events, case and cancel.
const LINKS: [(&str, &[&str]); 3] = [
    ("/v1/fits", &["get_fit", "cancel_fit", "fit_events", "fit_case"]),
    ("/v1/studies", &["get_study", "cancel_study", "study_events", "study_document", "study_csv", "study_plot"]),
    (
        "/v1/uncertainties",
        &[
            "get_uncertainty",
            "cancel_uncertainty",
            "uncertainty_events",
            "uncertainty_case",
            "uncertainty_csv",
            "uncertainty_plot",
        ],
    ),
];

/// The node at `rest` (a JSON pointer) below the path item of `path` (`/v1/fits`).
fn path_node<'a>(openapi: &'a mut Value, path: &str, rest: &str) -> Option<&'a mut Map<String, Value>> {
    openapi.pointer_mut(&format!("/paths/{}{rest}", path.replace('/', "~1")))?.as_object_mut()
}

/// The node `path` below a schema: each segment is a property name, or `items`.
fn descend<'a>(schema: &'a mut Value, path: &[&str]) -> Option<&'a mut Value> {
    let mut node = schema;
    for (i, segment) in path.iter().enumerate() {
        node = if *segment == "items" && i > 0 {
            node.get_mut("items")?
        } else {
            node.get_mut("properties")?.get_mut(*segment)?
        };
    }
    Some(node)
}

fn apply(node: &mut Map<String, Value>, rule: &Rule) {
    match rule {
        Rule::Number(b) => {
            let key = if b.min_exclusive { "exclusiveMinimum" } else { "minimum" };
            node.insert(key.into(), json!(b.min));
            node.insert("maximum".into(), json!(b.max));
        }
        Rule::Integer { min, max } => {
            node.insert("minimum".into(), json!(min));
            node.insert("maximum".into(), json!(max));
        }
        Rule::MultipleOf(n) => {
            node.insert("multipleOf".into(), json!(n));
        }
        Rule::Const(value) => {
            node.insert("const".into(), json!(value));
        }
        Rule::Items { min, max } => {
            node.insert("minItems".into(), json!(min));
            if *max != usize::MAX {
                node.insert("maxItems".into(), json!(max));
            }
        }
        Rule::Pair(first, second) => {
            let mut a = Map::from_iter([("type".to_string(), json!("number"))]);
            let mut b = a.clone();
            apply(&mut a, &Rule::Number(*first));
            apply(&mut b, &Rule::Number(*second));
            node.insert("prefixItems".into(), json!([a, b]));
        }
        Rule::Pattern(pattern) => {
            node.insert("pattern".into(), json!(pattern));
        }
        Rule::Required(keys) => {
            let required = node.entry("required").or_insert_with(|| json!([]));
            if let Value::Array(required) = required {
                required.extend(keys.iter().map(|k| json!(k)));
            }
        }
        Rule::AtMostOneOf(a, b) => {
            let both = json!({ "not": { "required": [a, b], "properties": { (*a): { "type": "number" }, (*b): { "type": "number" } } } });
            push_all_of(node, both);
        }
        Rule::OneNumberOf(keys) => {
            push_all_of(node, json!({ "oneOf": given(keys.iter().map(|k| (*k, "number"))) }));
        }
        Rule::ExactlyOne(keys) => {
            push_all_of(node, json!({ "oneOf": given(keys.iter().copied()) }));
        }
        Rule::AnyNumberOf(keys) => {
            push_all_of(node, json!({ "anyOf": given(keys.iter().map(|k| (*k, "number"))) }));
        }
    }
}

/// The documented methods of every documented path, for the `Allow` header of a 405.
#[derive(Clone, Debug, Default)]
pub struct MethodTable {
    /// Path templates (`/v1/fits/{id}`, `/v1/studies/{id}.csv`) split at `/`, with their methods
    /// in upper case.
    paths: Vec<(Vec<String>, Vec<String>)>,
}

impl MethodTable {
    /// The table of an OpenAPI document.
    pub fn of(openapi: &Value) -> Self {
        let mut paths = Vec::new();
        for (template, ops) in openapi["paths"].as_object().into_iter().flatten() {
            let methods: Vec<String> = ops.as_object().into_iter().flatten().map(|(m, _)| m.to_uppercase()).collect();
            paths.push((template.split('/').map(str::to_string).collect(), methods));
        }
        Self { paths }
    }

    /// The `Allow` value of `path` when it is a documented path that does not take `method`
    /// (`HEAD` is taken wherever `GET` is); `None` when the method is allowed or the path is not
    /// documented.
    pub fn refusal(&self, method: &str, path: &str) -> Option<String> {
        let segments: Vec<&str> = path.split('/').collect();
        let (_, methods) = self
            .paths
            .iter()
            .filter(|(template, _)| {
                template.len() == segments.len() && template.iter().zip(&segments).all(|(t, s)| segment_matches(t, s))
            })
            .max_by_key(|(template, _)| literal_len(template))?;
        let mut allow: Vec<&str> = methods.iter().map(String::as_str).collect();
        if allow.contains(&"GET") {
            allow.push("HEAD");
        }
        (!allow.contains(&method)).then(|| allow.join(", "))
    }
}

/// Characters of a template outside its `{…}` parameters: the more, the more specific.
fn literal_len(template: &[String]) -> usize {
    template
        .iter()
        .map(|t| match (t.find('{'), t.find('}')) {
            (Some(open), Some(close)) if close > open => t.len() - (close + 1 - open),
            _ => t.len(),
        })
        .sum()
}

/// Whether one path segment fits one template segment (`{id}` takes any non-empty segment,
/// `{id}.csv` one that ends in `.csv`).
fn segment_matches(template: &str, segment: &str) -> bool {
    match template.split_once('{') {
        None => template == segment,
        Some((prefix, rest)) => {
            let suffix = rest.split_once('}').map_or("", |(_, s)| s);
            segment.len() > prefix.len() + suffix.len() && segment.starts_with(prefix) && segment.ends_with(suffix)
        }
    }
}

/// One schema per key, each requiring that key with a value of its type.
fn given<'a>(keys: impl Iterator<Item = (&'a str, &'a str)>) -> Vec<Value> {
    keys.map(|(k, kind)| json!({ "required": [k], "properties": { (k): { "type": kind } } })).collect()
}

/// Add `schema` to the node's `allOf`: several alternatives on one object each hold.
fn push_all_of(node: &mut Map<String, Value>, schema: Value) {
    if let Value::Array(all) = node.entry("allOf").or_insert_with(|| json!([])) {
        all.push(schema);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_rule_finds_its_target() {
        // The routes' own document, before the contract is written in.
        let mut doc = serde_json::to_value(super::super::routes(None).1).expect("serialises");
        let missing = tighten(&mut doc, &Limits::default());
        assert!(missing.is_empty(), "rules without a target: {missing:?}");
    }

    #[test]
    fn allow_lists_the_documented_methods_of_the_most_specific_path() {
        let table = MethodTable::of(&super::super::openapi());
        assert_eq!(table.refusal("DELETE", "/v1/studies/abc.csv").as_deref(), Some("GET, HEAD"));
        assert_eq!(table.refusal("DELETE", "/v1/studies/abc"), None);
        assert_eq!(table.refusal("PUT", "/v1/fits").as_deref(), Some("GET, POST, HEAD"));
        assert_eq!(table.refusal("HEAD", "/v1/fits/x"), None);
        assert_eq!(table.refusal("PUT", "/web/app.js"), None);
    }

    /// A seed is a `u64`: the schema admits the parser's whole range, and no more.
    #[test]
    fn a_seed_schema_spans_the_unsigned_64_bit_range_the_parser_takes() {
        let doc = serde_json::to_value(super::super::openapi()).expect("serialises");
        let seed = &doc["components"]["schemas"]["FitSpec"]["properties"]["seed"];
        assert_eq!((seed["format"].as_str(), &seed["maximum"]), (Some("uint64"), &json!(u64::MAX)), "{seed}");
        let fit = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/fixtures/fit_paper_no_steering.json"))
            .expect("fixture");
        let mut case: Value = serde_json::from_str(&fit).expect("fixture is JSON");
        case["fit"]["seed"] = json!(u64::MAX);
        let parsed = crate::validate::parse_json::<crate::document::CaseSpec>(&case.to_string()).expect("u64::MAX");
        assert_eq!(parsed.fit.and_then(|f| f.seed), Some(u64::MAX));
        let over = case.to_string().replace(&u64::MAX.to_string(), "18446744073709551616");
        let problems = crate::validate::parse_json::<crate::document::CaseSpec>(&over).expect_err("2^64 refused");
        assert_eq!(problems.0[0].pointer, "/fit/seed", "{problems}");
    }

    #[test]
    fn ranges_come_from_the_validation_constants() {
        let doc = serde_json::to_value(super::super::openapi()).expect("serialises");
        let friction = &doc["components"]["schemas"]["RoadSpec"]["properties"]["friction"];
        assert_eq!(friction["exclusiveMinimum"], json!(ROAD_FRICTION.min));
        assert_eq!(friction["maximum"], json!(ROAD_FRICTION.max));
        let format = &doc["components"]["schemas"]["CaseSpec"]["properties"]["format"];
        assert_eq!(format["const"], json!(CASE_FORMAT));
        // The posterior's budget has its own floor, above the fit's, and the server's cap on top.
        let budget = &doc["components"]["schemas"]["UncertaintySpec"]["properties"]["max_evaluations"];
        assert_eq!(budget["minimum"], json!(uncertainty::MIN_MAX_EVALUATIONS));
        assert_eq!(budget["maximum"], json!(Limits::default().max_uncertainty_evaluations));
        let time = &doc["components"]["schemas"]["UncertaintySpec"]["properties"]["time_limit_s"];
        assert_eq!(time["maximum"], json!(Limits::default().max_uncertainty_time_s));
        assert_eq!(
            doc["components"]["schemas"]["FitSpec"]["properties"]["max_evaluations"]["minimum"],
            json!(MIN_MAX_EVALUATIONS)
        );
    }
}
