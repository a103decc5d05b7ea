//! Collision tests against physics.md §2.5 (invariants), §3 (validation values) and §10.2.
//!
//! Every outcome goes through [`assert_invariants`], an independent re-implementation of the
//! §2.5 checks from the raw inputs (it does not call the library's checker, whose agreement is
//! asserted on top). Expected numbers are physics.md §3's, never values produced by this code.

use approx::assert_abs_diff_eq;
use crashfit::collision::{
    check_invariants, collide, Body, BrachRatio, CollisionError, CollisionModel, Contact, ModelKind, Outcome, Regime,
    Warning,
};
use crashfit::geom::{body_to_world, cross, perp, unit, Vec2};
use proptest::prelude::*;

use crate::common::SplitMix64;

// ---------------------------------------------------------------------------------------------
// Helpers
// ---------------------------------------------------------------------------------------------

fn body(m: f64, i: f64, x: (f64, f64), v: (f64, f64), w: f64) -> Body {
    Body {
        mass_kg: m,
        yaw_inertia_kgm2: i,
        position_m: Vec2::new(x.0, x.1),
        heading_rad: 0.0,
        velocity_mps: Vec2::new(v.0, v.1),
        yaw_rate_rps: w,
    }
}

fn contact(c: (f64, f64), n: (f64, f64)) -> Contact {
    Contact { point_m: Vec2::new(c.0, c.1), normal: Vec2::new(n.0, n.1) }
}

fn ks(e: f64, mu: f64) -> CollisionModel {
    CollisionModel::KudlichSlibar { restitution: e, impulse_ratio: mu }
}

fn brach(e: f64, ratio: BrachRatio) -> CollisionModel {
    CollisionModel::Brach { restitution: e, ratio }
}

/// Relative check against a spec value: |a − b| ≤ tol·|b|.
#[track_caller]
fn rel(a: f64, b: f64, tol: f64) {
    assert!((a - b).abs() <= tol * b.abs(), "{a} vs spec {b} (rel {tol})");
}

/// §2.5 tolerance: 1e-9 relative to `scale` or 1e-6 absolute.
fn ok_tol(err: f64, scale: f64) -> bool {
    err.abs() <= (1e-9 * scale).max(1e-6)
}

fn kinetic(b: &Body, v: Vec2, w: f64) -> f64 {
    0.5 * b.mass_kg * v.norm_squared() + 0.5 * b.yaw_inertia_kgm2 * w * w
}

/// Every §2.5 invariant, recomputed from first principles, plus the consistency of the
/// reported derived quantities. Panics with the failing invariant's name.
#[track_caller]
fn assert_invariants(v1: &Body, v2: &Body, c: &Contact, model: &CollisionModel, out: &Outcome) {
    let e = model.restitution();
    let (n, t) = (c.normal, perp(c.normal));
    let pre = [v1, v2];
    let post = [
        (out.vehicles[0].velocity_mps, out.vehicles[0].yaw_rate_rps),
        (out.vehicles[1].velocity_mps, out.vehicles[1].yaw_rate_rps),
    ];
    let ctx = || format!("{out:#?}");

    // 1. Linear momentum.
    let dp = v1.mass_kg * (post[0].0 - v1.velocity_mps) + v2.mass_kg * (post[1].0 - v2.velocity_mps);
    let p_scale = v1.mass_kg * v1.velocity_mps.norm() + v2.mass_kg * v2.velocity_mps.norm();
    assert!(ok_tol(dp.norm(), p_scale), "linear momentum: Δp = {dp:?}\n{}", ctx());

    // 2. Angular momentum about a far fixed point (sum) and about C (each vehicle).
    let l = |o: Vec2, b: &Body, v: Vec2, w: f64| b.yaw_inertia_kgm2 * w + b.mass_kg * cross(b.position_m - o, v);
    let ls = |o: Vec2, b: &Body, v: Vec2, w: f64| {
        b.yaw_inertia_kgm2 * w.abs() + b.mass_kg * (b.position_m - o).norm() * v.norm()
    };
    let far = c.point_m + Vec2::new(-400.0, 900.0);
    let (mut dl, mut sl) = (0.0, 0.0);
    for i in 0..2 {
        let b = pre[i];
        dl += l(far, b, post[i].0, post[i].1) - l(far, b, b.velocity_mps, b.yaw_rate_rps);
        sl += ls(far, b, post[i].0, post[i].1) + ls(far, b, b.velocity_mps, b.yaw_rate_rps);
        let dc = l(c.point_m, b, post[i].0, post[i].1) - l(c.point_m, b, b.velocity_mps, b.yaw_rate_rps);
        let sc = ls(c.point_m, b, post[i].0, post[i].1) + ls(c.point_m, b, b.velocity_mps, b.yaw_rate_rps);
        assert!(ok_tol(dc, sc), "angular momentum about C, vehicle {}: {dc}\n{}", i + 1, ctx());
    }
    assert!(ok_tol(dl, sl), "angular momentum about far point: {dl}\n{}", ctx());

    // Contact velocities before and after, from the states.
    let vc = |b: &Body, v: Vec2, w: f64| v + w * perp(c.point_m - b.position_m);
    let vv = vc(v1, v1.velocity_mps, v1.yaw_rate_rps) - vc(v2, v2.velocity_mps, v2.yaw_rate_rps);
    let vp = vc(v1, post[0].0, post[0].1) - vc(v2, post[1].0, post[1].1);
    let v_scale = vv.norm() + vp.norm();
    let (v_n, v_t, vp_n, vp_t) = (vv.dot(&n), vv.dot(&t), vp.dot(&n), vp.dot(&t));
    let j = v2.mass_kg * (post[1].0 - v2.velocity_mps);
    let t0 = kinetic(v1, v1.velocity_mps, v1.yaw_rate_rps) + kinetic(v2, v2.velocity_mps, v2.yaw_rate_rps);
    let t1 = kinetic(v1, post[0].0, post[0].1) + kinetic(v2, post[1].0, post[1].1);
    let e_t = 0.5 * j.dot(&t) * (v_t + vp_t);

    // Reported quantities agree with the recomputed ones.
    let e_scale = t0.max(1.0);
    assert!(ok_tol((out.impulse_ns - j).norm(), j.norm()), "J = m2 Δv2\n{}", ctx());
    assert!(ok_tol(out.normal_velocity_mps - v_n, v_scale), "V_n\n{}", ctx());
    assert!(ok_tol(out.tangential_velocity_mps - v_t, v_scale), "V_t\n{}", ctx());
    assert!(ok_tol(out.post_normal_velocity_mps - vp_n, v_scale), "V_n'\n{}", ctx());
    assert!(ok_tol(out.post_tangential_velocity_mps - vp_t, v_scale), "V_t'\n{}", ctx());
    assert!(ok_tol(out.energy_loss_j - (t0 - t1), e_scale), "E = T - T'\n{}", ctx());
    assert!(ok_tol(out.crush_energy_j + out.sliding_energy_j - out.energy_loss_j, e_scale), "E_n + E_t = E\n{}", ctx());
    assert_eq!(out.model, model.kind());

    if out.regime == Regime::Separating {
        assert!(v_n <= 0.0, "separating needs V_n <= 0");
        assert_eq!(out.impulse_ns, Vec2::zeros());
        for i in 0..2 {
            assert_eq!(post[i], (pre[i].velocity_mps, pre[i].yaw_rate_rps));
        }
    } else {
        assert!(v_n > 0.0 && out.impulse_normal_ns > 0.0, "approaching, J_n > 0\n{}", ctx());
        // 3. V_n' = −e V_n.
        assert!(ok_tol(vp_n + e * v_n, v_scale), "V_n' = -e V_n\n{}", ctx());
        // 4. Tangential conditions.
        let is_brach = matches!(model, CollisionModel::Brach { .. });
        match (out.regime, is_brach) {
            (Regime::Full, false) => {
                assert!(ok_tol(vp_t + e * v_t, v_scale), "KS full V_t' = -e V_t\n{}", ctx())
            }
            (Regime::Full, true) | (Regime::SlidingClamped, _) => {
                assert!(ok_tol(vp_t, v_scale), "V_t' = 0\n{}", ctx())
            }
            (Regime::Sliding, false) => {
                assert!(vp_t * v_t >= 0.0 || ok_tol(vp_t, v_scale), "slip reversal\n{}", ctx());
                assert!(e_t >= -(1e-9 * e_scale).max(1e-6), "E_t < 0 in sliding\n{}", ctx());
            }
            _ => {}
        }
    }
    // 5. No energy gain.
    assert!(t1 <= t0 * (1.0 + 1e-9), "energy gain {} J\n{}", t1 - t0, ctx());
    // The library's own checker agrees.
    assert_eq!(check_invariants(v1, v2, c, e, out), Ok(()));
}

