//! Answering the analysis requests of [`super::dto`]: validation of the SI and US keys and of the
//! friction inputs, then the paper's equations ([`super::equations`]). Every problem names the
//! JSON pointer of its field.

use super::dto::{
    AnalysisRequest, AnalysisResponse, DragFactorRequest, DragFactorResponse, DragFactorTermsOut, FrictionMethod,
    FrictionOut, KineticEnergyChangeOut, SegmentOut, SegmentSpeedsRequest, SegmentSpeedsResponse, SpeedSource,
    TireInput, TireWorkOut, ANALYSIS_FORMAT, ANALYSIS_RESULT_FORMAT,
};
use crate::analysis::equations::{
    chain_start_speeds, crash_tire_friction, drag_factor_from_speeds, drag_factor_terms, energy_balance,
    energy_balance_start_speed, load_weighted_friction, segment_start_speed, SegmentMotion, TireTravel,
};
use crate::units::{
    mps_to_kmh, mps_to_mph, G, J_PER_FTLBF, KGM2_PER_LBFFTS2, KG_PER_LB, MPS_PER_MPH, M_PER_FT, N_PER_LBF,
};
use crate::validate::{prefixed, Bounds as VBounds, Problems};
use crate::vehicle::Wheel;

/// Most tyres accepted per request (duals on heavy vehicles included).
pub const MAX_TIRES: usize = 16;
/// Most segments accepted per request.
pub const MAX_SEGMENTS: usize = 1000;
/// Largest accepted distance, m.
pub const MAX_DISTANCE_M: f64 = 10_000.0;
/// Largest accepted |yaw rate|, deg/s.
pub const MAX_YAW_RATE_DPS: f64 = 3600.0;

/// Friction inputs shared by a drag-factor request and a segment: either `friction` (µ_tire of
/// every tyre) or `road_friction` µ0 with Eq. (1) inputs, per tyre or for the whole vehicle.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct FrictionInputs {
    friction: Option<f64>,
    road_friction: Option<f64>,
    slip_angle_deg: Option<f64>,
    braking_level: Option<f64>,
}

// ---------------------------------------------------------------------------------------------
// Validation helpers
// ---------------------------------------------------------------------------------------------

/// The valid range of a quantity, checked on its SI value, and the SI unit it is reported in.
#[derive(Clone, Copy, Debug)]
pub struct Quantity {
    /// The range, SI.
    pub bounds: VBounds,
    /// The SI unit.
    pub unit: &'static str,
}

impl Quantity {
    /// The range in a unit of which one is `factor` SI units (a US unit). The top is pulled in
    /// by one part in 10¹², so that the largest value in that unit converts to at most the SI top.
    pub fn in_unit(self, factor: f64) -> VBounds {
        let b = self.bounds;
        VBounds { min: b.min / factor, max: b.max / factor * (1.0 - 1e-12), min_exclusive: b.min_exclusive }
    }
}

/// Valid masses, kg.
pub const POSITIVE_MASS: Quantity = Quantity { bounds: VBounds::above(0.0, 1.0e6), unit: "kg" };
/// Valid yaw inertias, kg·m².
pub const POSITIVE_INERTIA: Quantity = Quantity { bounds: VBounds::above(0.0, 1.0e7), unit: "kg·m²" };
/// Valid tyre travel distances, m.
pub const DISTANCE: Quantity = Quantity { bounds: VBounds::closed(0.0, MAX_DISTANCE_M), unit: "m" };
/// Valid segment lengths and CG distances, m.
pub const POSITIVE_DISTANCE: Quantity = Quantity { bounds: VBounds::above(0.0, MAX_DISTANCE_M), unit: "m" };
/// Valid tyre loads, N.
pub const LOAD: Quantity = Quantity { bounds: VBounds::above(0.0, 1.0e7), unit: "N" };
/// Valid speeds, m/s.
pub const SPEED: Quantity = Quantity { bounds: VBounds::closed(0.0, 150.0), unit: "m/s" };
/// Valid friction coefficients (`friction`, `road_friction`).
pub const FRICTION: VBounds = VBounds::above(0.0, 2.0);
/// Valid slip angles of Eq. (1), deg.
pub const SLIP_ANGLE_DEG: VBounds = VBounds::symmetric(180.0);

