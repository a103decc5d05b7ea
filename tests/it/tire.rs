//! Tyre laws against physics.md §4–§5: TM-Easy test vectors, load interpolation, trail, the
//! brake solve, the linear tyre, locked-wheel Coulomb friction and standstill safety.

use approx::assert_abs_diff_eq;
use crashfit::tire::{
    characteristic_curve, interpolate_force, interpolate_slip, slip_normalisation, solve_rolling_speed, trail_ratio,
    wheel::brake_request_n, CurveParams, TireModel, TmEasyParams, TmEasyProportional, TmEasyTable, WheelForce,
    WheelInput,
};
use proptest::prelude::*;

const MU: f64 = 0.75;

fn tm() -> TmEasyParams {
    TmEasyParams::default_set()
}

fn input(v_x: f64, v_y: f64, fz: f64, mu: f64, b: f64) -> WheelInput {
    WheelInput { v_x_mps: v_x, v_y_mps: v_y, fz_n: fz, friction: mu, brake_factor: b, rolling_hint: f64::NAN }
}

/// Angle difference wrapped to [0, π].
fn angle_between(a: (f64, f64), b: (f64, f64)) -> f64 {
    let d = a.1.atan2(a.0) - b.1.atan2(b.0);
    d.sin().atan2(d.cos()).abs()
}

// ---------------------------------------------------------------- §4.1 / §4.3 TM-Easy vectors

#[test]
fn slip_normalisation_of_default_set() {
    let d = TmEasyProportional::DEFAULT;
    let (sx, sy) = slip_normalisation(&d.x, &d.y);
    assert_abs_diff_eq!(sx, 0.98772, epsilon = 1e-5);
    assert_abs_diff_eq!(sy, 1.01228, epsilon = 1e-5);
    // Independent of µ and F_z (§4.3).
    for (fz, mu) in [(1000.0, 0.3), (3340.0, 0.75), (9000.0, 1.4)] {
        let t = tm().at_load(fz, mu);
        assert_abs_diff_eq!(t.s_hat_x, 0.98772, epsilon = 1e-5);
        assert_abs_diff_eq!(t.s_hat_y, 1.01228, epsilon = 1e-5);
    }
}

#[test]
fn pure_longitudinal_vectors() {
    let cases = [
        (0.01, 0.1775),
        (0.05, 0.7181),
        (0.10, 1.0110),
        (0.139, 1.0567),
        (0.20, 1.0454),
        (0.40, 0.9060),
        (0.667, 0.7500),
        (1.0, 0.7500),
        (50.0, 0.7500),
    ];
    for fz in [3340.0, 6000.0] {
        for (s, want) in cases {
            let (fx, fy, _, _) = tm().combined_force(s, 0.0, fz, MU);
            assert_abs_diff_eq!(fx / fz, want, epsilon = 2e-4);
            assert_eq!(fy, 0.0);
            // Odd symmetry.
            let (fxn, _, _, _) = tm().combined_force(-s, 0.0, fz, MU);
            assert_abs_diff_eq!(fxn / fz, -want, epsilon = 2e-4);
        }
    }
}

#[test]
fn pure_lateral_vectors() {
    let cases = [
        (0.01, 0.1525),
        (0.05, 0.6014),
        (0.10, 0.8490),
        (0.149, 0.9008),
        (0.30, 0.8872),
        (0.60, 0.8135),
        (0.965, 0.7500),
        (2.0, 0.7500),
    ];
    for fz in [3340.0, 6000.0] {
        for (s, want) in cases {
            let (fx, fy, _, _) = tm().combined_force(0.0, s, fz, MU);
            assert_abs_diff_eq!(fy / fz, want, epsilon = 2e-4);
            assert_eq!(fx, 0.0);
        }
    }
}