/// Collide and check invariants.
#[track_caller]
fn run(v1: &Body, v2: &Body, c: &Contact, model: &CollisionModel) -> Outcome {
    let out = collide(v1, v2, c, model).unwrap_or_else(|e| panic!("collide failed: {e}"));
    assert_invariants(v1, v2, c, model, &out);
    out
}

// ---------------------------------------------------------------------------------------------
// Spec configurations
// ---------------------------------------------------------------------------------------------

/// §3.1 collinear central impact.
fn collinear() -> (Body, Body, Contact) {
    (
        body(1500.0, 2500.0, (0.0, 0.0), (20.0, 0.0), 0.0),
        body(1000.0, 1600.0, (4.0, 0.0), (5.0, 0.0), 0.0),
        contact((2.0, 0.0), (1.0, 0.0)),
    )
}

/// §3.2 synthetic T-bone (vehicle 2 heads north, +90°, for the vehicle-frame outputs).
fn tbone() -> (Body, Body, Contact) {
    let mut v2 = body(1200.0, 1800.0, (2.85, -0.70), (0.0, 5.0), 0.0);
    v2.heading_rad = std::f64::consts::FRAC_PI_2;
    (body(1500.0, 2500.0, (0.0, 0.0), (15.0, 0.0), 0.0), v2, contact((2.0, 0.3), (1.0, 0.0)))
}

/// §3.3 witness W.
fn witness() -> (Body, Body, Contact) {
    (
        body(1500.0, 1500.0, (-1.5, -2.0), (10.0, 0.0), 2.0),
        body(1200.0, 1200.0, (1.5, 2.0), (0.0, 10.0), 2.0),
        contact((0.0, 0.0), (1.0, 0.0)),
    )
}

/// §10.2 flagship: CGs from the body-frame POIs, speeds from 55 and 25 mph exactly.
fn flagship() -> (Body, Body, Contact) {
    let mk = |m: f64, i: f64, heading_deg: f64, poi_body: (f64, f64), mph: f64| {
        let h = heading_deg.to_radians();
        Body {
            mass_kg: m,
            yaw_inertia_kgm2: i,
            position_m: -body_to_world(Vec2::new(poi_body.0, poi_body.1), h),
            heading_rad: h,
            velocity_mps: mph * 0.44704 * unit(h),
            yaw_rate_rps: 0.0,
        }
    };
    (
        mk(2560.0, 5400.0, -30.0, (2.40, 0.50), 55.0),
        mk(2500.0, 6600.0, 90.0, (-2.30, 1.00), 25.0),
        contact((0.0, 0.0), (1.0, 0.0)),
    )
}

// ---------------------------------------------------------------------------------------------
// §3.1, §3.2, §3.3 W, §10.2
// ---------------------------------------------------------------------------------------------