/// The SI value of a quantity given by exactly one of an SI key and a US key (`factor` converts
/// US to SI). Problems name the key that was given (or the SI key when neither was).
#[allow(clippy::too_many_arguments)]
fn quantity(
    problems: &mut Problems,
    base: &str,
    si: (&str, Option<f64>),
    us: (&str, Option<f64>),
    factor: f64,
    required: bool,
    valid: Quantity,
) -> Option<f64> {
    // A US value is checked in its own unit, so that a tiny positive value cannot round to an
    // SI zero and be refused as "not above 0".
    let (key, value, bounds, unit, to_si) = match (si.1, us.1) {
        (Some(_), Some(_)) => {
            problems.push(format!("{base}/{}", us.0), format!("give exactly one of {} and {}", si.0, us.0));
            return None;
        }
        (Some(v), None) => (si.0, v, valid.bounds, valid.unit, 1.0),
        (None, Some(v)) => (us.0, v, valid.in_unit(factor), us.0.rsplit('_').next().unwrap_or(""), factor),
        (None, None) => {
            if required {
                problems.push(format!("{base}/{}", si.0), format!("required: give {} or {}", si.0, us.0));
            }
            return None;
        }
    };
    let before = problems.0.len();
    problems.within(&format!("{base}/{key}"), value, bounds, unit);
    if problems.0.len() > before {
        None
    } else {
        Some(value * to_si)
    }
}

fn yaw_rate(problems: &mut Problems, pointer: String, value: Option<f64>, required: bool) -> Option<f64> {
    match value {
        None if required => {
            problems.push(pointer, "required (deg/s)");
            None
        }
        None => Some(0.0),
        Some(v) => {
            problems.range(&pointer, v, -MAX_YAW_RATE_DPS, MAX_YAW_RATE_DPS, "deg/s");
            v.is_finite().then(|| v.to_radians())
        }
    }
}

/// A tyre after validation, SI.
struct Tire {
    wheel: Option<Wheel>,
    distance_m: Option<f64>,
    load_n: f64,
}

fn tires(problems: &mut Problems, base: &str, input: &[TireInput], need_distance: bool) -> Option<Vec<Tire>> {
    let before = problems.0.len();
    if input.len() > MAX_TIRES {
        problems.push(format!("{base}/tires"), format!("at most {MAX_TIRES} tyres"));
        return None;
    }
    let mut out = Vec::with_capacity(input.len());
    for (k, t) in input.iter().enumerate() {
        let b = format!("{base}/tires/{k}");
        let distance = quantity(
            problems,
            &b,
            ("distance_m", t.distance_m),
            ("distance_ft", t.distance_ft),
            M_PER_FT,
            need_distance,
            DISTANCE,
        );
        let load = quantity(problems, &b, ("load_n", t.load_n), ("load_lb", t.load_lb), N_PER_LBF, true, LOAD);
        out.push(Tire { wheel: t.wheel, distance_m: distance, load_n: load.unwrap_or(0.0) });
    }
    (problems.0.len() == before).then_some(out)
}

