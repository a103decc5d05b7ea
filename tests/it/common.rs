//! Shared helpers: fixture loading and case building.

use crashfit::case::{parse_case, simulate_case, Case, CaseResult, CaseSpec};

/// Path of a fixture file.
pub fn fixture_path(name: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures").join(name)
}

/// A fixture's text.
/// The file names of every shipped case (`fixtures/*.json`; the study and analysis documents live
/// in sub-folders), sorted, so a new fixture is covered without editing a list.
pub fn case_fixture_names() -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(fixture_path(""))
        .expect("fixtures folder")
        .map(|e| e.expect("fixtures entry").path())
        .filter(|p| p.is_file() && p.extension().is_some_and(|x| x == "json"))
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert!(!names.is_empty(), "no case fixtures found");
    names
}

pub fn fixture_text(name: &str) -> String {
    std::fs::read_to_string(fixture_path(name)).unwrap_or_else(|e| panic!("fixture {name}: {e}"))
}

/// A fixture parsed into a case spec.
pub fn fixture_spec(name: &str) -> CaseSpec {
    parse_case(&fixture_text(name)).unwrap_or_else(|e| panic!("fixture {name}: {e}"))
}

/// Validate and simulate a spec.
pub fn run(spec: CaseSpec) -> CaseResult {
    let case = Case::try_from(spec).unwrap_or_else(|p| panic!("invalid case: {p}"));
    simulate_case(&case).expect("simulation failed")
}