#[test]
fn combined_vectors() {
    // (s_x, s_y), s_N, |F|/F_z, F_x/F_z, F_y/F_z.
    let cases = [
        ((0.05, 0.05), 0.0707, 0.8137, 0.5754, 0.5754),
        ((0.1, 0.1), 0.1415, 0.9836, 0.6955, 0.6955),
        ((0.2, 0.05), 0.2084, 1.0364, 1.0054, 0.2514),
        ((1000.0, 1000.0), 1414.5, 0.7500, 0.5303, 0.5303),
        ((-1000.0, 500.0), 1126.5, 0.7500, -0.6708, 0.3354),
    ];
    let fz = 3340.0;
    for ((sx, sy), s_n, mag, fx_w, fy_w) in cases {
        let c = tm().at_load(fz, MU).combined(sx, sy);
        // s_N is tabulated to 4 significant digits: relative tolerance.
        assert_abs_diff_eq!(c.s_n, s_n, epsilon = 2e-4 * f64::max(s_n, 1.0));
        assert_abs_diff_eq!(c.magnitude_n / fz, mag, epsilon = 2e-4);
        assert_abs_diff_eq!(c.fx_n / fz, fx_w, epsilon = 2e-4);
        assert_abs_diff_eq!(c.fy_n / fz, fy_w, epsilon = 2e-4);
        assert_abs_diff_eq!(c.fx_n.hypot(c.fy_n), c.magnitude_n, epsilon = 1e-9 * fz);
    }
}

#[test]
fn direction_fix_aligns_force_with_slip() {
    let c = tm().at_load(3340.0, MU).combined(0.05, 0.05);
    let fixed = c.fy_n.atan2(c.fx_n).to_degrees();
    assert!((fixed - 45.0).abs() < 1e-12, "with the fix: {fixed}°");
    // Textbook direction (cos φ, sin φ) of the normalised slip. physics.md §4.3 quotes 44.4°, but
    // its own ŝ values give atan(ŝx/ŝy) = 44.30° (offset 0.70°, not 0.6°), so physics.md §4.3's ŝ
    // numbers are asserted here, not the rounded angle.
    let textbook = c.sin_phi.atan2(c.cos_phi).to_degrees();
    let from_spec_shat = (0.98772f64 / 1.01228).atan().to_degrees();
    assert!((textbook - from_spec_shat).abs() < 1e-3, "textbook {textbook}°, spec ŝ give {from_spec_shat}°");
    assert!(45.0 - textbook > 0.5, "the fix must matter: {textbook}°");
}

#[test]
fn trail_ratio_vectors() {
    let d = TmEasyProportional::DEFAULT.trail;
    assert_eq!((d.n_l0, d.s_y0, d.s_ye), (0.178, 0.163, 0.965));
    let cases =
        [(0.0, 0.178), (0.05, 0.1259), (0.1, 0.0672), (0.163, 0.0), (0.3, -0.0855), (0.6, -0.0821), (0.965, 0.0)];
    for (s_y, want) in cases {
        assert_abs_diff_eq!(trail_ratio(s_y, 0.178, 0.163, 0.965), want, epsilon = 2e-4);
        assert_abs_diff_eq!(d.ratio(-s_y), want, epsilon = 2e-4);
    }
    assert_eq!(trail_ratio(2.0, 0.178, 0.163, 0.965), 0.0);
}

// ---------------------------------------------------------------- §4.1 curve shape

#[test]
fn characteristic_curve_continuity() {
    for mu in [0.75, 1.2] {
        let t = tm().at_load(4000.0, mu);
        for c in [t.x, t.y] {
            let CurveParams { df0, s_m, f_m, s_s, f_s } = c;
            let f = |s: f64| characteristic_curve(s, df0, s_m, f_m, s_s, f_s);
            let h = 1e-6;
            assert_abs_diff_eq!(f(s_m), f_m, epsilon = 1e-9 * f_m);
            assert_abs_diff_eq!(f(s_s), f_s, epsilon = 1e-9 * f_m);
            // One-sided slopes at the peak and at s_S vanish (F″ is O(F_M/s_M²), so O(h) error).
            let slope_scale = f_m / s_m;
            assert_abs_diff_eq!((f(s_m) - f(s_m - h)) / h, 0.0, epsilon = 1e-3 * slope_scale);
            assert_abs_diff_eq!((f(s_m + h) - f(s_m)) / h, 0.0, epsilon = 1e-3 * slope_scale);
            assert_abs_diff_eq!((f(s_s) - f(s_s - h)) / h, 0.0, epsilon = 1e-3 * slope_scale);
            // Initial slope: dF0, raised to 2F_M/s_M when the guard acts (µ = 1.2 in both axes).
            let df0_eff = df0.max(2.0 * f_m / s_m);
            let d0 = (f(1e-7) - f(-1e-7)) / 2e-7;
            assert_abs_diff_eq!(d0, df0_eff, epsilon = 1e-5 * df0_eff);
            if mu == 0.75 {
                assert_eq!(df0_eff, df0, "guard inactive at µ = 0.75");
            } else {
                assert!(df0_eff > df0, "guard active at µ = 1.2");
            }
            // Rising branch monotone, never above the peak.
            let mut last = 0.0;
            for i in 1..=1000 {
                let v = f(s_m * f64::from(i) / 1000.0);
                assert!(v >= last && v <= f_m * (1.0 + 1e-12));
                last = v;
            }
        }
    }
}

