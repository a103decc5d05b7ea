//! # crashfit
//!
//! Traffic-collision reconstruction: a planar impulse–momentum collision, a four-wheel post-impact
//! run-out to rest, and the fit of both to scene evidence.
//!
//! ## Units, frames and signs
//!
//! - **Units.** SI everywhere inside the crate (m, s, kg, N, J) and **radians** for angles.
//!   JSON carries the unit in every key (`_m`, `_kg`, `_kgm2`, `_s`, `_mps`, `_j`) and angles in
//!   degrees (`_deg`, `_dps`). [`units`] holds the conversions used at the edges.
//! - **World frame.** X east, Y north, Z up. Heading ψ is the angle from +X to the vehicle's
//!   forward axis; headings, yaw rates and every other angle are **counter-clockwise positive**.
//!   Headings are kept unwrapped (a 380° spin ends at ψ₀ + 6.63 rad).
//! - **Vehicle frame (ISO 8855).** Origin at the CG, x forward, y left. A positive road-wheel or
//!   steering-wheel angle turns left.
//! - **Collision.** The contact normal points from vehicle 1 into vehicle 2 and the impulse J acts
//!   on vehicle 2 (vehicle 1 receives −J).
//!
//! ## Cargo features
//!
//! The physics, case, evidence, fit, uncertainty, study and analysis modules are the pure core and build with
//! `--no-default-features` (no async runtime, HTTP, database, terminal or OpenAPI crates).
//!
//! - `openapi`: OpenAPI schemas (`utoipa::ToSchema`) of the documents and results.
//! - `cli`: the `cli` module and the `crashfit` binary (argument parsing, progress bars).
//! - `service`: the HTTP service (`service`) and its job store (`store`); implies `openapi`.
//!
//! `default = ["cli", "service"]`.
//!
//! ## Example: a straight locked-wheel skid
//!
//! ```
//! use crashfit::geom::Vec2;
//! use crashfit::motion::{simulate_runout, BrakeFactors, Controls, InitialState, RunoutBuffers,
//!                        RunoutSettings, SteeringProgramme, VehicleModel};
//! use crashfit::vehicle::VehicleSpec;
//!
//! let car = VehicleModel::new(&VehicleSpec::passenger_car());
//! let start = InitialState { position_m: Vec2::zeros(), heading_rad: 0.0,
//!                            velocity_mps: Vec2::new(8.9408, 0.0), yaw_rate_rps: 0.0 };
//! let controls = Controls { brake_factors: BrakeFactors::LOCKED, steering: SteeringProgramme::default() };
//! let mut buffers = RunoutBuffers::default();
//! let run = simulate_runout(&car, 0.75, &start, &controls, &RunoutSettings::default(), &mut buffers).unwrap();
//! let distance = run.end.position_m.x;
//! // v²/(2µg) = 5.434 m
//! assert!((distance - 5.434).abs() < 0.03);
//! ```

#![warn(missing_docs)]

pub mod analysis;
pub mod case;
#[cfg(feature = "cli")]
pub mod cli;
pub mod collision;
pub mod document;
pub mod evidence;
pub mod fit;
pub mod geom;
pub mod motion;
pub mod pipeline;
#[cfg(feature = "service")]
pub mod service;
#[cfg(feature = "service")]
pub mod store;
pub mod study;
pub mod tire;
pub mod uncertainty;
pub mod units;
pub mod validate;
pub mod vehicle;
