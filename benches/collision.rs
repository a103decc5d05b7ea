//! Benchmark: one collision of the physics.md §10.2 flagship impact (KS, e = 0.1, µ = 0.6,
//! sliding) and its Brach variant at 100 % of critical. Criterion reports ns per collision.

use std::hint::black_box;

use crashfit::collision::{collide, Body, BrachRatio, CollisionModel, Contact};
use crashfit::geom::{body_to_world, unit, Vec2};
use criterion::{criterion_group, criterion_main, Criterion};

/// §10.2: CGs from the body-frame POIs, C = (0, 0), n̂ = (1, 0), 55 and 25 mph.
fn flagship() -> (Body, Body, Contact) {
    let mk = |m: f64, i: f64, heading_deg: f64, poi_body: (f64, f64), mph: f64| {
        let h = f64::to_radians(heading_deg);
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
        Contact { point_m: Vec2::zeros(), normal: Vec2::new(1.0, 0.0) },
    )
}

fn bench(c: &mut Criterion) {
    let (v1, v2, contact) = flagship();
    let ks = CollisionModel::KudlichSlibar { restitution: 0.1, impulse_ratio: 0.6 };
    let brach = CollisionModel::Brach { restitution: 0.1, ratio: BrachRatio::FractionOfCritical(1.0) };
    c.bench_function("collide_flagship_ks", |b| {
        b.iter(|| collide(black_box(&v1), black_box(&v2), black_box(&contact), black_box(&ks)))
    });
    c.bench_function("collide_flagship_brach_critical", |b| {
        b.iter(|| collide(black_box(&v1), black_box(&v2), black_box(&contact), black_box(&brach)))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