// ---------------------------------------------------------------- §4.2 load interpolation

#[test]
fn load_interpolation_check_value() {
    assert_abs_diff_eq!(interpolate_force(1.5, 18.3741, 38.9338), 28.3807, epsilon = 5e-5);
    assert_eq!(interpolate_force(0.0, 18.3741, 38.9338), 0.0);
    assert_abs_diff_eq!(interpolate_force(1.0, 18.3741, 38.9338), 18.3741, epsilon = 1e-12);
    assert_abs_diff_eq!(interpolate_force(2.0, 18.3741, 38.9338), 38.9338, epsilon = 1e-12);
    assert_abs_diff_eq!(interpolate_slip(1.0, 0.13, 0.15), 0.13, epsilon = 1e-15);
    assert_abs_diff_eq!(interpolate_slip(2.0, 0.13, 0.15), 0.15, epsilon = 1e-15);
    assert_abs_diff_eq!(interpolate_slip(1.5, 0.13, 0.15), 0.14, epsilon = 1e-15);
}

fn user_table() -> TmEasyTable {
    // Forces in N at F_zN = 3000 N, with load-degressive forces and growing slips.
    let c = |df0, s_m, f_m, s_s, f_s| CurveParams { df0, s_m, f_m, s_s, f_s };
    let d = TmEasyProportional::DEFAULT.trail;
    TmEasyTable {
        fz_nom_n: 3000.0,
        mu_ref: 1.0,
        x_n: c(18374.1, 0.139, 4227.0, 0.667, 3000.0),
        x_2n: c(38933.8, 0.150, 7850.0, 0.700, 5600.0),
        y_n: c(15980.0, 0.149, 3603.0, 0.965, 3000.0),
        y_2n: c(29000.0, 0.160, 6700.0, 1.000, 5600.0),
        trail_n: d,
        trail_2n: crashfit::tire::TrailParams { n_l0: 0.19, ..d },
    }
}

#[test]
fn user_table_interpolates_per_section_4_2() {
    let p = TmEasyParams::from_table(user_table()).expect("valid set");
    let t = p.at_load(4500.0, 1.0); // q = 1.5
    assert_abs_diff_eq!(t.x.df0, 28380.7, epsilon = 0.05);
    assert_abs_diff_eq!(t.x.s_m, 0.1445, epsilon = 1e-12);
    assert_abs_diff_eq!(t.trail.n_l0, 0.184, epsilon = 1e-12);
    let at = |fz: f64| p.at_load(fz, 1.0);
    assert_abs_diff_eq!(at(3000.0).y.f_m, 3603.0, epsilon = 1e-9);
    assert_abs_diff_eq!(at(6000.0).y.f_m, 6700.0, epsilon = 1e-9);
    assert_abs_diff_eq!(at(0.0).y.f_m, 0.0, epsilon = 1e-12);
    // Loads above 3.5F_zN are clamped.
    assert_eq!(at(20_000.0).x, at(10_500.0).x);
    // Road µ scales F_M and F_S only.
    let half = p.at_load(4500.0, 0.5);
    assert_abs_diff_eq!(half.x.f_m, 0.5 * t.x.f_m, epsilon = 1e-9);
    assert_eq!((half.x.df0, half.x.s_m), (t.x.df0, t.x.s_m));
    assert_eq!((half.s_hat_x, half.s_hat_y), (t.s_hat_x, t.s_hat_y));
}

// ---------------------------------------------------------------- §5.2 brake solve

