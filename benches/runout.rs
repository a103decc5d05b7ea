//! Run-out speed: µs per run-out and integration steps per second (Throughput = steps), with the
//! default fixed-step RK4 and with the adaptive integrator at its default tolerance and at the fit
//! search's.
//!
//! `cargo bench --bench runout`

use criterion::{criterion_group, criterion_main, Criterion, Throughput};

use crashfit::case::{parse_case, Case, DEFAULT_ADAPTIVE_TOLERANCE_M};
use crashfit::motion::{simulate_runout, Integrator, RunoutBuffers};

/// The integrators benchmarked: label and run-out integrator.
const INTEGRATORS: [(&str, Integrator); 3] = [
    ("rk4", Integrator::Rk4),
    ("adaptive_1e-5", Integrator::Adaptive { tolerance_m: DEFAULT_ADAPTIVE_TOLERANCE_M }),
    ("adaptive_1e-4", Integrator::Adaptive { tolerance_m: crashfit::fit::SEARCH_TOLERANCE_M }),
];

fn load(name: &str) -> Case {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures").join(name);
    let text = std::fs::read_to_string(path).expect("fixture");
    Case::try_from(parse_case(&text).expect("parse")).expect("valid")
}

fn runouts(c: &mut Criterion) {
    let mut group = c.benchmark_group("runout");
    for name in ["spin_check.json", "spin_check_cg_height.json", "braked_steered.json"] {
        for (label, integrator) in INTEGRATORS {
            let mut case = load(name);
            case.settings.integrator = integrator;
            let m = &case.motions[0];
            let mut buffers = RunoutBuffers::default();
            let steps = simulate_runout(&m.model, case.friction, &m.state, &m.controls, &case.settings, &mut buffers)
                .expect("run")
                .steps;
            group.throughput(Throughput::Elements(steps));
            group.bench_function(format!("{}/{label}", name.trim_end_matches(".json")), |b| {
                b.iter(|| {
                    simulate_runout(&m.model, case.friction, &m.state, &m.controls, &case.settings, &mut buffers)
                        .expect("run")
                })
            });
        }
    }
    group.finish();
}

fn full_case(c: &mut Criterion) {
    // Collision + both run-outs to rest, as one fit evaluation costs.
    let mut group = c.benchmark_group("case");
    for name in ["flagship.json", "flagship_no_steering.json"] {
        for (label, integrator) in INTEGRATORS {
            let mut case = load(name);
            case.settings.integrator = integrator;
            group.bench_function(format!("{}/{label}", name.trim_end_matches(".json")), |b| {
                b.iter(|| crashfit::case::simulate_case(&case).expect("run"))
            });
        }
    }
    group.finish();
}

criterion_group!(benches, runouts, full_case);
criterion_main!(benches);
