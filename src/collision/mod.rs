//! Planar impulse–momentum collision of two vehicles (physics.md §2).
//!
//! One instantaneous impulse J acts at the impulse point C; positions and headings do not change.
//! Conventions (§1): SI units, world frame X east / Y north, angles and yaw rates CCW positive.
//! The unit normal n̂ points **from vehicle 1 into vehicle 2**, t̂ = perp(n̂), and **J is the
//! impulse on vehicle 2** (vehicle 1 receives −J), J = J_n n̂ + J_t t̂ with J_n > 0 compressive.
//! The relative contact velocity is V = v_1C − v_2C; the vehicles approach iff V_n = V·n̂ > 0.
//!
//! Models: [`CollisionModel::KudlichSlibar`] (default) and [`CollisionModel::Brach`]. Both follow
//! the robust algorithm of §2.4 and every result is checked against the §2.5 invariants
//! ([`check_invariants`]) before it is returned.
//!
//! ```
//! use crashfit::collision::{collide, Body, CollisionModel, Contact, Regime};
//! use crashfit::geom::Vec2;
//! let body = |m: f64, i: f64, x: f64, vx: f64| Body {
//!     mass_kg: m, yaw_inertia_kgm2: i, position_m: Vec2::new(x, 0.0), heading_rad: 0.0,
//!     velocity_mps: Vec2::new(vx, 0.0), yaw_rate_rps: 0.0,
//! };
//! let contact = Contact { point_m: Vec2::new(2.0, 0.0), normal: Vec2::new(1.0, 0.0) };
//! let model = CollisionModel::KudlichSlibar { restitution: 0.2, impulse_ratio: 0.5 };
//! let out = collide(&body(1500.0, 2500.0, 0.0, 20.0), &body(1000.0, 1600.0, 4.0, 5.0), &contact, &model)?;
//! assert_eq!(out.regime, Regime::Full);
//! assert!((out.vehicles[0].velocity_mps.x - 12.8).abs() < 1e-9);
//! # Ok::<(), crashfit::collision::CollisionError>(())
//! ```

mod brach;
mod kudlich_slibar;
mod outcome;

pub use outcome::{
    check_invariants, ees_split, Body, BrachRatio, CollisionError, CollisionModel, Contact, Ees, EesSplit, Invariant,
    ModelKind, Outcome, Regime, VehicleOutcome, Violations, Warning, Warnings, FAR_POINT_OFFSET_M, INVARIANT_ABS_TOL,
    INVARIANT_REL_TOL,
};

use outcome::{build_outcome, relative_velocity, separating, validate, Impact};