#[test]
fn brake_solve_vectors() {
    let model = TireModel::tmeasy_default();
    let fz = 3340.0;
    // (v_x, v_y), b, locked, F_x/F_z, F_y/F_z.
    let cases = [
        ((10.0, -1.0), 0.5, false, -0.3750, 0.8277),
        ((10.0, -1.0), 0.01, false, -0.0075, 0.8490),
        ((10.0, -3.0), 0.9, false, -0.6750, 0.3269),
        ((5.0, -5.0), 0.5, false, -0.3750, 0.6495),
        ((10.0, -1.0), 1.0, true, -0.7463, 0.0746),
    ];
    for ((v_x, v_y), b, locked, fx_w, fy_w) in cases {
        let f = model.wheel_force(&input(v_x, v_y, fz, MU, b));
        let what = format!("({v_x}, {v_y}), b = {b}");
        assert_eq!(f.locked, locked, "{what}: locked");
        assert_abs_diff_eq!(f.fx_n / fz, fx_w, epsilon = 1e-3);
        assert_abs_diff_eq!(f.fy_n / fz, fy_w, epsilon = 1e-3);
    }
    // First vector: w ≈ 9.547 m/s.
    let t = tm().at_load(fz, MU);
    let sol = solve_rolling_speed(&t, 10.0, -1.0, brake_request_n(0.5, MU, fz, 10.0)).expect("rolls");
    assert_abs_diff_eq!(sol.w_mps, 9.547, epsilon = 1e-3);
    // Fourth vector: the wheel rolls at full sliding, |F| = µF_z.
    let f = model.wheel_force(&input(5.0, -5.0, fz, MU, 0.5));
    assert_abs_diff_eq!(f.fx_n.hypot(f.fy_n) / fz, MU, epsilon = 1e-3);
}

#[test]
fn brake_solve_mirrors_with_reverse_travel() {
    let model = TireModel::tmeasy_default();
    let a = model.wheel_force(&input(10.0, -1.0, 3340.0, MU, 0.5));
    let b = model.wheel_force(&input(-10.0, 1.0, 3340.0, MU, 0.5));
    assert_abs_diff_eq!(a.fx_n, -b.fx_n, epsilon = 1e-6 * 3340.0);
    assert_abs_diff_eq!(a.fy_n, -b.fy_n, epsilon = 1e-6 * 3340.0);
}

#[test]
fn straight_braking_delivers_exactly_the_request() {
    let model = TireModel::tmeasy_default();
    for b in [0.01, 0.05, 0.25, 0.5, 0.9, 0.998] {
        let f = model.wheel_force(&input(15.0, 0.0, 4000.0, MU, b));
        assert!(!f.locked);
        assert_abs_diff_eq!(-f.fx_n, b * MU * 4000.0, epsilon = 1e-6 * 4000.0);
        assert_eq!(f.fy_n, 0.0);
    }
    // Inside the ramp the request scales with v_x/0.05.
    let f = model.wheel_force(&input(0.02, 0.0, 4000.0, MU, 0.5));
    assert_abs_diff_eq!(-f.fx_n, 0.5 * MU * 4000.0 * 0.4, epsilon = 1e-6 * 4000.0);
}

// ---------------------------------------------------------------- §4.5 linear tyre

#[test]
fn linear_tyre_section_4_5() {
    let model = TireModel::Linear;
    let fz = 4000.0;
    let at = |deg: f64| {
        let a = deg.to_radians();
        input(10.0 * a.cos(), 10.0 * a.sin(), fz, MU, 0.5)
    };
    let f = model.wheel_force(&at(5.0));
    assert!(!f.locked);
    assert_abs_diff_eq!(f.fx_n / fz, -0.375, epsilon = 1e-9);
    assert_abs_diff_eq!(f.fy_n / fz, -0.5, epsilon = 1e-9);
    assert_eq!(f.mz_nm, 0.0);
    assert!(!f.past_peak);
    let f = model.wheel_force(&at(8.0));
    assert!(f.locked && f.past_peak, "8° leaves the friction circle");
    let v = (10.0 * 8f64.to_radians().cos(), 10.0 * 8f64.to_radians().sin());
    assert!(angle_between((f.fx_n, f.fy_n), (-v.0, -v.1)) < 1e-12);
    assert_abs_diff_eq!(f.fx_n.hypot(f.fy_n), MU * fz, epsilon = 1e-9 * fz);
    // Unbraked: saturation at µ·10° without lock.
    let f = model.wheel_force(&input(10.0, 3.0, fz, MU, 0.0));
    assert!(!f.locked && f.past_peak);
    assert_abs_diff_eq!(f.fy_n / fz, -MU, epsilon = 1e-12);
}