/// §3.1: v1′ = 12.8, v2′ = 15.8 m/s, ω′ = 0, E = E_n = 64,800 J (1e-6 relative), any µ.
#[test]
fn collinear_closed_form() {
    let (v1, v2, c) = collinear();
    for model in [ks(0.2, 0.0), ks(0.2, 0.7), brach(0.2, BrachRatio::FractionOfCritical(1.0))] {
        let out = run(&v1, &v2, &c, &model);
        assert_eq!(out.regime, Regime::Full, "{model:?}");
        rel(out.vehicles[0].velocity_mps.x, 12.8, 1e-6);
        rel(out.vehicles[1].velocity_mps.x, 15.8, 1e-6);
        assert_abs_diff_eq!(out.vehicles[0].velocity_mps.y, 0.0, epsilon = 1e-12);
        assert_abs_diff_eq!(out.vehicles[1].velocity_mps.y, 0.0, epsilon = 1e-12);
        assert_abs_diff_eq!(out.vehicles[0].yaw_rate_rps, 0.0, epsilon = 1e-12);
        assert_abs_diff_eq!(out.vehicles[1].yaw_rate_rps, 0.0, epsilon = 1e-12);
        rel(out.energy_loss_j, 64_800.0, 1e-6);
        rel(out.crush_energy_j, 64_800.0, 1e-6);
        assert_abs_diff_eq!(out.sliding_energy_j, 0.0, epsilon = 1e-6);
        // Vehicle 1 is hit in the front (PDOF 0, 12 o'clock), vehicle 2 in the rear (180, 6).
        assert_abs_diff_eq!(out.vehicles[0].pdof_deg.unwrap(), 0.0, epsilon = 1e-9);
        assert_eq!(out.vehicles[0].clock, Some(12));
        assert_abs_diff_eq!(out.vehicles[1].pdof_deg.unwrap(), 180.0, epsilon = 1e-9);
        assert_eq!(out.vehicles[1].clock, Some(6));
    }
}

/// One §3.2 table row (spec values).
struct Row {
    name: &'static str,
    model: CollisionModel,
    regime: Regime,
    j: (f64, f64),
    v1: (f64, f64),
    w1: f64,
    v2: (f64, f64),
    w2: f64,
    vp: (f64, f64),
    e: f64,
    e_n: f64,
}

/// §3.2: every row of the T-bone table, both models, 1e-3 relative (zeros absolute 1e-6).
#[test]
fn tbone_table() {
    let mu0 = -0.2425;
    let rows = [
        Row {
            name: "KS full, e = 0",
            model: ks(0.0, 0.26),
            regime: Regime::Full,
            j: (7384.62, -1917.77),
            v1: (10.0769, 1.2785),
            w1: 2.4204,
            v2: (6.1538, 3.4019),
            w2: -3.1970,
            vp: (0.0, 0.0),
            e: 60_179.1,
            e_n: 55_384.7,
        },
        Row {
            name: "KS full, e = 0.1",
            model: ks(0.1, 0.3),
            regime: Regime::Full,
            j: (8123.09, -2109.55),
            v1: (9.5846, 1.4064),
            w1: 2.6624,
            v2: (6.7692, 3.2420),
            w2: -3.5166,
            vp: (-1.5, 0.5),
            e: 59_577.3,
            e_n: 54_830.8,
        },
        Row {
            name: "KS sliding, mu = 0.2, e = 0.1",
            model: ks(0.1, 0.2),
            regime: Regime::Sliding,
            j: (8068.02, -1613.60),
            v1: (9.6213, 1.0757),
            w1: 2.2590,
            v2: (6.7234, 3.6553),
            w2: -3.7203,
            vp: (-1.5, -1.2237),
            e: 59_480.5,
            e_n: 54_459.1,
        },
        Row {
            name: "Brach mu_B = mu0, e = 0.1",
            model: brach(0.1, BrachRatio::FractionOfCritical(1.0)),
            regime: Regime::Full,
            j: (8107.11, -1965.69),
            v1: (9.5953, 1.3105),
            w1: 2.5454,
            v2: (6.7559, 3.3619),
            w2: -3.5757,
            vp: (-1.5, 0.0),
            e: 59_637.2,
            e_n: 54_723.0,
        },
        Row {
            name: "Brach mu_B = 0.5 mu0, e = 0.1",
            model: brach(0.1, BrachRatio::FractionOfCritical(0.5)),
            regime: Regime::Sliding,
            j: (7996.50, -969.44),
            v1: (9.6690, 0.6463),
            w1: 1.7351,
            v2: (6.6638, 4.1921),
            w2: -3.9847,
            vp: (-1.5, -3.4626),
            e: 58_078.3,
            e_n: 53_976.4,
        },
    ];
    let (v1, v2, c) = tbone();
    let chk = |a: f64, b: f64| {
        if b == 0.0 {
            assert_abs_diff_eq!(a, b, epsilon = 1e-6)
        } else {
            rel(a, b, 1e-3)
        }
    };
    for row in rows {
        eprintln!("row: {}", row.name);
        let out = run(&v1, &v2, &c, &row.model);
        assert_eq!(out.regime, row.regime, "{}", row.name);
        assert!(out.warnings.is_empty(), "{}: {:?}", row.name, out.warnings);
        rel(out.normal_velocity_mps, 15.0, 1e-12);
        rel(out.tangential_velocity_mps, -5.0, 1e-12);
        rel(out.required_ratio.unwrap(), -0.2597, 1e-3);
        // n̂ = x̂: (J_x, J_y) = (J_n, J_t).
        chk(out.impulse_ns.x, row.j.0);
        chk(out.impulse_ns.y, row.j.1);
        chk(out.impulse_normal_ns, row.j.0);
        chk(out.impulse_tangential_ns, row.j.1);
        chk(out.vehicles[0].velocity_mps.x, row.v1.0);
        chk(out.vehicles[0].velocity_mps.y, row.v1.1);
        chk(out.vehicles[0].yaw_rate_rps, row.w1);
        chk(out.vehicles[1].velocity_mps.x, row.v2.0);
        chk(out.vehicles[1].velocity_mps.y, row.v2.1);
        chk(out.vehicles[1].yaw_rate_rps, row.w2);
        chk(out.post_normal_velocity_mps, row.vp.0);
        chk(out.post_tangential_velocity_mps, row.vp.1);
        chk(out.energy_loss_j, row.e);
        chk(out.crush_energy_j, row.e_n);
        chk(out.sliding_energy_j, row.e - row.e_n);
        if row.model.restitution() == 0.1 {
            rel(out.critical_ratio.unwrap(), mu0, 1e-3);
        }
        if let CollisionModel::Brach { ratio: BrachRatio::FractionOfCritical(f), .. } = row.model {
            rel(out.realised_ratio.unwrap(), f * mu0, 1e-3);
        }
    }
}