/// Resolve the friction of every tyre (Eq. 1 where asked); `tire_inputs` and `tires` align.
fn friction(
    problems: &mut Problems,
    base: &str,
    f: FrictionInputs,
    tire_inputs: &[TireInput],
    tires: &[Tire],
) -> Option<FrictionOut> {
    let per_tire_given = tire_inputs.iter().any(|t| t.slip_angle_deg.is_some() || t.braking_level.is_some());
    let vehicle_given = f.slip_angle_deg.is_some() || f.braking_level.is_some();
    match (f.friction, f.road_friction) {
        (Some(_), Some(_)) => {
            problems.push(format!("{base}/road_friction"), "give exactly one of friction and road_friction");
            None
        }
        (None, None) => {
            problems.push(
                format!("{base}/friction"),
                "required: give friction (µ), or road_friction with slip_angle_deg and braking_level for Eq. (1)",
            );
            None
        }
        (Some(mu), None) => {
            problems.within(&format!("{base}/friction"), mu, FRICTION, "");
            if vehicle_given {
                let key = if f.slip_angle_deg.is_some() { "slip_angle_deg" } else { "braking_level" };
                problems.push(format!("{base}/{key}"), "Eq. (1) inputs need road_friction instead of friction");
            }
            if let Some(k) = tire_inputs.iter().position(|t| t.slip_angle_deg.is_some() || t.braking_level.is_some()) {
                problems.push(format!("{base}/tires/{k}"), "Eq. (1) inputs need road_friction instead of friction");
            }
            Some(FrictionOut { vehicle: mu, method: FrictionMethod::Given, tires: vec![mu; tires.len()] })
        }
        (None, Some(mu0)) => {
            let before = problems.0.len();
            problems.within(&format!("{base}/road_friction"), mu0, FRICTION, "");
            if problems.0.len() > before {
                return None;
            }
            let check = |problems: &mut Problems, b: &str, slip: Option<f64>, braking: Option<f64>| -> Option<f64> {
                let slip = match slip {
                    Some(s) => {
                        problems.within(&format!("{b}/slip_angle_deg"), s, SLIP_ANGLE_DEG, "deg");
                        s
                    }
                    None => {
                        problems.push(format!("{b}/slip_angle_deg"), "required with road_friction (Eq. 1)");
                        f64::NAN
                    }
                };
                let braking = match braking {
                    Some(v) => {
                        problems.range(&format!("{b}/braking_level"), v, 0.0, mu0, "");
                        v
                    }
                    None => {
                        problems.push(format!("{b}/braking_level"), "required with road_friction (Eq. 1)");
                        f64::NAN
                    }
                };
                (slip.is_finite() && braking.is_finite()).then(|| crash_tire_friction(mu0, slip.to_radians(), braking))
            };
            if per_tire_given && vehicle_given {
                problems.push(
                    format!("{base}/slip_angle_deg"),
                    "give Eq. (1) inputs either per tyre or for the whole vehicle, not both",
                );
                None
            } else if per_tire_given {
                let before = problems.0.len();
                let mus: Vec<f64> = tire_inputs
                    .iter()
                    .enumerate()
                    .map(|(k, t)| check(problems, &format!("{base}/tires/{k}"), t.slip_angle_deg, t.braking_level))
                    .map(|m| m.unwrap_or(f64::NAN))
                    .collect();
                if problems.0.len() > before {
                    return None;
                }
                let weighted: Vec<(f64, f64)> = tires.iter().zip(&mus).map(|(t, &m)| (t.load_n, m)).collect();
                Some(FrictionOut {
                    vehicle: load_weighted_friction(&weighted),
                    method: FrictionMethod::CrashPerTire,
                    tires: mus,
                })
            } else {
                let mu = check(problems, base, f.slip_angle_deg, f.braking_level)?;
                Some(FrictionOut { vehicle: mu, method: FrictionMethod::CrashVehicle, tires: vec![mu; tires.len()] })
            }
        }
    }
}

fn travels(tires: &[Tire], mus: &[f64]) -> Vec<TireTravel> {
    tires
        .iter()
        .zip(mus)
        .map(|(t, &mu)| TireTravel { distance_m: t.distance_m.unwrap_or(0.0), load_n: t.load_n, friction: mu })
        .collect()
}

/// The share of the gap between Σ W_k and m·g above which a warning is raised.
pub const LOAD_SUM_TOLERANCE: f64 = 0.01;

// ---------------------------------------------------------------------------------------------
// Endpoints
// ---------------------------------------------------------------------------------------------

