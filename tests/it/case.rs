//! Two-vehicle cases: the collision feeding both run-outs, warnings, and input errors.

use crashfit::case::{parse_case, Case, CaseSpec};
use crashfit::collision::Regime;

use crate::common::{fixture_spec, fixture_text, run};

#[test]
fn flagship_impulse_matches_the_regression_values() {
    // physics.md §10.2 (KS, e = 0.1, µ = 0.6), tolerance 1e-3 relative.
    let r = run(fixture_spec("flagship.json"));
    let c = r.collision.as_ref().expect("collision block");
    let close = |got: f64, want: f64| (got - want).abs() <= 1e-3 * want.abs();
    assert_eq!(c.regime, Regime::Sliding);
    assert!(close(c.impulse_ns[0], 13683.45) && close(c.impulse_ns[1], -8210.07), "{:?}", c.impulse_ns);
    assert!(close(c.required_impulse_ratio.unwrap(), -0.9640));
    assert!(close(c.critical_impulse_ratio.unwrap(), -0.8747));
    assert!(close(c.energy_loss_j, 257_212.0));
    assert!(close(c.vehicles[1].yaw_rate_dps, 344.5));
    let e250 = &r.vehicles[1];
    assert!(close(e250.kinetic_energy_j.translational, 115_301.0));
    assert!(close(e250.kinetic_energy_j.rotational, 119_292.0));
    // The run-outs start from the post-impact state: the E250's peak yaw rate is its post-impact one.
    assert!(close(e250.peak_yaw_rate_dps, 344.5));
    assert!(r.warnings.is_empty(), "{:?}", r.warnings);
}

#[test]
fn flagship_run_outs_have_the_papers_character() {
    // physics.md §10.2 protocol 1: the E250 spins several hundred degrees CCW from over 300 °/s with a
    // rotational share near one half; the Expedition rotates CCW and travels much farther.
    let r = run(fixture_spec("flagship.json"));
    let (exp, van) = (&r.vehicles[0], &r.vehicles[1]);
    assert!(exp.rest_reached && van.rest_reached);
    assert!(van.rotation_deg > 200.0, "E250 rotation {}", van.rotation_deg);
    assert!(van.peak_yaw_rate_dps > 300.0);
    assert!((van.kinetic_energy_j.rotational_share - 0.5).abs() < 0.1);
    assert!(exp.rotation_deg > 0.0 && exp.travel_m > 1.5 * van.travel_m);
}

#[test]
fn removing_the_steering_changes_the_e250_run_out() {
    // The paper's ablation (PC-Crash: +43° of rotation without the steering). Here the steer input
    // must reach the model and move the E250's rest pose; the size of the effect is reported.
    let with = run(fixture_spec("flagship.json"));
    let without = run(fixture_spec("flagship_no_steering.json"));
    let (a, b) = (&with.vehicles[1], &without.vehicles[1]);
    let d_rot = b.rotation_deg - a.rotation_deg;
    let d_pos = (b.rest.position_m[0] - a.rest.position_m[0]).hypot(b.rest.position_m[1] - a.rest.position_m[1]);
    println!(
        "ablation: E250 rotation {:.1}° with steering, {:.1}° without ({d_rot:+.1}°); rest moves {d_pos:.2} m",
        a.rotation_deg, b.rotation_deg
    );
    assert!(d_pos > 0.1 || d_rot.abs() > 1.0, "steering removal moved rest by {d_pos} m and {d_rot}°");
    // Run out independently (secondary impacts off), the Expedition's run-out does not depend on
    // the E250's steering; jointly it could only through a contact, and they never meet again.
    let independent = |name: &str| {
        let mut spec = fixture_spec(name);
        spec.simulation.secondary_impacts = false;
        run(spec)
    };
    assert_eq!(independent("flagship.json").vehicles[0], independent("flagship_no_steering.json").vehicles[0]);
    for r in [&with, &without] {
        assert!(r.impacts.iter().all(|i| i.kind != crashfit::case::ImpactKind::Vehicle));
        let d = (r.vehicles[0].rest.position_m[0] - with.vehicles[0].rest.position_m[0])
            .hypot(r.vehicles[0].rest.position_m[1] - with.vehicles[0].rest.position_m[1]);
        assert!(d < 1e-3, "the Expedition's rest moved {d} m with the E250's steering");
    }
}

#[test]
fn flagship_is_byte_identical_twice() {
    let a = serde_json::to_string(&run(fixture_spec("flagship.json"))).unwrap();
    let b = serde_json::to_string(&run(fixture_spec("flagship.json"))).unwrap();
    assert_eq!(a, b);
}

