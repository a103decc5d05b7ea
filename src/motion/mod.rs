//! The post-impact run-out: a planar four-wheel vehicle model integrated from the post-impact
//! state to rest (physics.md §6–§8).
//!
//! [`simulate_runout`] is the inner loop of every fit; [`RunoutResult`] turns its summary and
//! buffers into the per-vehicle block of `crashfit.result/1`.

pub mod controls;
pub mod joint;
pub mod marks;
pub mod model;
pub mod obstacle;
pub mod output;
pub mod runout;
pub mod summary;

pub use controls::{BrakeFactors, Controls, SteeringProgramme};
pub use joint::{simulate_joint_runout, JointReport, JointVehicle, VehicleImpact};
pub use model::VehicleModel;
pub use obstacle::{Obstacle, ObstacleImpact, ObstacleShape, Outline};
pub use output::RunoutResult;
pub use runout::{
    simulate_runout, simulate_runout_with, InitialState, Integrator, ProposedStep, RunoutBuffers, RunoutError,
    RunoutSettings, RunoutStepper, TrajectorySample, WheelPathPoint,
};
pub use summary::{EnergyBalance, RunoutState, RunoutSummary};