/// Eq. (1), (3), (4) and (5) for one segment. Problems name pointers relative to the request.
pub fn drag_factor(req: &DragFactorRequest) -> Result<DragFactorResponse, Problems> {
    let mut p = Problems::default();
    let mass =
        quantity(&mut p, "", ("mass_kg", req.mass_kg), ("weight_lb", req.weight_lb), KG_PER_LB, true, POSITIVE_MASS);
    let inertia = quantity(
        &mut p,
        "",
        ("yaw_inertia_kgm2", req.yaw_inertia_kgm2),
        ("yaw_inertia_lbfts2", req.yaw_inertia_lbfts2),
        KGM2_PER_LBFFTS2,
        true,
        POSITIVE_INERTIA,
    );
    let cg = quantity(
        &mut p,
        "",
        ("cg_distance_m", req.cg_distance_m),
        ("cg_distance_ft", req.cg_distance_ft),
        M_PER_FT,
        true,
        POSITIVE_DISTANCE,
    );
    let start = quantity(
        &mut p,
        "",
        ("start_speed_mps", req.start_speed_mps),
        ("start_speed_mph", req.start_speed_mph),
        MPS_PER_MPH,
        false,
        SPEED,
    );
    let end = quantity(
        &mut p,
        "",
        ("end_speed_mps", req.end_speed_mps),
        ("end_speed_mph", req.end_speed_mph),
        MPS_PER_MPH,
        false,
        SPEED,
    )
    .unwrap_or(0.0);
    let w_start = yaw_rate(&mut p, "/start_yaw_rate_dps".into(), req.start_yaw_rate_dps, true);
    let w_end = yaw_rate(&mut p, "/end_yaw_rate_dps".into(), req.end_yaw_rate_dps, false);
    if req.tires.is_empty() {
        p.push("/tires", "required: at least one tyre with distance and load");
    }
    let tires = tires(&mut p, "", &req.tires, true);
    let fr = FrictionInputs {
        friction: req.friction,
        road_friction: req.road_friction,
        slip_angle_deg: req.slip_angle_deg,
        braking_level: req.braking_level,
    };
    let friction = tires.as_ref().and_then(|t| friction(&mut p, "", fr, &req.tires, t));
    let (Some(mass), Some(inertia), Some(cg), Some(w_start), Some(w_end), Some(tires), Some(friction)) =
        (mass, inertia, cg, w_start, w_end, tires, friction)
    else {
        return Err(p);
    };
    if !p.is_empty() {
        return Err(p);
    }
    let travel = travels(&tires, &friction.tires);
    let mut motion = SegmentMotion {
        mass_kg: mass,
        yaw_inertia_kgm2: inertia,
        start_speed_mps: start.unwrap_or(0.0),
        start_yaw_rate_rps: w_start,
        end_speed_mps: end,
        end_yaw_rate_rps: w_end,
    };
    let source = match start {
        Some(_) => SpeedSource::Given,
        None => {
            let Some(v) = energy_balance_start_speed(&motion, &travel) else {
                p.push(
                    "/start_yaw_rate_dps",
                    "the tyre work is smaller than the rotational energy lost: no start speed balances Eq. (3)",
                );
                return Err(p);
            };
            motion.start_speed_mps = v;
            SpeedSource::EnergyBalance
        }
    };
    let balance = energy_balance(&motion, &travel);
    let terms = drag_factor_terms(&motion, cg, &travel);
    let load_sum: f64 = tires.iter().map(|t| t.load_n).sum();
    let mut warnings = Vec::new();
    if (load_sum - mass * G).abs() > LOAD_SUM_TOLERANCE * mass * G {
        warnings.push(format!(
            "loads_differ_from_weight: the tyre loads sum to {load_sum:.0} N but m·g is {:.0} N; Eq. (5) uses W = m·g",
            mass * G
        ));
    }
    let ke_start = 0.5 * mass * motion.start_speed_mps.powi(2) + 0.5 * inertia * w_start.powi(2);
    let ftlb = |j: f64| j / J_PER_FTLBF;
    let naive = segment_start_speed(end, friction.vehicle, cg);
    let drag_factor = drag_factor_from_speeds(motion.start_speed_mps, end, cg);
    // Valid but extreme inputs (a subnormal distance or load) can overflow a quotient: refuse
    // them rather than answer a number that is not one.
    let finite = |values: &[f64]| values.iter().all(|v| v.is_finite());
    if !finite(&[
        drag_factor,
        terms.tire_distance_ratio,
        terms.tire_distance_term,
        terms.rotational_term,
        terms.drag_factor,
    ]) {
        let key = if req.cg_distance_ft.is_some() { "/cg_distance_ft" } else { "/cg_distance_m" };
        p.push(key, "too small for these speeds and distances: Eq. (4) and (5) overflow");
        return Err(p);
    }
    if !finite(&[balance.implied_friction, balance.tire_work_j, balance.kinetic_energy_change_j, ke_start, naive]) {
        p.push("/tires", "the tyre loads and distances are too small or too large: Eq. (3) overflows");
        return Err(p);
    }
    Ok(DragFactorResponse {
        tires: tires
            .iter()
            .zip(&travel)
            .map(|(t, tr)| {
                let work = tr.friction * tr.load_n * tr.distance_m;
                TireWorkOut {
                    wheel: t.wheel,
                    distance_m: tr.distance_m,
                    distance_ft: tr.distance_m / M_PER_FT,
                    load_n: tr.load_n,
                    load_lb: tr.load_n / N_PER_LBF,
                    friction: tr.friction,
                    work_j: work,
                    work_ftlb: ftlb(work),
                }
            })
            .collect(),
        friction,
        tire_work_j: balance.tire_work_j,
        tire_work_ftlb: ftlb(balance.tire_work_j),
        kinetic_energy_change: KineticEnergyChangeOut {
            translational_j: balance.translational_change_j,
            rotational_j: balance.rotational_change_j,
            total_j: balance.kinetic_energy_change_j,
            translational_ftlb: ftlb(balance.translational_change_j),
            rotational_ftlb: ftlb(balance.rotational_change_j),
            total_ftlb: ftlb(balance.kinetic_energy_change_j),
            start_rotational_share: if ke_start > 0.0 { 0.5 * inertia * w_start.powi(2) / ke_start } else { 0.0 },
        },
        implied_friction: balance.implied_friction,
        energy_balance_residual_j: match source {
            SpeedSource::Given => balance.kinetic_energy_change_j - balance.tire_work_j,
            SpeedSource::EnergyBalance => 0.0,
        },
        start_speed_mps: motion.start_speed_mps,
        start_speed_mph: mps_to_mph(motion.start_speed_mps),
        start_speed_kmh: mps_to_kmh(motion.start_speed_mps),
        start_speed_source: source,
        end_speed_mps: end,
        end_speed_mph: mps_to_mph(end),
        drag_factor,
        drag_factor_terms: DragFactorTermsOut {
            tire_distance_ratio: terms.tire_distance_ratio,
            tire_distance_term: terms.tire_distance_term,
            rotational_term: terms.rotational_term,
            drag_factor: terms.drag_factor,
        },
        naive_start_speed_mps: naive,
        naive_start_speed_mph: mps_to_mph(naive),
        warnings,
    })
}