/// §3.2 EES row ("KS full, e = 0.1", default split) and the §2.4 vehicle-frame outputs.
#[test]
fn tbone_ees_and_vehicle_frame_outputs() {
    let (v1, v2, c) = tbone();
    let out = run(&v1, &v2, &c, &ks(0.1, 0.3));
    let [a, b] = &out.vehicles;
    rel(a.ees_energy_j, 26_478.8, 1e-3);
    rel(a.ees_mps, 5.942, 1e-3);
    rel(b.ees_energy_j, 33_098.5, 1e-3);
    rel(b.ees_mps, 7.427, 1e-3);

    // J = (8123.09, −2109.55) N·s. Vehicle 1 (heading 0) receives −J: ΔV₁ = −J/m1.
    let (jx, jy) = (8123.09, -2109.55);
    rel(a.delta_velocity_mps.x, -jx / 1500.0, 1e-3);
    rel(a.delta_velocity_mps.y, -jy / 1500.0, 1e-3);
    rel(a.delta_velocity_body_mps.x, -jx / 1500.0, 1e-3);
    rel(a.delta_velocity_body_mps.y, -jy / 1500.0, 1e-3);
    rel(a.delta_v_mps, f64::hypot(jx, jy) / 1500.0, 1e-3);
    rel(a.delta_yaw_rate_rps, 2.6624, 1e-3);
    // −J₁ = J points forward and to the right: PDOF₁ = +atan(2109.55/8123.09) = +14.56°.
    let beta = (2109.55f64 / 8123.09).atan().to_degrees();
    rel(a.pdof_deg.unwrap(), beta, 1e-3);
    assert_eq!(a.clock, Some(12));
    rel(a.impulse_direction_rad.unwrap().to_degrees(), 180.0 - beta, 1e-3);
    // Vehicle 2 heads north: J in its frame is (J_y, −J_x), pushing it to the right; the force
    // comes from its left, PDOF₂ = −(90° − β), about 9 o'clock.
    rel(b.delta_velocity_body_mps.x, jy / 1200.0, 1e-3);
    rel(b.delta_velocity_body_mps.y, -jx / 1200.0, 1e-3);
    rel(b.pdof_deg.unwrap(), -(90.0 - beta), 1e-3);
    assert_eq!(b.clock, Some(9));
    rel(b.impulse_direction_rad.unwrap().to_degrees(), -(90.0 + beta), 1e-3);
}

/// §3.3 witness W under the §2.4 rule: sliding, J = (225.64, −112.82), V_t′ = −2.4346, E = 566.1.
#[test]
fn witness_w() {
    let (v1, v2, c) = witness();
    let out = run(&v1, &v2, &c, &ks(0.1, 0.5));
    assert_eq!(out.regime, Regime::Sliding);
    rel(out.normal_velocity_mps, 2.0, 1e-9);
    rel(out.tangential_velocity_mps, -4.0, 1e-9);
    rel(out.sticking_tangential_ns / out.sticking_normal_ns, 2.5455, 1e-3);
    rel(out.impulse_ns.x, 225.64, 1e-3);
    rel(out.impulse_ns.y, -112.82, 1e-3);
    rel(out.post_tangential_velocity_mps, -2.4346, 1e-3);
    rel(out.energy_loss_j, 566.1, 1e-3);
    assert!(out.energy_loss_j > 0.0 && out.sliding_energy_j >= 0.0);
}

/// §10.2 impulse regression (KS, e = 0.1, µ = 0.6 and 0.81), 1e-3 relative. Also with the
/// table's rounded CG positions and speed.
#[test]
fn flagship_impulse_regression() {
    let (v1, v2, c) = flagship();
    let mut rounded = (v1, v2);
    rounded.0.position_m = Vec2::new(-2.328, 0.767);
    rounded.1.position_m = Vec2::new(1.000, 2.300);
    rounded.0.velocity_mps = 24.587 * unit(rounded.0.heading_rad);
    rounded.1.velocity_mps = 11.176 * unit(rounded.1.heading_rad);
    for (v1, v2) in [(v1, v2), rounded] {
        let out = run(&v1, &v2, &c, &ks(0.1, 0.6));
        assert_eq!(out.regime, Regime::Sliding);
        rel(out.required_ratio.unwrap(), -0.9640, 1e-3);
        rel(out.critical_ratio.unwrap(), -0.8747, 1e-3);
        rel(out.impulse_ns.x, 13_683.45, 1e-3);
        rel(out.impulse_ns.y, -8_210.07, 1e-3);
        rel(out.vehicles[0].velocity_mps.x, 15.948, 1e-3);
        rel(out.vehicles[0].velocity_mps.y, -9.087, 1e-3);
        rel(out.vehicles[0].yaw_rate_rps, 1.5966, 1e-3);
        rel(out.vehicles[0].yaw_rate_rps.to_degrees(), 91.5, 1e-3);
        rel(out.vehicles[1].velocity_mps.x, 5.473, 1e-3);
        rel(out.vehicles[1].velocity_mps.y, 7.892, 1e-3);
        rel(out.vehicles[1].yaw_rate_rps, 6.0124, 1e-3);
        rel(out.vehicles[1].yaw_rate_rps.to_degrees(), 344.5, 1e-3);
        rel(out.energy_loss_j, 257_212.0, 1e-3);
        let (vp2, wp2) = (out.vehicles[1].velocity_mps, out.vehicles[1].yaw_rate_rps);
        rel(0.5 * 2500.0 * vp2.norm_squared(), 115_301.0, 1e-3);
        rel(0.5 * 6600.0 * wp2 * wp2, 119_292.0, 1e-3);

        let out = run(&v1, &v2, &c, &ks(0.1, 0.81));
        assert_eq!(out.regime, Regime::Sliding);
        rel(out.vehicles[0].yaw_rate_rps.to_degrees(), 162.1, 1e-3);
        rel(out.vehicles[1].yaw_rate_rps.to_degrees(), 368.6, 1e-3);
    }
}

