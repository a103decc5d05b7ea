//! Benchmark: one tyre-force evaluation (TM-Easy at several brake factors and slip angles, and the
//! linear tyre), cold and warm-started as the run-out calls it. Criterion reports ns per call;
//! the mean number of combined-slip evaluations per brake solve over the same inputs is printed
//! beside it (a count, not a time).

use std::hint::black_box;

use crashfit::tire::{solve_rolling_speed_warm, wheel::brake_request_n, TireModel, TmEasyParams, WheelInput};
use criterion::{criterion_group, criterion_main, Criterion};

const MU: f64 = 0.75;
const FZ_N: f64 = 3500.0;
/// Inputs per sweep: consecutive inputs differ by 1/1000 of the sweep, as consecutive steps do.
const SWEEP: u32 = 1000;

fn input(v_x: f64, v_y: f64, b: f64, rolling_hint: f64) -> WheelInput {
    WheelInput { v_x_mps: v_x, v_y_mps: v_y, fz_n: FZ_N, friction: MU, brake_factor: b, rolling_hint }
}

/// The i-th input of a sweep: forward speed 12–15 m/s, lateral speed 0..lat·v_x.
fn swept(i: u32, lat: f64) -> (f64, f64) {
    let k = f64::from(i % SWEEP) / f64::from(SWEEP);
    let v_x = 12.0 + 3.0 * k;
    (v_x, -lat * v_x * k)
}

/// Mean combined-slip evaluations of the brake solve over one sweep, and how many inputs lock.
fn solve_cost(b: f64, lat: f64, warm: bool) -> (f64, u32) {
    let t = TmEasyParams::default_set().at_load(FZ_N, MU);
    let (mut evals, mut locked, mut hint) = (0u64, 0u32, f64::NAN);
    for i in 0..SWEEP {
        let (v_x, v_y) = swept(i, lat);
        match solve_rolling_speed_warm(&t, v_x, v_y, brake_request_n(b, MU, FZ_N, v_x), hint) {
            Some(s) => {
                evals += u64::from(s.evaluations);
                hint = if warm { s.w_mps / v_x } else { f64::NAN };
            }
            None => {
                locked += 1;
                hint = if warm { 0.0 } else { f64::NAN };
            }
        }
    }
    (evals as f64 / f64::from(SWEEP - locked).max(1.0), locked)
}

fn bench(c: &mut Criterion) {
    let cases: [(&str, TireModel, f64, f64); 11] = [
        ("tmeasy_locked", TireModel::tmeasy_default(), 1.0, 0.2),
        ("tmeasy_b0_alpha6", TireModel::tmeasy_default(), 0.0, 0.1),
        ("tmeasy_b0.01_alpha6", TireModel::tmeasy_default(), 0.01, 0.1),
        ("tmeasy_b0.01_spin", TireModel::tmeasy_default(), 0.01, 5.0),
        ("tmeasy_b0.05_alpha6", TireModel::tmeasy_default(), 0.05, 0.1),
        ("tmeasy_b0.05_spin", TireModel::tmeasy_default(), 0.05, 5.0),
        ("tmeasy_b0.25_alpha6", TireModel::tmeasy_default(), 0.25, 0.1),
        ("tmeasy_b0.25_spin", TireModel::tmeasy_default(), 0.25, 5.0),
        ("tmeasy_b0.5_alpha6", TireModel::tmeasy_default(), 0.5, 0.1),
        ("tmeasy_b0.5_spin", TireModel::tmeasy_default(), 0.5, 5.0),
        ("linear_b0.01", TireModel::Linear, 0.01, 0.1),
    ];
    let mut group = c.benchmark_group("wheel_force");
    for (name, model, b, lat) in cases {
        let rolls = !matches!(model, TireModel::Linear) && b < 0.999;
        for warm in if rolls { &[false, true][..] } else { &[false][..] } {
            let label = format!("{name}{}", if *warm { "_warm" } else { "" });
            if rolls {
                let (mean, locked) = solve_cost(b, lat, *warm);
                println!("{label}: brake solve {mean:.2} evaluations per call, {locked}/{SWEEP} lock");
            }
            group.bench_function(&label, |bencher| {
                let (mut i, mut hint) = (0u32, f64::NAN);
                bencher.iter(|| {
                    let (v_x, v_y) = swept(i, lat);
                    i = i.wrapping_add(1);
                    let f = black_box(&model).wheel_force(black_box(&input(v_x, v_y, b, hint)));
                    if *warm {
                        hint = f.rolling_ratio;
                    }
                    f
                })
            });
        }
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
