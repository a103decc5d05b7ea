//! Run-out speed: µs per run-out and integration steps per second (Throughput = steps), with the
//! default fixed-step RK4 and with the adaptive integrator at its default tolerance and at the fit
//! search's; and the posterior's cost per evaluation (Throughput = evaluations) on the paper's
//! fit (c) with friction uncertain, as the sampler drives it.
//!
//! The `obstacle` group runs the straight skid into a wall (RK4 and adaptive), against the same
//! skid with no obstacle, and the flagship with a barrier across the E250's run-out.
//!
//! The `secondary` group runs the flagship cases with secondary impacts on and off.
//!
//! `cargo bench --bench runout` (`-- posterior` for the posterior alone, `-- obstacle` for the
//! obstacle cases, `-- secondary` for the joint run-out's cost)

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

/// Points of the paper's fit (c) posterior (speeds m/s, restitution, impulse ratio, offset m,
/// normal °, steering-wheel °, rise s, friction), spread along its impulse-ratio–normal ridge.
const FIT_C_POINTS: [[f64; 9]; 5] = [
    [23.9826, 11.1133, 0.108137, 0.771357, 0.0301906, 18.7042, -501.023, 0.222567, 0.723853],
    [24.8008, 11.3603, 0.091068, 0.354831, -0.0259369, 0.839408, -370.935, 0.335609, 0.780395],
    [24.3985, 11.2889, 0.0793255, 0.321813, 0.00942121, 0.264816, -456.464, 0.276793, 0.750997],
    [24.7691, 10.9689, 0.0772054, 0.492494, 0.00794893, 10.1824, -369.198, 0.270689, 0.73463],
    [24.9075, 11.276, 0.125593, 0.973092, 0.028516, 25.7152, -391.092, 0.344611, 0.769216],
];

fn posterior(c: &mut Criterion) {
    use crashfit::uncertainty::UncertaintyProblem;
    let problem = UncertaintyProblem::new(load("uncertainty_paper_steering_free.json")).expect("uncertainty case");
    let posterior = problem.posterior();
    let mut group = c.benchmark_group("posterior");
    group.throughput(Throughput::Elements(FIT_C_POINTS.len() as u64));
    // The full density (both run-outs), as at the start and for accepted proposals.
    group.bench_function("fit_c/full", |b| {
        b.iter(|| FIT_C_POINTS.iter().map(|x| posterior.log_density(x)).sum::<f64>())
    });
    // A proposal that a likely draw rejects (threshold 3 above the point's density): the early
    // exit may skip the second run-out.
    let thresholds: Vec<f64> = FIT_C_POINTS.iter().map(|x| posterior.log_density(x) + 3.0).collect();
    group.bench_function("fit_c/rejected", |b| {
        b.iter(|| FIT_C_POINTS.iter().zip(&thresholds).map(|(x, &t)| posterior.log_density_above(x, t)).sum::<f64>())
    });
    group.finish();
}

fn obstacles(c: &mut Criterion) {
    let wall = crashfit::motion::Obstacle {
        shape: crashfit::motion::ObstacleShape::Segment {
            from_m: crashfit::geom::Vec2::new(5.0, -10.0),
            to_m: crashfit::geom::Vec2::new(5.0, 10.0),
        },
        restitution: 0.3,
        impulse_ratio: 0.5,
    };
    let mut group = c.benchmark_group("obstacle");
    for (label, integrator) in INTEGRATORS {
        for (with, obstacles) in [("none", vec![]), ("wall", vec![wall])] {
            let mut case = load("straight_skid.json");
            case.settings.integrator = integrator;
            case.obstacles = obstacles;
            group.bench_function(format!("straight_skid_{with}/{label}"), |b| {
                b.iter(|| crashfit::case::simulate_case(&case).expect("run"))
            });
        }
    }
    // The flagship with a barrier 4 m short of where the E250 (vehicle 1) comes to rest.
    let mut case = load("flagship.json");
    let result = crashfit::case::simulate_case(&case).expect("run");
    let rest = crashfit::geom::Vec2::from(result.vehicles[0].rest.position_m);
    let start = case.motions[0].state.position_m;
    let dir = (rest - start).normalize();
    let at = rest - 4.0 * dir;
    let along = crashfit::geom::perp(dir) * 20.0;
    case.obstacles = vec![crashfit::motion::Obstacle {
        shape: crashfit::motion::ObstacleShape::Segment { from_m: at - along, to_m: at + along },
        ..wall
    }];
    group.bench_function("flagship_barrier/rk4", |b| b.iter(|| crashfit::case::simulate_case(&case).expect("run")));
    group.finish();
}

/// The flagship case's simulation (collision + both run-outs to rest) with secondary impacts on
/// (the joint run-out, physics.md §14) and off (independent run-outs), for each integrator, and
/// the trial alone as a fit evaluation runs it (no wheel paths, no result assembly).
fn secondary(c: &mut Criterion) {
    let mut group = c.benchmark_group("secondary");
    for name in ["flagship.json", "flagship_no_steering.json"] {
        for (label, integrator) in INTEGRATORS {
            for on in [true, false] {
                let mut case = load(name);
                case.settings.integrator = integrator;
                case.settings.secondary_impacts = on;
                let mut buffers = crashfit::pipeline::TrialBuffers::default();
                let trial = crashfit::pipeline::simulate_trial(&case, &case.settings, &mut buffers).expect("run");
                let steps: u64 = trial.runouts.iter().map(|r| r.steps).sum();
                let which = if on { "on" } else { "off" };
                let joint = trial.joint.map_or(String::new(), |j| {
                    format!(
                        ", {} common and {} free steps, separated at {:?} s",
                        j.common_steps, j.free_steps, j.separated_at_s
                    )
                });
                eprintln!(
                    "{name} {label} secondary {which}: {steps} steps, {} secondary impacts{joint}",
                    buffers.vehicle_impacts.len()
                );
                group.bench_function(format!("{}/{label}/{which}", name.trim_end_matches(".json")), |b| {
                    b.iter(|| crashfit::pipeline::simulate_trial(&case, &case.settings, &mut buffers).expect("run"))
                });
                if on {
                    // The joint driver alone from the post-impact states (what `on` runs when the
                    // independent run-outs could have touched).
                    let setup = case.collision.expect("a collision case");
                    let vehicles = std::array::from_fn(|k| crashfit::motion::JointVehicle {
                        model: &case.motions[k].model,
                        initial: trial.starts[k],
                        controls: &case.motions[k].controls,
                    });
                    let mut impacts = Vec::new();
                    group.bench_function(format!("{}/{label}/joint_only", name.trim_end_matches(".json")), |b| {
                        b.iter(|| {
                            crashfit::motion::simulate_joint_runout(
                                vehicles,
                                case.friction,
                                &case.settings,
                                &case.obstacles,
                                &setup.secondary,
                                &mut buffers.runouts,
                                &mut impacts,
                            )
                            .expect("run")
                        })
                    });
                }
            }
        }
    }
    group.finish();
}

criterion_group!(benches, runouts, full_case, posterior, obstacles, secondary);
criterion_main!(benches);
