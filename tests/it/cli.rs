//! The command line: exit codes and error messages that name the field.

use std::process::Command;

use crate::common::{fixture_path, fixture_text};

fn crashfit(args: &[&str], stdin: Option<&str>) -> (i32, String, String) {
    use std::io::Write;
    let mut child = Command::new(env!("CARGO_BIN_EXE_crashfit"))
        .args(args)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn crashfit");
    if let Some(text) = stdin {
        child.stdin.take().unwrap().write_all(text.as_bytes()).unwrap();
    }
    drop(child.stdin.take());
    let out = child.wait_with_output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

#[test]
fn simulate_prints_a_result_and_is_deterministic() {
    let path = fixture_path("spin_check.json");
    let (code, out, err) = crashfit(&["simulate", path.to_str().unwrap()], None);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["format"], "crashfit.result/1");
    assert!(v["vehicles"][0]["travel_m"].as_f64().unwrap() > 9.0);
    let (_, again, _) = crashfit(&["simulate", path.to_str().unwrap()], None);
    assert_eq!(out, again);
}

/// Edit the skid fixture with `edit`, then `check` and `simulate` must both exit 1 naming `pointer`.
fn rejects(edit: impl Fn(&mut serde_json::Value), pointer: &str) {
    let mut v: serde_json::Value = serde_json::from_str(&fixture_text("straight_skid.json")).unwrap();
    edit(&mut v);
    let text = serde_json::to_string(&v).unwrap();
    for cmd in ["check", "simulate"] {
        let (code, out, err) = crashfit(&[cmd, "-"], Some(&text));
        assert_eq!(code, 1, "{cmd} should exit 1 for {pointer}: {out}{err}");
        assert!(out.contains(pointer) || err.contains(pointer), "{cmd}: {pointer} not named in: {out}{err}");
        assert!(!err.contains("panicked"), "{err}");
    }
}

#[test]
fn bad_input_names_the_field() {
    rejects(|v| v["vehicles"][0]["mass_kg"] = (-5.0).into(), "/vehicles/0/mass_kg");
    rejects(|v| v["vehicles"][0]["mass_kg"] = 0.0.into(), "/vehicles/0/mass_kg");
    rejects(|v| v["vehicles"][0]["cg_to_front_axle_m"] = 3.1.into(), "/vehicles/0/cg_to_front_axle_m");
    rejects(|v| v["road"]["friction"] = 0.0.into(), "/road/friction");
    rejects(|v| v["road"]["friction"] = 2.5.into(), "/road/friction");
    rejects(
        |v| v["motion"][0]["after_impact"]["brake_factors"]["rear_left"] = 1.2.into(),
        "/motion/0/after_impact/brake_factors/rear_left",
    );
    rejects(
        |v| v["motion"][0]["after_impact"]["brake_factors"]["front_left"] = (-0.1).into(),
        "/motion/0/after_impact/brake_factors/front_left",
    );
    rejects(
        |v| {
            v["motion"][0]["after_impact"]["steering_wheel_deg"] =
                serde_json::json!([[0.0, 0.0], [0.5, 10.0], [0.5, 20.0]])
        },
        "/motion/0/after_impact/steering_wheel_deg/2/0",
    );
    rejects(|v| v["vehicles"][0]["colour"] = "red".into(), "/vehicles/0/colour");
    rejects(|v| v["motion"][0]["at_impact"]["speed"] = 3.0.into(), "/motion/0/at_impact/speed");
    rejects(|v| v["motion"][0]["vehicle"] = "nobody".into(), "/motion/0/vehicle");
}

#[test]
fn non_finite_numbers_are_rejected() {
    // JSON has no NaN; an overflowing literal is the way infinity arrives, and it must be refused.
    let text = fixture_text("straight_skid.json").replace("\"mass_kg\": 1361.0", "\"mass_kg\": 1e999");
    for cmd in ["check", "simulate"] {
        let (code, out, err) = crashfit(&[cmd, "-"], Some(&text));
        assert_eq!(code, 1, "{err}");
        // `check` lists its problems on stdout, `simulate` on stderr.
        assert!(format!("{out}{err}").contains("/vehicles/0/mass_kg"), "{out}{err}");
    }
    // Through the library, NaN and infinity are caught by validation.
    let mut spec = crate::common::fixture_spec("straight_skid.json");
    spec.vehicles[0].yaw_inertia_kgm2 = f64::NAN;
    spec.motion[0].at_impact.speed_mps = f64::INFINITY;
    let problems = crashfit::case::Case::try_from(spec).unwrap_err();
    let pointers: Vec<_> = problems.0.iter().map(|p| p.pointer.as_str()).collect();
    assert!(pointers.contains(&"/vehicles/0/yaw_inertia_kgm2"), "{pointers:?}");
    assert!(pointers.contains(&"/motion/0/at_impact/speed_mps"), "{pointers:?}");
}

#[test]
fn check_lists_every_problem() {
    let mut v: serde_json::Value = serde_json::from_str(&fixture_text("straight_skid.json")).unwrap();
    v["vehicles"][0]["mass_kg"] = (-1.0).into();
    v["road"]["friction"] = 3.0.into();
    let (code, out, _) = crashfit(&["check", "-"], Some(&serde_json::to_string(&v).unwrap()));
    assert_eq!(code, 1);
    assert!(out.contains("/vehicles/0/mass_kg") && out.contains("/road/friction"), "{out}");
}

#[test]
fn valid_fixture_checks_clean() {
    let (code, out, err) = crashfit(&["check", fixture_path("braked_steered.json").to_str().unwrap()], None);
    assert_eq!(code, 0, "{out}{err}");
}