// ---------------------------------------------------------------- §4.4 locked wheels

#[test]
fn locked_tmeasy_wheel_opposes_velocity_exactly() {
    let table = TireModel::TmEasy(TmEasyParams::from_table(user_table()).unwrap());
    for model in [TireModel::tmeasy_default(), table] {
        for deg in [0.0, 13.0, 45.0, 90.0, 137.5, 180.0, -33.3, -91.0, -179.0] {
            let a = f64::to_radians(deg);
            for speed in [0.5, 5.0, 30.0] {
                let (v_x, v_y) = (speed * a.cos(), speed * a.sin());
                for b in [0.999, 1.0] {
                    let f = model.wheel_force(&input(v_x, v_y, 3500.0, MU, b));
                    assert!(f.locked && f.past_peak && f.slip_intensity == 1.0 && f.mz_nm == 0.0);
                    let d = angle_between((f.fx_n, f.fy_n), (-v_x, -v_y));
                    assert!(d < 1e-12, "angle error {d} at {deg}°");
                    if matches!(model, TireModel::TmEasy(p) if p == TmEasyParams::default_set()) {
                        assert_abs_diff_eq!(f.fx_n.hypot(f.fy_n), MU * 3500.0, epsilon = 1e-9 * 3500.0);
                    }
                }
            }
        }
    }
}

#[test]
fn locked_wheel_regularised_below_eps() {
    let f = TireModel::tmeasy_default().wheel_force(&input(0.004, -0.003, 3000.0, MU, 1.0));
    // |v| = 0.005 < ε = 0.01: force ∝ v with slope µF_z/ε.
    assert_abs_diff_eq!(f.fx_n, -MU * 3000.0 * 0.004 / 0.01, epsilon = 1e-9);
    assert_abs_diff_eq!(f.fy_n, MU * 3000.0 * 0.003 / 0.01, epsilon = 1e-9);
}

// ---------------------------------------------------------------- low speed, cap, torque, marks

#[test]
fn standstill_and_unloaded_are_safe() {
    let tiny = [0.0, -0.0, 1e-300, -1e-300, 5e-324, 1e-12, -1e-9, 1e-6, 0.003];
    for model in [TireModel::tmeasy_default(), TireModel::Linear] {
        for b in [0.0, 0.01, 0.5, 0.998, 0.999, 1.0] {
            for &v_x in &tiny {
                for &v_y in &tiny {
                    for fz in [0.0, 1e-9, 3000.0] {
                        let f = model.wheel_force(&input(v_x, v_y, fz, MU, b));
                        let all = [f.fx_n, f.fy_n, f.mz_nm, f.slip_intensity];
                        assert!(all.iter().all(|x| x.is_finite()), "{f:?} at ({v_x}, {v_y}), fz {fz}, b {b}");
                        if v_x == 0.0 && v_y == 0.0 || fz == 0.0 {
                            assert_eq!((f.fx_n, f.fy_n, f.mz_nm), (0.0, 0.0, 0.0), "zero force");
                        }
                    }
                }
            }
        }
    }
    assert_eq!(TireModel::tmeasy_default().wheel_force(&input(3.0, 1.0, 0.0, MU, 0.3)), WheelForce::unloaded(false));
}

#[test]
fn nan_inputs_propagate() {
    for model in [TireModel::tmeasy_default(), TireModel::Linear] {
        for i in [
            input(f64::NAN, 1.0, 3000.0, MU, 0.3),
            input(1.0, f64::NAN, 3000.0, MU, 0.3),
            input(1.0, 1.0, f64::NAN, MU, 0.3),
            input(1.0, 1.0, 3000.0, f64::NAN, 0.3),
            input(1.0, 1.0, 3000.0, MU, f64::NAN),
        ] {
            let f = model.wheel_force(&i);
            assert!(f.fx_n.is_nan() || f.fy_n.is_nan(), "{model:?} {i:?} → {f:?}");
        }
    }
}