// ---------------------------------------------------------------------------------------------
// Structural properties
// ---------------------------------------------------------------------------------------------

/// KS full impact: V′ = −eV in both components (§2.3).
#[test]
fn ks_full_reverses_relative_velocity() {
    for (v1, v2, c) in [tbone(), collinear(), witness()] {
        for e in [0.0, 0.1, 0.3, 0.5] {
            let out = collide(&v1, &v2, &c, &ks(e, 100.0)).unwrap();
            if out.sticking_normal_ns <= 0.0 {
                // W needs a tensile sticking impulse: never full.
                assert_ne!(out.regime, Regime::Full);
                continue;
            }
            assert_invariants(&v1, &v2, &c, &ks(e, 100.0), &out);
            assert_eq!(out.regime, Regime::Full);
            let s = out.normal_velocity_mps.abs() + out.tangential_velocity_mps.abs();
            assert_abs_diff_eq!(out.post_normal_velocity_mps, -e * out.normal_velocity_mps, epsilon = 1e-12 * s);
            assert_abs_diff_eq!(
                out.post_tangential_velocity_mps,
                -e * out.tangential_velocity_mps,
                epsilon = 1e-12 * s
            );
        }
    }
}

/// Brach at 100 % of critical leaves no tangential slip; regime `full`, model `brach`.
#[test]
fn brach_at_critical_leaves_no_slip() {
    for (v1, v2, c) in [tbone(), flagship(), collinear()] {
        for e in [0.0, 0.1, 0.4] {
            let model = brach(e, BrachRatio::FractionOfCritical(1.0));
            let out = run(&v1, &v2, &c, &model);
            assert_eq!(out.regime, Regime::Full);
            assert_eq!(out.model, ModelKind::Brach);
            assert_abs_diff_eq!(
                out.post_tangential_velocity_mps,
                0.0,
                epsilon = 1e-9 * out.tangential_velocity_mps.abs()
            );
            assert_abs_diff_eq!(out.post_normal_velocity_mps, -e * out.normal_velocity_mps, epsilon = 1e-9);
        }
    }
    // Witness W: (1+e)W_tt V_n − W_tn V_t < 0, so V_t′ = 0 would need a tensile J_n.
    let (v1, v2, c) = witness();
    let model = brach(0.1, BrachRatio::FractionOfCritical(1.0));
    assert!(matches!(collide(&v1, &v2, &c, &model), Err(CollisionError::Degenerate { .. })));
    assert_eq!(run(&v1, &v2, &c, &ks(0.1, 0.5)).critical_ratio, None);
}

/// Brach equals KS for sliding impacts and for e = 0 (§2.3).
#[test]
fn brach_equals_ks_when_sliding() {
    let (v1, v2, c) = tbone();
    let a = run(&v1, &v2, &c, &ks(0.1, 0.2));
    let b = run(&v1, &v2, &c, &brach(0.1, BrachRatio::Signed(-0.2)));
    assert!((a.impulse_ns - b.impulse_ns).norm() <= 1e-9 * a.impulse_ns.norm());
    let a = run(&v1, &v2, &c, &ks(0.0, 0.3));
    let b = run(&v1, &v2, &c, &brach(0.0, BrachRatio::FractionOfCritical(1.0)));
    assert!((a.impulse_ns - b.impulse_ns).norm() <= 1e-9 * a.impulse_ns.norm());
}

/// Brach with a ratio that feeds the slip, or exceeds µ0, warns (§2.3).
#[test]
fn brach_warnings() {
    let (v1, v2, c) = tbone();
    let out = run(&v1, &v2, &c, &brach(0.1, BrachRatio::Signed(0.1)));
    assert!(out.warnings.contains(Warning::MuSignOpposesSlip));
    let out = run(&v1, &v2, &c, &brach(0.1, BrachRatio::Signed(-0.4)));
    assert!(out.warnings.contains(Warning::SlipReversal));
    assert!(!out.warnings.contains(Warning::MuSignOpposesSlip));
    let out = run(&v1, &v2, &c, &brach(0.7, BrachRatio::FractionOfCritical(0.5)));
    assert!(out.warnings.contains(Warning::RestitutionAboveHalf));
}

fn swapped(v1: &Body, v2: &Body, c: &Contact) -> (Body, Body, Contact) {
    (*v2, *v1, Contact { point_m: c.point_m, normal: -c.normal })
}