#[test]
fn swapping_the_vehicles_gives_the_same_outcome() {
    // Vehicle 2 becomes vehicle 1 and the normal flips: every per-vehicle quantity is unchanged.
    let spec = fixture_spec("flagship.json");
    let mut swapped = spec.clone();
    swapped.vehicles.reverse();
    swapped.collision.as_mut().unwrap().normal_deg = Some(180.0);
    let (a, b) = (run(spec), run(swapped));
    let (ca, cb) = (a.collision.unwrap(), b.collision.unwrap());
    assert_eq!(ca.regime, cb.regime);
    assert!((ca.energy_loss_j - cb.energy_loss_j).abs() < 1e-6 * ca.energy_loss_j);
    for i in 0..2 {
        let (x, y) = (&ca.vehicles[i], &cb.vehicles[1 - i]);
        assert_eq!(x.vehicle, y.vehicle);
        assert!((x.speed_mps - y.speed_mps).abs() < 1e-9 && (x.yaw_rate_dps - y.yaw_rate_dps).abs() < 1e-9);
        assert!((x.course_deg - y.course_deg).abs() < 1e-9);
        let (ra, rb) = (&a.vehicles[i], &b.vehicles[1 - i]);
        assert!((ra.rest.position_m[0] - rb.rest.position_m[0]).abs() < 1e-6);
        assert!((ra.rest.heading_deg - rb.rest.heading_deg).abs() < 1e-6);
    }
}

#[test]
fn receding_contact_is_separating_and_says_so() {
    let mut spec = fixture_spec("flagship.json");
    spec.motion[0].at_impact.speed_mps = 0.0;
    spec.motion[1].at_impact.heading_deg = 0.0; // moving away along +x, away from vehicle 1
    let r = run(spec);
    let c = r.collision.unwrap();
    assert_eq!(c.regime, Regime::Separating);
    assert_eq!(c.impulse_ns, [0.0, 0.0]);
    assert!(r.warnings.iter().any(|w| w.starts_with("separating")), "{:?}", r.warnings);
}

#[test]
fn implausible_geometry_raises_warnings() {
    let mut spec = fixture_spec("flagship.json");
    spec.collision.as_mut().unwrap().point_m = [0.0, 6.0];
    let r = run(spec);
    assert!(r.warnings.iter().any(|w| w.starts_with("poi_outside_outline")), "{:?}", r.warnings);

    // A contact plane almost along the relative velocity: a grazing, low-loss impact.
    let mut spec = fixture_spec("flagship.json");
    let v_rel_deg = {
        let r = run(spec.clone());
        let c = r.collision.unwrap();
        c.approach_velocity_mps[1].atan2(c.approach_velocity_mps[0]).to_degrees()
    };
    spec.collision.as_mut().unwrap().normal_deg = Some(v_rel_deg + 87.0);
    let r = run(spec);
    assert!(r.warnings.iter().any(|w| w.starts_with("grazing_normal")), "{:?}", r.warnings);
}

fn problems_of(edit: impl Fn(&mut serde_json::Value)) -> Vec<String> {
    let mut v: serde_json::Value = serde_json::from_str(&fixture_text("flagship.json")).unwrap();
    edit(&mut v);
    match parse_case(&v.to_string()) {
        Err(e) => vec![e.to_string()],
        Ok(spec) => match Case::try_from(spec) {
            Ok(_) => vec![],
            Err(p) => p.0.iter().map(|p| p.to_string()).collect(),
        },
    }
}

#[test]
fn bad_collision_input_names_the_field() {
    type Edit = Box<dyn Fn(&mut serde_json::Value)>;
    let cases: [(&str, Edit); 7] = [
        ("/collision/restitution", Box::new(|v| v["collision"]["restitution"] = 1.5.into())),
        ("/collision/restitution", Box::new(|v| v["collision"]["restitution"] = (-0.1).into())),
        ("/collision/impulse_ratio", Box::new(|v| v["collision"]["impulse_ratio"] = (-0.2).into())),
        ("/motion/1/vehicle", Box::new(|v| v["motion"][1]["vehicle"] = "f150".into())),
        ("/vehicles/1/id", Box::new(|v| v["vehicles"][1]["id"] = "expedition".into())),
        (
            "/collision/normal",
            Box::new(|v| {
                v["collision"].as_object_mut().unwrap().remove("normal_deg");
                v["collision"]["normal"] = serde_json::json!([0.0, 0.0]);
            }),
        ),
        (
            "/collision/impulse_ratio/fraction_of_critical",
            Box::new(|v| {
                v["collision"]["model"] = "brach".into();
                v["collision"]["impulse_ratio"] = serde_json::json!({"fraction_of_critical": 1.2});
            }),
        ),
    ];
    for (pointer, edit) in cases {
        let problems = problems_of(edit);
        assert!(problems.iter().any(|p| p.starts_with(pointer)), "{pointer} not named in {problems:?}");
    }
}

#[test]
fn brach_at_full_critical_leaves_no_tangential_slip() {
    let mut spec: CaseSpec = fixture_spec("flagship.json");
    let c = spec.collision.as_mut().unwrap();
    c.model = crashfit::case::CollisionModelName::Brach;
    c.impulse_ratio = crashfit::case::ImpulseRatioSpec::FractionOfCritical { fraction_of_critical: 1.0 };
    let r = run(spec);
    let c = r.collision.unwrap();
    assert_eq!(c.model, "brach");
    assert!(c.separation_velocity_mps[1].abs() < 1e-9, "{:?}", c.separation_velocity_mps);
    assert!((c.separation_velocity_mps[0] + 0.1 * c.approach_velocity_mps[0]).abs() < 1e-9);
}