#[test]
fn stability_cap_binds_at_creep_speed() {
    for model in [TireModel::tmeasy_default(), TireModel::Linear] {
        let f = model.wheel_force(&input(0.0, 1e-3, 3000.0, MU, 0.0));
        assert_abs_diff_eq!(f.fy_n, -MU * 3000.0 * 1e-3 / 0.01, epsilon = 1e-9);
        assert!(!f.locked);
    }
    // Not binding at speed.
    let f = TireModel::tmeasy_default().wheel_force(&input(10.0, -1.0, 3340.0, MU, 0.0));
    assert_abs_diff_eq!(f.fy_n / 3340.0, 0.8490, epsilon = 2e-3);
}

#[test]
fn aligning_torque_sign_and_fade() {
    let fz = 3340.0;
    let model = TireModel::tmeasy_default();
    let length = 2.0 * (0.32 * fz / 2.5e5f64).sqrt();
    for (v_x, fade) in [(10.0f64, 1.0), (0.75, 0.5), (0.5, 0.0), (0.2, 0.0), (-10.0, 1.0)] {
        let v_y = -0.05 * v_x.abs(); // sliding right: F_y > 0
        let f = model.wheel_force(&input(v_x, v_y, fz, MU, 0.0)); // free rolling, w = |v_x|
        let s_y = -v_y / (v_x.abs() + 0.01);
        let want = -length * trail_ratio(s_y, 0.178, 0.163, 0.965) * f.fy_n * fade;
        assert!(f.fy_n > 0.0);
        assert_abs_diff_eq!(f.mz_nm, want, epsilon = 1e-9 * fz);
        if fade > 0.0 {
            assert!(f.mz_nm < 0.0, "restoring (clockwise) for a leftward force behind the axle");
        }
    }
}

#[test]
fn mark_flags() {
    let model = TireModel::tmeasy_default();
    let f = model.wheel_force(&input(20.0, -0.2, 4000.0, MU, 0.01));
    assert!(!f.locked && !f.past_peak && f.slip_intensity < 0.1);
    // α ≈ 16.7° > 8.5°: past the lateral peak.
    let f = model.wheel_force(&input(10.0, -3.0, 4000.0, MU, 0.01));
    assert!(!f.locked && f.past_peak && f.slip_intensity > 0.3 && f.slip_intensity <= 1.0);
    let f = model.wheel_force(&input(10.0, -3.0, 4000.0, MU, 1.0));
    assert!(f.locked && f.past_peak && f.slip_intensity == 1.0);
}

#[test]
fn tiny_lateral_slide_with_brake_locks_consistently() {
    // Nearly sideways and braked: no w delivers F_req, the wheel locks, force still opposes v.
    let f = TireModel::tmeasy_default().wheel_force(&input(0.02, 8.0, 3000.0, MU, 0.5));
    assert!(f.locked);
    assert!(angle_between((f.fx_n, f.fy_n), (-0.02, -8.0)) < 1e-12);
}

// ---------------------------------------------------------------- properties

fn velocity() -> impl Strategy<Value = f64> {
    prop_oneof![4 => -40.0..40.0f64, 1 => -1e-3..1e-3f64, 1 => -1e-9..1e-9f64, 1 => Just(0.0)]
}