/// Swapping vehicles 1 and 2 and flipping n̂ gives the same physical outcome.
#[test]
fn swap_vehicles_same_physics() {
    let mut cases = vec![tbone(), witness(), flagship(), collinear()];
    let mut rng = SplitMix64(99);
    cases.extend((0..300).map(|_| random_case(&mut rng).0));
    for (v1, v2, c) in cases {
        for model in [
            ks(0.1, 0.2),
            ks(0.3, 0.9),
            brach(0.2, BrachRatio::FractionOfCritical(0.7)),
            brach(0.2, BrachRatio::Signed(0.3)),
        ] {
            let a = collide(&v1, &v2, &c, &model);
            let (s1, s2, sc) = swapped(&v1, &v2, &c);
            let b = collide(&s1, &s2, &sc, &model);
            let (a, b) = match (a, b) {
                (Ok(a), Ok(b)) => (a, b),
                (Err(x), Err(y)) => {
                    assert_eq!(std::mem::discriminant(&x), std::mem::discriminant(&y));
                    continue;
                }
                (x, y) => panic!("swap changed success: {x:?} vs {y:?}"),
            };
            assert_invariants(&v1, &v2, &c, &model, &a);
            assert_invariants(&s1, &s2, &sc, &model, &b);
            assert_eq!(a.regime, b.regime);
            assert_eq!(a.warnings, b.warnings);
            let js = a.impulse_ns.norm().max(1.0);
            let close = |x: f64, y: f64, s: f64| assert!((x - y).abs() <= 1e-9 * s, "{x} vs {y}");
            close(a.impulse_ns.x, -b.impulse_ns.x, js);
            close(a.impulse_ns.y, -b.impulse_ns.y, js);
            close(a.impulse_normal_ns, b.impulse_normal_ns, js);
            close(a.impulse_tangential_ns, b.impulse_tangential_ns, js);
            let vs = a.normal_velocity_mps.abs() + a.tangential_velocity_mps.abs();
            close(a.normal_velocity_mps, b.normal_velocity_mps, vs);
            close(a.tangential_velocity_mps, b.tangential_velocity_mps, vs);
            close(a.post_tangential_velocity_mps, b.post_tangential_velocity_mps, vs);
            let es = a.energy_loss_j.abs().max(1.0) * 10.0;
            close(a.energy_loss_j, b.energy_loss_j, es);
            close(a.crush_energy_j, b.crush_energy_j, es);
            close(a.sliding_energy_j, b.sliding_energy_j, es);
            for i in 0..2 {
                let (x, y) = (&a.vehicles[i], &b.vehicles[1 - i]);
                let s = x.velocity_mps.norm() + 1.0;
                close(x.velocity_mps.x, y.velocity_mps.x, s);
                close(x.velocity_mps.y, y.velocity_mps.y, s);
                close(x.yaw_rate_rps, y.yaw_rate_rps, x.yaw_rate_rps.abs() + 1.0);
                close(x.ees_mps, y.ees_mps, x.ees_mps + 1.0);
                if let (Some(p), Some(q)) = (x.pdof_deg, y.pdof_deg) {
                    let d = (p - q).rem_euclid(360.0);
                    assert!(d.min(360.0 - d) <= 1e-6, "pdof {p} vs {q}");
                }
            }
            let opt = |x: Option<f64>, y: Option<f64>| match (x, y) {
                (Some(x), Some(y)) => close(x, y, x.abs() + 1.0),
                (None, None) => {}
                _ => panic!("{x:?} vs {y:?}"),
            };
            opt(a.required_ratio, b.required_ratio);
            opt(a.critical_ratio, b.critical_ratio);
        }
    }
}

/// V_n ≤ 0 gives `separating`: J = 0, post = pre, Ok.
#[test]
fn not_approaching_is_separating() {
    let (v1, mut v2, c) = collinear();
    for vx in [25.0, 20.0] {
        // V_n = 20 − vx: −5 (receding) and 0 (grazing).
        v2.velocity_mps.x = vx;
        for model in [ks(0.2, 0.5), brach(0.2, BrachRatio::FractionOfCritical(0.5))] {
            let out = run(&v1, &v2, &c, &model);
            assert_eq!(out.regime, Regime::Separating);
            assert_eq!(out.impulse_ns, Vec2::zeros());
            assert_eq!(out.vehicles[0].velocity_mps, v1.velocity_mps);
            assert_eq!(out.vehicles[1].velocity_mps, v2.velocity_mps);
            assert_eq!(out.energy_loss_j, 0.0);
            assert_eq!(out.realised_ratio, None);
            assert_eq!(out.vehicles[0].pdof_deg, None);
            assert_abs_diff_eq!(out.normal_velocity_mps, 20.0 - vx, epsilon = 1e-12);
        }
    }
    // A flipped normal turns an approaching pair into a separating one.
    let (v1, v2, mut c) = tbone();
    c.normal = -c.normal;
    assert_eq!(run(&v1, &v2, &c, &ks(0.1, 0.2)).regime, Regime::Separating);
}

/// Bad inputs are errors naming the field, never panics.
#[test]
fn bad_inputs_are_errors() {
    let (v1, v2, c) = tbone();
    let field = |r: Result<Outcome, CollisionError>| match r {
        Err(CollisionError::InvalidInput { vehicle, field, .. }) => (vehicle, field),
        other => panic!("expected InvalidInput, got {other:?}"),
    };
    let m = ks(0.1, 0.3);
    for e in [-0.1, 1.1, f64::NAN, f64::INFINITY] {
        assert_eq!(field(collide(&v1, &v2, &c, &ks(e, 0.3))), (None, "restitution"));
        let b = brach(e, BrachRatio::Signed(0.1));
        assert_eq!(field(collide(&v1, &v2, &c, &b)), (None, "restitution"));
    }
    for mu in [-0.1, f64::NAN, f64::INFINITY] {
        assert_eq!(field(collide(&v1, &v2, &c, &ks(0.1, mu))), (None, "impulse_ratio"));
    }
    assert_eq!(field(collide(&v1, &v2, &c, &brach(0.1, BrachRatio::Signed(f64::NAN)))), (None, "impulse_ratio"));
    for f in [-0.01, 1.01, f64::NAN] {
        let b = brach(0.1, BrachRatio::FractionOfCritical(f));
        assert_eq!(field(collide(&v1, &v2, &c, &b)), (None, "fraction_of_critical"));
    }
    for n in [(0.0, 0.0), (2.0, 0.0), (0.6, 0.7), (f64::NAN, 0.0)] {
        let cc = contact((2.0, 0.3), n);
        assert_eq!(field(collide(&v1, &v2, &cc, &m)), (None, "normal"));
    }
    let cc = contact((f64::NAN, 0.3), (1.0, 0.0));
    assert_eq!(field(collide(&v1, &v2, &cc, &m)), (None, "point_m"));
    type Edit = fn(&mut Body);
    let edits: [(Edit, &str); 8] = [
        (|b| b.mass_kg = 0.0, "mass_kg"),
        (|b| b.mass_kg = -1.0, "mass_kg"),
        (|b| b.yaw_inertia_kgm2 = 0.0, "yaw_inertia_kgm2"),
        (|b| b.yaw_inertia_kgm2 = f64::NAN, "yaw_inertia_kgm2"),
        (|b| b.position_m.x = f64::INFINITY, "position_m"),
        (|b| b.heading_rad = f64::NAN, "heading_rad"),
        (|b| b.velocity_mps.y = f64::NAN, "velocity_mps"),
        (|b| b.yaw_rate_rps = f64::NEG_INFINITY, "yaw_rate_rps"),
    ];
    for (edit, name) in edits {
        let mut a = v1;
        edit(&mut a);
        assert_eq!(field(collide(&a, &v2, &c, &m)), (Some(0), name));
        let mut b = v2;
        edit(&mut b);
        assert_eq!(field(collide(&v1, &b, &c, &m)), (Some(1), name));
    }
    // Finite but overflowing inputs give an error, not a panic or a NaN outcome.
    let mut huge = v1;
    huge.velocity_mps = Vec2::new(1e300, -1e300);
    huge.yaw_rate_rps = 1e300;
    let r = collide(&huge, &v2, &c, &m);
    assert!(r.is_err(), "{r:?}");
    let err = collide(&v1, &v2, &c, &ks(-0.1, 0.3)).unwrap_err();
    assert!(err.to_string().contains("restitution"), "{err}");
    let mut b = v2;
    b.mass_kg = 0.0;
    let err = collide(&v1, &b, &c, &m).unwrap_err();
    assert!(err.to_string().contains("vehicles[1].mass_kg"), "{err}");
}

