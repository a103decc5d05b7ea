//! The deployment files start crashfit with arguments its command line accepts: every
//! `command:`/`args:` list of deploy/compose.yaml and deploy/kubernetes/*.yaml, and the
//! Dockerfile's `CMD`/`HEALTHCHECK`, parse as a crashfit invocation. (Their schemas are checked by
//! `.ci/lint-deploy`; this catches a flag renamed in the code but not in the files.)

use clap::Parser;
use crashfit::cli::Cli;
use std::path::{Path, PathBuf};

/// The JSON-style flow lists that follow `key` on the lines of `text` (the files write every
/// crashfit invocation on one line, which is valid JSON).
fn invocations(text: &str, keys: &[&str]) -> Vec<Vec<String>> {
    text.lines()
        .filter_map(|line| {
            let line = line.trim_start().trim_start_matches("- ");
            let rest = keys.iter().find_map(|k| line.strip_prefix(k))?;
            let list = &rest[rest.find('[')?..=rest.rfind(']')?];
            Some(serde_json::from_str::<Vec<String>>(list).unwrap_or_else(|e| panic!("{line}: {e}")))
        })
        .collect()
}

fn files() -> Vec<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = vec![root.join("deploy/compose.yaml"), root.join("Dockerfile")];
    let mut k8s: Vec<PathBuf> = std::fs::read_dir(root.join("deploy/kubernetes"))
        .expect("deploy/kubernetes")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "yaml"))
        .collect();
    k8s.sort();
    files.extend(k8s);
    files
}

#[test]
fn every_crashfit_invocation_in_the_deployment_files_parses() {
    let mut checked = Vec::new();
    for path in files() {
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        for mut args in invocations(&text, &["command:", "args:", "CMD", "HEALTHCHECK"]) {
            // The Dockerfile's health check names the binary; the others are its arguments.
            if args.first().is_some_and(|a| a == "crashfit") {
                args.remove(0);
            }
            // The database URL comes from the environment the file gives the process.
            let from_env = text.contains("CRASHFIT_DATABASE_URL") && !args.iter().any(|a| a == "--database-url");
            let env_url = from_env.then(|| "--database-url=postgres://crashfit@db.invalid/crashfit".to_string());
            let argv = std::iter::once("crashfit".to_string()).chain(args.iter().cloned()).chain(env_url);
            if let Err(e) = Cli::try_parse_from(argv) {
                panic!("{}: `crashfit {}` does not parse:\n{e}", path.display(), args.join(" "));
            }
            checked.push(args[0].clone());
        }
    }
    // The files run an API instance, a worker and the health check; none went unread.
    for sub in ["serve", "worker", "healthcheck"] {
        assert!(checked.iter().any(|s| s == sub), "no `crashfit {sub}` found in the deployment files: {checked:?}");
    }
}