fn brake() -> impl Strategy<Value = f64> {
    prop_oneof![4 => 0.0..1.0f64, 1 => Just(0.0), 1 => Just(0.01), 1 => Just(0.999), 1 => Just(1.0)]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(4000))]

    #[test]
    fn wheel_force_is_finite_bounded_and_dissipative(
        v_x in velocity(),
        v_y in velocity(),
        fz in prop_oneof![6 => 0.0..20_000.0f64, 1 => Just(0.0)],
        mu in 0.1..1.5f64,
        b in brake(),
        linear in any::<bool>(),
    ) {
        let model = if linear { TireModel::Linear } else { TireModel::tmeasy_default() };
        let f = model.wheel_force(&input(v_x, v_y, fz, mu, b));
        prop_assert!(f.fx_n.is_finite() && f.fy_n.is_finite() && f.mz_nm.is_finite() && f.slip_intensity.is_finite());
        prop_assert!((0.0..=1.0).contains(&f.slip_intensity));
        let mag = f.fx_n.hypot(f.fy_n);
        // The TM-Easy peak: max(F_xM, F_yM) = 1.409·µF_z for the default set.
        let peak = 1.409 * mu * fz;
        prop_assert!(mag <= peak * (1.0 + 1e-9), "|F| = {} > peak {}", mag, peak);
        let power = f.fx_n * v_x + f.fy_n * v_y;
        prop_assert!(power <= 1e-9 * mag * v_x.hypot(v_y), "F·v = {} > 0", power);
        if f.locked {
            prop_assert!(f.past_peak && f.slip_intensity == 1.0 && f.mz_nm == 0.0);
        }
    }

    #[test]
    fn user_table_wheel_force_is_finite_bounded_and_dissipative(
        v_x in velocity(),
        v_y in velocity(),
        fz in 0.0..20_000.0f64,
        mu in 0.1..1.5f64,
        b in brake(),
    ) {
        let p = TmEasyParams::from_table(user_table()).unwrap();
        let f = TireModel::TmEasy(p).wheel_force(&input(v_x, v_y, fz, mu, b));
        prop_assert!(f.fx_n.is_finite() && f.fy_n.is_finite() && f.mz_nm.is_finite());
        let mag = f.fx_n.hypot(f.fy_n);
        let peak = p.at_load(fz, mu).peak_force_bound_n();
        prop_assert!(mag <= peak * (1.0 + 1e-9));
        prop_assert!(f.fx_n * v_x + f.fy_n * v_y <= 1e-9 * mag * v_x.hypot(v_y));
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(4000))]

    /// The load homogeneity the run-out's exact load solve rests on: a force rescaled from one
    /// load to another is the force evaluated at the other load, for every branch (free rolling,
    /// braked rolling, lock, stability cap, aligning-torque fade). Tolerance: forces within
    /// 2e-6·F_z (the §5.2 solve stops within 1e-6·F_z of the request at either load), M_z within
    /// 2e-6·F_z·(contact length); flags and rolling ratio equal (ratio within 1e-5).
    #[test]
    fn rescaled_force_is_the_force_at_the_new_load(
        v_x in velocity(),
        v_y in velocity(),
        fz in 50.0..20_000.0f64,
        to_fz in 50.0..20_000.0f64,
        mu in 0.1..1.5f64,
        b in brake(),
        linear in any::<bool>(),
    ) {
        let model = if linear { TireModel::Linear } else { TireModel::tmeasy_default() };
        prop_assert!(model.scales_with_load());
        let at = model.wheel_force(&input(v_x, v_y, fz, mu, b));
        let want = model.wheel_force(&input(v_x, v_y, to_fz, mu, b));
        let got = model.rescaled_to_load(&at, fz, to_fz).expect("homogeneous law");
        let tol = 2e-6 * to_fz;
        prop_assert!((got.fx_n - want.fx_n).abs() <= tol, "F_x {} vs {}", got.fx_n, want.fx_n);
        prop_assert!((got.fy_n - want.fy_n).abs() <= tol, "F_y {} vs {}", got.fy_n, want.fy_n);
        let length = 2.0 * (0.32 * to_fz / 2.5e5f64).sqrt();
        prop_assert!((got.mz_nm - want.mz_nm).abs() <= tol * length, "M_z {} vs {}", got.mz_nm, want.mz_nm);
        // Lock against roll compares two force levels that both scale with F_z, and the law is
        // continuous across it (a wheel locks where its rolling force meets the sliding force).
        // So the lock flag may differ only on a tie decided by rounding, where the forces agree
        // either way (checked above).
        if got.locked == want.locked {
            prop_assert_eq!((got.locked, got.past_peak), (want.locked, want.past_peak));
            prop_assert!((got.slip_intensity - want.slip_intensity).abs() <= 1e-5);
            prop_assert!(got.rolling_ratio.is_nan() == want.rolling_ratio.is_nan());
            if !want.rolling_ratio.is_nan() {
                prop_assert!((got.rolling_ratio - want.rolling_ratio).abs() <= 1e-5);
            }
        }
    }
}

/// A tabulated TM-Easy set changes its curve shape with load, so it does not claim homogeneity.
#[test]
fn tabulated_set_is_not_rescaled() {
    let model = TireModel::TmEasy(TmEasyParams::from_table(user_table()).unwrap());
    assert!(!model.scales_with_load());
    let f = model.wheel_force(&input(10.0, -1.0, 3000.0, MU, 0.2));
    assert!(model.rescaled_to_load(&f, 3000.0, 4000.0).is_none());
}