// ---------------------------------------------------------------------------------------------
// §3.3 sweeps
// ---------------------------------------------------------------------------------------------

/// splitmix64 (Steele et al.), uniform f64 in [0, 1).
/// Raw §3.3 draw: per vehicle mass, radius of gyration, CG offset from C, velocity, yaw rate,
/// heading; then the normal angle, C, e ∈ [0, 0.5], µ ∈ [0, 1.2] and a fraction f ∈ [0, 1].
#[derive(Clone, Copy, Debug)]
struct Draw {
    veh: [[f64; 8]; 2],
    normal_rad: f64,
    c: (f64, f64),
    e: f64,
    mu: f64,
    f: f64,
}

/// Build the configuration; if V_n < 0, all velocities and yaw rates are negated so the pair
/// approaches (V → −V keeps the distribution symmetric).
fn configure(d: &Draw) -> (Body, Body, Contact) {
    let c = Vec2::new(d.c.0, d.c.1);
    let mk = |p: [f64; 8]| Body {
        mass_kg: p[0],
        yaw_inertia_kgm2: p[0] * p[1] * p[1],
        position_m: c + Vec2::new(p[2], p[3]),
        heading_rad: p[7],
        velocity_mps: Vec2::new(p[4], p[5]),
        yaw_rate_rps: p[6],
    };
    let (mut a, mut b) = (mk(d.veh[0]), mk(d.veh[1]));
    let cc = Contact { point_m: c, normal: unit(d.normal_rad) };
    let vc = |x: &Body| x.velocity_mps + x.yaw_rate_rps * perp(c - x.position_m);
    if (vc(&a) - vc(&b)).dot(&cc.normal) < 0.0 {
        for x in [&mut a, &mut b] {
            x.velocity_mps = -x.velocity_mps;
            x.yaw_rate_rps = -x.yaw_rate_rps;
        }
    }
    (a, b, cc)
}

fn random_draw(rng: &mut SplitMix64) -> Draw {
    let mut veh = [[0.0; 8]; 2];
    for v in &mut veh {
        *v = [
            rng.range(800.0, 2500.0),
            rng.range(1.0, 2.0),
            rng.range(-2.5, 2.5),
            rng.range(-2.5, 2.5),
            rng.range(-25.0, 25.0),
            rng.range(-25.0, 25.0),
            rng.range(-3.0, 3.0),
            rng.range(-4.0, 4.0),
        ];
    }
    Draw {
        veh,
        normal_rad: rng.range(-std::f64::consts::PI, std::f64::consts::PI),
        c: (rng.range(-20.0, 20.0), rng.range(-20.0, 20.0)),
        e: rng.range(0.0, 0.5),
        mu: rng.range(0.0, 1.2),
        f: rng.next_f64(),
    }
}

fn random_case(rng: &mut SplitMix64) -> ((Body, Body, Contact), Draw) {
    let d = random_draw(rng);
    (configure(&d), d)
}

#[derive(Default, Debug)]
struct KsStats {
    n: u64,
    full: u64,
    sliding: u64,
    clamped: u64,
    clamp_exceeds_mu: u64,
}

/// One KS sweep case: Ok, every invariant, no gain, E_t ≥ 0 when sliding, µ bound respected.
fn ks_case(d: &Draw, stats: &mut KsStats) {
    let (v1, v2, c) = configure(d);
    let model = ks(d.e, d.mu);
    let out = collide(&v1, &v2, &c, &model).unwrap_or_else(|e| panic!("{e} for {d:?}"));
    assert_invariants(&v1, &v2, &c, &model, &out);
    assert!(out.energy_loss_j >= -1e-9 * out.energy_loss_j.abs() - 1e-6, "gain {d:?}");
    let ratio = out.realised_ratio.unwrap_or(0.0).abs();
    stats.n += 1;
    match out.regime {
        Regime::Full => {
            stats.full += 1;
            assert!(ratio <= d.mu * (1.0 + 1e-12) + 1e-15, "full above µ: {d:?}");
        }
        Regime::Sliding => {
            stats.sliding += 1;
            assert!(out.sliding_energy_j >= -1e-6, "E_t < 0 in sliding: {d:?}");
            assert!((ratio - d.mu).abs() <= 1e-12 * (1.0 + d.mu), "sliding off the cone: {d:?}");
        }
        Regime::SlidingClamped => {
            stats.clamped += 1;
            let exceeds = out.warnings.contains(Warning::ClampExceedsMu);
            assert_eq!(exceeds, ratio > d.mu, "clamp_exceeds_mu flag: {d:?}");
            stats.clamp_exceeds_mu += exceeds as u64;
            assert_abs_diff_eq!(out.post_tangential_velocity_mps, 0.0, epsilon = 1e-6);
        }
        Regime::Separating => panic!("approaching case separated: {d:?}"),
    }
}