/// Compute the collision of vehicles `v1` and `v2` at `contact` with `model` (§2.4).
///
/// Returns post-impact states and every §2.4 output. V_n ≤ 0 gives [`Regime::Separating`]
/// (J = 0, post = pre). Errors: [`CollisionError::InvalidInput`] (non-finite values, m or I ≤ 0,
/// e ∉ [0, 1], KS µ < 0, Brach fraction ∉ [0, 1], normal not unit),
/// [`CollisionError::Degenerate`] (a denominator ≤ 0) and [`CollisionError::Invalid`] (a §2.5
/// invariant failed, e.g. an energy gain for e > 0.5). Does not allocate.
pub fn collide(v1: &Body, v2: &Body, contact: &Contact, model: &CollisionModel) -> Result<Outcome, CollisionError> {
    let n = validate(v1, v2, contact, model)?;
    let e = model.restitution();
    let kind = model.kind();
    let mut warnings = Warnings::empty();
    if e > 0.5 {
        warnings.insert(Warning::RestitutionAboveHalf);
    }
    let c = contact.point_m;
    let (_, v) = relative_velocity(v1, v2, c);
    let v_n = v.dot(&n);
    if !v_n.is_finite() {
        return Err(CollisionError::Degenerate { what: "V_n (overflow)", value: v_n });
    }
    if v_n <= 0.0 {
        return Ok(separating(v1, v2, c, n, kind, warnings));
    }
    let imp = Impact::new(v1, v2, c, n)?;
    let mut sol = match *model {
        CollisionModel::KudlichSlibar { impulse_ratio, .. } => kudlich_slibar::solve(&imp, e, impulse_ratio)?,
        CollisionModel::Brach { ratio, .. } => brach::solve(&imp, e, ratio)?,
    };
    for w in warnings.iter() {
        sol.warnings.insert(w);
    }
    let out = build_outcome(v1, v2, &imp, e, kind, sol);
    let exact = Contact { point_m: c, normal: n };
    check_invariants(v1, v2, &exact, e, &out).map_err(CollisionError::Invalid)?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::outcome::Solution;
    use super::*;
    use crate::geom::{perp, Vec2};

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

    /// §3.2 synthetic T-bone.
    fn tbone() -> (Body, Body, Contact) {
        (
            body(1500.0, 2500.0, (0.0, 0.0), (15.0, 0.0), 0.0),
            body(1200.0, 1800.0, (2.85, -0.70), (0.0, 5.0), 0.0),
            contact((2.0, 0.3), (1.0, 0.0)),
        )
    }

    /// §3.3 witness W.
    fn witness() -> (Body, Body, Contact) {
        (
            body(1500.0, 1500.0, (-1.5, -2.0), (10.0, 0.0), 2.0),
            body(1200.0, 1200.0, (1.5, 2.0), (0.0, 10.0), 2.0),
            contact((0.0, 0.0), (1.0, 0.0)),
        )
    }

    fn ks(e: f64, mu: f64) -> CollisionModel {
        CollisionModel::KudlichSlibar { restitution: e, impulse_ratio: mu }
    }

    /// |a − b| ≤ rel·|b| (spec value b).
    #[track_caller]
    fn rel(a: f64, b: f64, tol: f64) {
        assert!((a - b).abs() <= tol * b.abs(), "{a} vs spec {b} (rel tol {tol})");
    }

    fn ke(b: &Body, v: Vec2, w: f64) -> f64 {
        0.5 * (b.mass_kg * v.norm_squared() + b.yaw_inertia_kgm2 * w * w)
    }

    /// Outcome of a test-only solution, unchecked.
    fn unchecked(v1: &Body, v2: &Body, c: &Contact, e: f64, f: impl Fn(&Impact) -> Solution) -> Outcome {
        let imp = Impact::new(v1, v2, c.point_m, c.normal).unwrap();
        build_outcome(v1, v2, &imp, e, ModelKind::KudlichSlibar, f(&imp))
    }

    /// Every §2.5 invariant via the shared checker.
    #[track_caller]
    fn assert_invariants(v1: &Body, v2: &Body, c: &Contact, e: f64, out: &Outcome) {
        if let Err(v) = check_invariants(v1, v2, c, e, out) {
            panic!("invariants violated: {v}");
        }
    }

    /// Scalar expansions of §2.2 (test-only), independent of the vector path.
    mod scalar {
        use super::*;

        pub struct S {
            pub d: [(f64, f64); 2], // (d_it, d_in)
            pub w_tt: f64,
            pub w_nn: f64,
            pub w_tn: f64,
            pub det: f64,
            pub v_t: f64,
            pub v_n: f64,
        }

        pub fn setup(v1: &Body, v2: &Body, c: &Contact) -> S {
            let n = c.normal;
            let t = Vec2::new(-n.y, n.x);
            let r1 = c.point_m - v1.position_m;
            let r2 = c.point_m - v2.position_m;
            let (d1t, d1n, d2t, d2n) = (r1.dot(&t), r1.dot(&n), r2.dot(&t), r2.dot(&n));
            let (i1, i2) = (v1.yaw_inertia_kgm2, v2.yaw_inertia_kgm2);
            let k = 1.0 / v1.mass_kg + 1.0 / v2.mass_kg;
            let w_tt = k + d1n * d1n / i1 + d2n * d2n / i2;
            let w_nn = k + d1t * d1t / i1 + d2t * d2t / i2;
            let w_tn = -(d1t * d1n / i1 + d2t * d2n / i2);
            let (w1, w2) = (v1.yaw_rate_rps, v2.yaw_rate_rps);
            let v_t = (v1.velocity_mps.dot(&t) + w1 * d1n) - (v2.velocity_mps.dot(&t) + w2 * d2n);
            let v_n = (v1.velocity_mps.dot(&n) - w1 * d1t) - (v2.velocity_mps.dot(&n) - w2 * d2t);
            S { d: [(d1t, d1n), (d2t, d2n)], w_tt, w_nn, w_tn, det: w_tt * w_nn - w_tn * w_tn, v_t, v_n }
        }

        /// J = M a for a = (a_t, a_n); returns (J_t, J_n).
        pub fn m(s: &S, a_t: f64, a_n: f64) -> (f64, f64) {
            ((s.w_nn * a_t - s.w_tn * a_n) / s.det, (s.w_tt * a_n - s.w_tn * a_t) / s.det)
        }

        fn ratio(s: &S, e: f64, mu: f64) -> (f64, f64) {
            let j_n = (1.0 + e) * s.v_n / (s.w_nn + mu * s.w_tn);
            (mu * j_n, j_n)
        }

        fn vt_post(s: &S, j: (f64, f64)) -> f64 {
            s.v_t - (s.w_tt * j.0 + s.w_tn * j.1)
        }

        pub fn mu0(s: &S, e: f64) -> f64 {
            (s.w_nn * s.v_t - (1.0 + e) * s.w_tn * s.v_n) / ((1.0 + e) * s.w_tt * s.v_n - s.w_tn * s.v_t)
        }

        /// §2.4 in scalars; returns (J_t, J_n).
        pub fn solve(s: &S, model: &CollisionModel) -> (f64, f64) {
            match *model {
                CollisionModel::KudlichSlibar { restitution: e, impulse_ratio: mu } => {
                    let (st, sn) = m(s, s.v_t, s.v_n);
                    if sn > 0.0 && st.abs() <= mu * sn {
                        return ((1.0 + e) * st, (1.0 + e) * sn);
                    }
                    let j = ratio(s, e, mu * s.v_t.signum());
                    if vt_post(s, j) * s.v_t < 0.0 {
                        m(s, s.v_t, (1.0 + e) * s.v_n)
                    } else {
                        j
                    }
                }
                CollisionModel::Brach { restitution: e, ratio: r } => {
                    let mu = match r {
                        BrachRatio::Signed(mu) => mu,
                        BrachRatio::FractionOfCritical(f) => f * mu0(s, e),
                    };
                    ratio(s, e, mu)
                }
            }
        }

        /// Post states with r × J = d_n J_t − d_t J_n.
        pub fn update(v1: &Body, v2: &Body, c: &Contact, s: &S, j: (f64, f64)) -> [(Vec2, f64); 2] {
            let n = c.normal;
            let jw = j.1 * n + j.0 * Vec2::new(-n.y, n.x);
            let rxj = |d: (f64, f64)| d.1 * j.0 - d.0 * j.1;
            [
                (v1.velocity_mps - jw / v1.mass_kg, v1.yaw_rate_rps - rxj(s.d[0]) / v1.yaw_inertia_kgm2),
                (v2.velocity_mps + jw / v2.mass_kg, v2.yaw_rate_rps + rxj(s.d[1]) / v2.yaw_inertia_kgm2),
            ]
        }
    }

    struct SplitMix(u64);
    impl SplitMix {
        fn next(&mut self) -> f64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        }
        fn range(&mut self, a: f64, b: f64) -> f64 {
            a + (b - a) * self.next()
        }
    }

    fn random_case(rng: &mut SplitMix) -> (Body, Body, Contact) {
        let mk = |rng: &mut SplitMix| {
            let m = rng.range(800.0, 2500.0);
            let k = rng.range(1.0, 2.0);
            let x = (rng.range(-2.5, 2.5), rng.range(-2.5, 2.5));
            let v = (rng.range(-25.0, 25.0), rng.range(-25.0, 25.0));
            let mut b = body(m * 1.0, m * k * k, x, v, rng.range(-3.0, 3.0));
            b.heading_rad = rng.range(-3.0, 3.0);
            b
        };
        let (a, b) = (mk(rng), mk(rng));
        let th = rng.range(-3.2, 3.2);
        (a, b, contact((0.0, 0.0), (th.cos(), th.sin())))
    }

    /// §2.2: the scalar expansions agree with the normative vector forms (1e-9 relative).
    #[test]
    fn scalar_expansions_agree_with_vector_forms() {
        let mut rng = SplitMix(42);
        let mut cases = vec![tbone(), witness()];
        cases.extend((0..2000).map(|_| random_case(&mut rng)));
        let mut compared = 0;
        for (v1, v2, c) in cases {
            let e = rng.range(0.0, 0.5);
            let models = [
                ks(e, rng.range(0.0, 1.2)),
                CollisionModel::Brach { restitution: e, ratio: BrachRatio::FractionOfCritical(rng.next()) },
                CollisionModel::Brach { restitution: e, ratio: BrachRatio::Signed(rng.range(-0.5, 0.5)) },
            ];
            let s = scalar::setup(&v1, &v2, &c);
            let (_, vv) = relative_velocity(&v1, &v2, c.point_m);
            let t = perp(c.normal);
            let tol = |x: f64, y: f64, scale: f64| assert!((x - y).abs() <= 1e-9 * scale, "{x} vs {y}");
            let vs = vv.norm();
            tol(vv.dot(&c.normal), s.v_n, vs);
            tol(vv.dot(&t), s.v_t, vs);
            let Ok(imp) = Impact::new(&v1, &v2, c.point_m, c.normal) else { panic!() };
            let ws = s.w_tt + s.w_nn;
            tol(imp.w_tt, s.w_tt, ws);
            tol(imp.w_nn, s.w_nn, ws);
            tol(imp.w_nt, s.w_tn, ws);
            // M applied to an arbitrary vector.
            let (jt, jn) = scalar::m(&s, 1.7, -0.3);
            let jv = imp.m * (1.7 * t - 0.3 * c.normal);
            tol(jv.dot(&t), jt, jv.norm());
            tol(jv.dot(&c.normal), jn, jv.norm());
            if s.v_n <= 0.0 {
                continue;
            }
            for model in models {
                let Ok(out) = collide(&v1, &v2, &c, &model) else { continue };
                assert_invariants(&v1, &v2, &c, e, &out);
                let j = scalar::solve(&s, &model);
                let js = j.0.hypot(j.1);
                tol(out.impulse_tangential_ns, j.0, js);
                tol(out.impulse_normal_ns, j.1, js);
                let post = scalar::update(&v1, &v2, &c, &s, j);
                for (i, b) in [&v1, &v2].into_iter().enumerate() {
                    let o = &out.vehicles[i];
                    let vs = b.velocity_mps.norm() + js / b.mass_kg;
                    tol(o.velocity_mps.x, post[i].0.x, vs);
                    tol(o.velocity_mps.y, post[i].0.y, vs);
                    tol(o.yaw_rate_rps, post[i].1, b.yaw_rate_rps.abs() + 5.0 * js / b.yaw_inertia_kgm2);
                }
                if let Some(mu0) = out.critical_ratio {
                    tol(mu0, scalar::mu0(&s, e), mu0.abs() + 1.0);
                }
                compared += 1;
            }
        }
        assert!(compared > 2000, "only {compared} comparisons");
    }

    /// §3.2 wrong-direction check: forcing µ_s = +0.2 on the sliding row gives the bad
    /// numbers, and the invariant checker flags E_t < 0.
    #[test]
    fn tbone_wrong_friction_direction_is_flagged() {
        let (v1, v2, c) = tbone();
        let out = unchecked(&v1, &v2, &c, 0.1, |imp| kudlich_slibar::sliding_forced(imp, 0.1, 0.2));
        rel(out.impulse_ns.x, 7717.49, 1e-3);
        rel(out.impulse_ns.y, 1543.50, 1e-3);
        rel(out.post_tangential_velocity_mps, -12.197, 1e-3);
        rel(out.sliding_energy_j, -13_271.0, 1e-3);
        rel(out.energy_loss_j, 38_822.0, 1e-3);
        let v = check_invariants(&v1, &v2, &c, 0.1, &out).unwrap_err();
        assert!(v.contains(Invariant::SlidingEnergy), "{v}");
        // The correct rule passes.
        let good = collide(&v1, &v2, &c, &ks(0.1, 0.2)).unwrap();
        assert_eq!(good.regime, Regime::Sliding);
        rel(good.impulse_ns.y, -1613.60, 1e-3);
        assert_invariants(&v1, &v2, &c, 0.1, &good);
    }

    /// §3.3 witness W: the sticking-impulse sign rule gains +370.4 J; the §2.4 rule does not.
    #[test]
    fn witness_sticking_sign_rule_gains_energy() {
        let (v1, v2, c) = witness();
        let out = unchecked(&v1, &v2, &c, 0.1, |imp| kudlich_slibar::sliding_sticking_sign_rule(imp, 0.1, 0.5));
        // W has n̂·MV < 0: the wrong rule's +0.5 is the sign of µ_req, not of t̂·MV alone.
        assert!(out.sticking_normal_ns < 0.0 && out.sticking_tangential_ns < 0.0);
        rel(out.impulse_ns.x, 419.05, 1e-3);
        rel(out.impulse_ns.y, 209.52, 1e-3);
        let t0 = ke(&v1, v1.velocity_mps, v1.yaw_rate_rps) + ke(&v2, v2.velocity_mps, v2.yaw_rate_rps);
        let t1 = ke(&v1, out.vehicles[0].velocity_mps, out.vehicles[0].yaw_rate_rps)
            + ke(&v2, out.vehicles[1].velocity_mps, out.vehicles[1].yaw_rate_rps);
        rel(t1 - t0, 370.4, 1e-3);
        rel(-out.energy_loss_j, 370.4, 1e-3);
        let v = check_invariants(&v1, &v2, &c, 0.1, &out).unwrap_err();
        assert!(v.contains(Invariant::EnergyGain), "{v}");

        let good = collide(&v1, &v2, &c, &ks(0.1, 0.5)).unwrap();
        assert_eq!(good.regime, Regime::Sliding);
        // µ_req = +2.5455 (spec) although n̂·MV < 0, where `required_ratio` is None.
        assert!(good.sticking_normal_ns < 0.0 && good.required_ratio.is_none());
        rel(good.sticking_tangential_ns / good.sticking_normal_ns, 2.5455, 1e-3);
        rel(good.normal_velocity_mps, 2.0, 1e-12);
        rel(good.tangential_velocity_mps, -4.0, 1e-12);
        rel(good.impulse_ns.x, 225.64, 1e-3);
        rel(good.impulse_ns.y, -112.82, 1e-3);
        rel(good.post_tangential_velocity_mps, -2.4346, 1e-3);
        rel(good.energy_loss_j, 566.1, 1e-3);
        assert_invariants(&v1, &v2, &c, 0.1, &good);
    }

    /// The checker flags each §2.5 invariant when the outcome is tampered with.
    #[test]
    fn checker_flags_each_invariant() {
        let (v1, v2, c) = tbone();
        let full = collide(&v1, &v2, &c, &ks(0.1, 0.3)).unwrap();
        assert_eq!(full.regime, Regime::Full);
        let flags = |out: &Outcome, e: f64| check_invariants(&v1, &v2, &c, e, out).err().unwrap_or_default();

        let mut o = full.clone();
        o.vehicles[1].velocity_mps.x += 1e-4;
        assert!(flags(&o, 0.1).contains(Invariant::LinearMomentum));

        let mut o = full.clone();
        o.vehicles[0].yaw_rate_rps += 1e-4;
        let f = flags(&o, 0.1);
        assert!(f.contains(Invariant::AngularMomentum) && f.contains(Invariant::AngularMomentumAboutContact), "{f}");
        assert!(!f.contains(Invariant::LinearMomentum));

        assert!(flags(&full, 0.2).contains(Invariant::NormalRestitution));

        let mut o = full.clone();
        o.regime = Regime::SlidingClamped;
        assert_eq!(flags(&o, 0.1), Violations::only(Invariant::TangentialVelocity));

        // Brach with |µ_B| > |µ0| reverses the slip: a warning for Brach, an invariant for KS.
        let brach = CollisionModel::Brach { restitution: 0.1, ratio: BrachRatio::Signed(-0.6) };
        let b = collide(&v1, &v2, &c, &brach).unwrap();
        assert!(b.warnings.contains(Warning::SlipReversal));
        let mut o = b.clone();
        o.model = ModelKind::KudlichSlibar;
        assert!(flags(&o, 0.1).contains(Invariant::NoSlipReversal));

        let mut o = full.clone();
        o.regime = Regime::Separating;
        assert!(flags(&o, 0.1).contains(Invariant::SeparatingChanged));

        let mut o = full.clone();
        o.vehicles[0].velocity_mps = v1.velocity_mps * 1.001;
        o.vehicles[1].velocity_mps = v2.velocity_mps * 1.001;
        o.vehicles[0].yaw_rate_rps = 0.0;
        o.vehicles[1].yaw_rate_rps = 0.0;
        assert!(flags(&o, 0.1).contains(Invariant::EnergyGain));
        assert_eq!(flags(&full, 0.1), Violations::empty());
    }

    /// Flag sets and serde names.
    #[test]
    fn serde_names() {
        let (v1, v2, c) = tbone();
        let mut o = collide(&v1, &v2, &c, &ks(0.6, 0.0)).unwrap();
        assert_eq!(o.warnings.iter().collect::<Vec<_>>(), vec![Warning::RestitutionAboveHalf]);
        o.warnings.insert(Warning::ClampExceedsMu);
        let js = serde_json::to_value(&o).unwrap();
        assert_eq!(js["regime"], "sliding");
        assert_eq!(js["model"], "kudlich_slibar");
        assert_eq!(js["warnings"], serde_json::json!(["clamp_exceeds_mu", "restitution_above_half"]));
        assert_eq!(js["impulse_ns"].as_array().unwrap().len(), 2);
        for (r, s) in [
            (Regime::Full, "full"),
            (Regime::Sliding, "sliding"),
            (Regime::SlidingClamped, "sliding_clamped"),
            (Regime::Separating, "separating"),
        ] {
            assert_eq!(serde_json::to_value(r).unwrap(), s);
            assert_eq!(serde_json::from_value::<Regime>(s.into()).unwrap(), r);
        }
    }

    /// §2.4 EES: default split (§3.2 row "KS full, e = 0.1"), user splits, crush_only, errors.
    #[test]
    fn ees_splits() {
        let (v1, v2, c) = tbone();
        let o = collide(&v1, &v2, &c, &ks(0.1, 0.3)).unwrap();
        let m = [1500.0, 1200.0];
        let [a, b] = o.ees(m, EesSplit::MassProportional, false).unwrap();
        rel(a.energy_j, 26_478.8, 1e-3);
        rel(a.speed_mps, 5.942, 1e-3);
        rel(b.energy_j, 33_098.5, 1e-3);
        rel(b.speed_mps, 7.427, 1e-3);
        let [a2, b2] = o.ees(m, EesSplit::EnergyRatio(1.0), false).unwrap();
        rel(a2.energy_j, 59_577.3 / 2.0, 1e-3);
        rel(b2.energy_j, 59_577.3 / 2.0, 1e-3);
        let [a3, b3] = o.ees(m, EesSplit::Vehicle1Ees(5.0), false).unwrap();
        rel(a3.energy_j, 0.5 * 1500.0 * 25.0, 1e-12);
        rel(b3.energy_j, 59_577.3 - 18_750.0, 1e-3);
        let [a4, _] = o.ees(m, EesSplit::MassProportional, true).unwrap();
        rel(a4.energy_j, 54_830.8 * 1200.0 / 2700.0, 1e-3);
        // 10 m/s for vehicle 2 needs 60 kJ > E_def.
        assert!(matches!(
            o.ees(m, EesSplit::Vehicle2Ees(10.0), false),
            Err(CollisionError::NegativeEesRemainder { vehicle: 0, .. })
        ));
        assert!(matches!(
            o.ees(m, EesSplit::EnergyRatio(-1.0), false),
            Err(CollisionError::InvalidInput { field: "energy_ratio", .. })
        ));
    }
}