/// Eq. (2) chained backwards over segments, and the Eq. (3) chain where every segment has tyre
/// distances and yaw rates. Problems name pointers relative to the request.
pub fn segment_speeds(req: &SegmentSpeedsRequest) -> Result<SegmentSpeedsResponse, Problems> {
    let mut p = Problems::default();
    let end = quantity(
        &mut p,
        "",
        ("end_speed_mps", req.end_speed_mps),
        ("end_speed_mph", req.end_speed_mph),
        MPS_PER_MPH,
        false,
        SPEED,
    )
    .unwrap_or(0.0);
    let mass =
        quantity(&mut p, "", ("mass_kg", req.mass_kg), ("weight_lb", req.weight_lb), KG_PER_LB, false, POSITIVE_MASS);
    let inertia = quantity(
        &mut p,
        "",
        ("yaw_inertia_kgm2", req.yaw_inertia_kgm2),
        ("yaw_inertia_lbfts2", req.yaw_inertia_lbfts2),
        KGM2_PER_LBFFTS2,
        false,
        POSITIVE_INERTIA,
    );
    if req.segments.is_empty() {
        p.push("/segments", "required: at least one segment");
    } else if req.segments.len() > MAX_SEGMENTS {
        p.push("/segments", format!("at most {MAX_SEGMENTS} segments"));
        return Err(p);
    }
    struct Resolved {
        distance_m: f64,
        friction: FrictionOut,
        /// Tyre travel and yaw rates (start, end), when the segment has Eq. (3) inputs.
        eq3: Option<(Vec<TireTravel>, f64, f64)>,
    }
    let mut resolved = Vec::with_capacity(req.segments.len());
    for (k, s) in req.segments.iter().enumerate() {
        let b = format!("/segments/{k}");
        let before = p.0.len();
        let distance = quantity(
            &mut p,
            &b,
            ("distance_m", s.distance_m),
            ("distance_ft", s.distance_ft),
            M_PER_FT,
            true,
            DISTANCE,
        );
        let has_distances = s.tires.iter().any(|t| t.distance_m.is_some() || t.distance_ft.is_some());
        let tires = tires(&mut p, &b, &s.tires, has_distances);
        let fr = FrictionInputs {
            friction: s.friction,
            road_friction: s.road_friction,
            slip_angle_deg: s.slip_angle_deg,
            braking_level: s.braking_level,
        };
        let friction = tires.as_ref().and_then(|t| friction(&mut p, &b, fr, &s.tires, t));
        let yaw = if has_distances {
            let ws = yaw_rate(&mut p, format!("{b}/start_yaw_rate_dps"), s.start_yaw_rate_dps, true);
            let we = yaw_rate(&mut p, format!("{b}/end_yaw_rate_dps"), s.end_yaw_rate_dps, true);
            ws.zip(we)
        } else {
            for (key, v) in [("start_yaw_rate_dps", s.start_yaw_rate_dps), ("end_yaw_rate_dps", s.end_yaw_rate_dps)] {
                if v.is_some() {
                    p.push(format!("{b}/{key}"), "yaw rates are used by Eq. (3) and need tyre distances");
                }
            }
            None
        };
        if p.0.len() > before {
            continue;
        }
        let (Some(distance), Some(tires), Some(friction)) = (distance, tires, friction) else { continue };
        let eq3 = yaw.map(|(ws, we)| (travels(&tires, &friction.tires), ws, we));
        resolved.push(Resolved { distance_m: distance, friction, eq3 });
    }
    if !p.is_empty() {
        return Err(p);
    }
    let pairs: Vec<(f64, f64)> = resolved.iter().map(|r| (r.friction.vehicle, r.distance_m)).collect();
    let starts = chain_start_speeds(end, &pairs);

    // The Eq. (3) chain: every segment needs tyre distances, and mass and inertia must be given.
    let mut note = None;
    let mut eq3_starts: Option<Vec<f64>> = None;
    if !resolved.iter().all(|r| r.eq3.is_some()) {
        note = Some("the Eq. (3) chain needs tyre distances and yaw rates on every segment".to_string());
    } else if let (Some(m), Some(i)) = (mass, inertia) {
        let mut v = end;
        let mut speeds = vec![0.0; resolved.len()];
        let mut ok = true;
        for (k, r) in resolved.iter().enumerate().rev() {
            let (travel, ws, we) = r.eq3.as_ref().expect("checked");
            let motion = SegmentMotion {
                mass_kg: m,
                yaw_inertia_kgm2: i,
                start_speed_mps: 0.0,
                start_yaw_rate_rps: *ws,
                end_speed_mps: v,
                end_yaw_rate_rps: *we,
            };
            match energy_balance_start_speed(&motion, travel) {
                Some(s) => {
                    v = s;
                    speeds[k] = s;
                }
                None => {
                    note = Some(format!(
                        "segment {k}: the tyre work is smaller than the rotational energy lost, so Eq. (3) has no solution"
                    ));
                    ok = false;
                    break;
                }
            }
        }
        if ok {
            eq3_starts = Some(speeds);
        }
    } else {
        p.push(
            if mass.is_none() { "/mass_kg" } else { "/yaw_inertia_kgm2" },
            "required for the Eq. (3) chain that the segments' tyre distances ask for",
        );
        return Err(p);
    }
    let n = resolved.len();
    let segments = resolved
        .into_iter()
        .enumerate()
        .map(|(k, r)| {
            let end_k = if k + 1 < n { starts[k + 1] } else { end };
            let e3 = eq3_starts.as_ref().map(|s| s[k]);
            SegmentOut {
                distance_m: r.distance_m,
                distance_ft: r.distance_m / M_PER_FT,
                friction: r.friction,
                start_speed_mps: starts[k],
                start_speed_mph: mps_to_mph(starts[k]),
                start_speed_kmh: mps_to_kmh(starts[k]),
                end_speed_mps: end_k,
                end_speed_mph: mps_to_mph(end_k),
                energy_balance_start_speed_mps: e3,
                energy_balance_start_speed_mph: e3.map(mps_to_mph),
            }
        })
        .collect();
    let first = starts[0];
    let first_eq3 = eq3_starts.as_ref().map(|s| s[0]);
    Ok(SegmentSpeedsResponse {
        segments,
        start_speed_mps: first,
        start_speed_mph: mps_to_mph(first),
        start_speed_kmh: mps_to_kmh(first),
        energy_balance_start_speed_mps: first_eq3,
        energy_balance_start_speed_mph: first_eq3.map(mps_to_mph),
        energy_balance_note: note,
    })
}

/// Answer a `crashfit.analysis/1` document; problems name pointers within the document.
pub fn analyze(req: &AnalysisRequest) -> Result<AnalysisResponse, Problems> {
    let mut p = Problems::default();
    if req.format != ANALYSIS_FORMAT {
        p.push("/format", format!("must be \"{ANALYSIS_FORMAT}\""));
    }
    match (&req.drag_factor, &req.segment_speeds) {
        (Some(_), Some(_)) => p.push("/segment_speeds", "give exactly one of drag_factor and segment_speeds"),
        (None, None) => p.push("/drag_factor", "required: give drag_factor or segment_speeds"),
        _ => {}
    }
    if !p.is_empty() {
        return Err(p);
    }
    let drag = req.drag_factor.as_ref().map(drag_factor).transpose().map_err(|e| prefixed(e, "/drag_factor"))?;
    let segments =
        req.segment_speeds.as_ref().map(segment_speeds).transpose().map_err(|e| prefixed(e, "/segment_speeds"))?;
    Ok(AnalysisResponse { format: ANALYSIS_RESULT_FORMAT, drag_factor: drag, segment_speeds: segments })
}