#[derive(Default, Debug)]
struct BrachStats {
    n: u64,
    consistent: u64,
    rejected_gain: u64,
    degenerate: u64,
}

/// One Brach sweep case (µ_B = f·µ0). With sgn(µ0) = sgn(V_t): Ok, no warnings, every
/// invariant, no gain, no slip reversal and E_t ≥ 0. Otherwise: no panic; an Ok result still
/// satisfies every invariant and carries `mu_sign_opposes_slip` when f > 0.
fn brach_case(d: &Draw, stats: &mut BrachStats) {
    let (v1, v2, c) = configure(d);
    let model = brach(d.e, BrachRatio::FractionOfCritical(d.f));
    stats.n += 1;
    let res = collide(&v1, &v2, &c, &model);
    let probe = collide(&v1, &v2, &c, &brach(d.e, BrachRatio::Signed(0.0))).unwrap();
    let v_t = probe.tangential_velocity_mps;
    let mu0 = probe.critical_ratio;
    let consistent = mu0.is_some_and(|m| m * v_t > 0.0);
    if consistent {
        stats.consistent += 1;
        let out = res.unwrap_or_else(|e| panic!("{e} for {d:?}"));
        assert_invariants(&v1, &v2, &c, &model, &out);
        assert!(out.warnings.is_empty(), "{:?} for {d:?}", out.warnings);
        assert!(out.energy_loss_j >= -1e-6, "gain {d:?}");
        let vp_t = out.post_tangential_velocity_mps;
        assert!(vp_t * v_t >= 0.0 || vp_t.abs() <= 1e-6, "slip reversal {d:?}");
        assert!(out.sliding_energy_j >= -1e-6, "E_t < 0: {d:?}");
        return;
    }
    match res {
        Ok(out) => {
            assert_invariants(&v1, &v2, &c, &model, &out);
            if d.f > 0.0 && mu0.is_some_and(|m| m != 0.0) {
                assert!(out.warnings.contains(Warning::MuSignOpposesSlip), "{d:?}");
            }
        }
        Err(CollisionError::Invalid(v)) => {
            assert!(v.iter().all(|i| i.as_str() == "energy_gain"), "{v} for {d:?}");
            stats.rejected_gain += 1;
        }
        Err(CollisionError::Degenerate { .. }) => stats.degenerate += 1,
        Err(e) => panic!("{e} for {d:?}"),
    }
}

fn sweep(n: u64, seed: u64) -> (KsStats, BrachStats) {
    let mut rng = SplitMix64(seed);
    let (mut k, mut b) = (KsStats::default(), BrachStats::default());
    for _ in 0..n {
        let d = random_draw(&mut rng);
        ks_case(&d, &mut k);
        brach_case(&d, &mut b);
    }
    let pct = |a: u64, b: u64| 100.0 * a as f64 / b.max(1) as f64;
    println!(
        "KS sweep n={}: full {:.1} %, sliding {:.1} %, sliding_clamped {:.2} % (spec ~5 %), \
         clamp_exceeds_mu {:.1} % of clamped (spec ~22 %)",
        k.n,
        pct(k.full, k.n),
        pct(k.sliding, k.n),
        pct(k.clamped, k.n),
        pct(k.clamp_exceeds_mu, k.clamped)
    );
    println!(
        "Brach sweep n={}: sgn(mu0)=sgn(V_t) {:.1} % (all checked, zero gains); otherwise \
         rejected for energy gain {:.2} %, degenerate {:.2} % of all",
        b.n,
        pct(b.consistent, b.n),
        pct(b.rejected_gain, b.n),
        pct(b.degenerate, b.n)
    );
    (k, b)
}

/// §3.3: 40,000 seeded approaching configurations, both models.
#[test]
fn seeded_sweep_40k() {
    let (k, b) = sweep(40_000, 0x5EED_2016_1470);
    assert_eq!(k.n, 40_000);
    assert!(k.clamped > 0 && k.sliding > 0 && k.full > 0);
    assert!(b.consistent > 20_000);
}

/// §3.3: 10⁶ seeded configurations (run with `--ignored`, preferably `--release`).
#[test]
#[ignore = "long: 10^6 cases"]
fn seeded_sweep_1m() {
    sweep(1_000_000, 0xC0FF_EE00_0001);
}

fn draw_strategy() -> impl Strategy<Value = Draw> {
    let veh = || {
        (
            800.0..2500.0f64,
            1.0..2.0f64,
            -2.5..2.5f64,
            -2.5..2.5f64,
            -25.0..25.0f64,
            -25.0..25.0f64,
            -3.0..3.0f64,
            -4.0..4.0f64,
        )
            .prop_map(|(a, b, c, d, e, f, g, h)| [a, b, c, d, e, f, g, h])
    };
    (
        veh(),
        veh(),
        -std::f64::consts::PI..std::f64::consts::PI,
        (-20.0..20.0f64, -20.0..20.0f64),
        0.0..=0.5f64,
        0.0..=1.2f64,
        0.0..=1.0f64,
    )
        .prop_map(|(a, b, normal_rad, c, e, mu, f)| Draw { veh: [a, b], normal_rad, c, e, mu, f })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(20_000))]

    /// §3.3 KS property: every invariant, zero gains, E_t ≥ 0 in sliding.
    #[test]
    fn prop_ks_invariants(d in draw_strategy()) {
        ks_case(&d, &mut KsStats::default());
    }

    /// §3.3 Brach property with µ_B = f·µ0: zero gains when sgn(µ0) = sgn(V_t).
    #[test]
    fn prop_brach_invariants(d in draw_strategy()) {
        brach_case(&d, &mut BrachStats::default());
    }
}
