//! crashfit's integration tests: one binary, one module per area.

mod analysis;
mod case;
mod cli;
mod cluster;
mod collision;
mod common;
mod deploy;
mod evidence;
mod fit;
mod fuzz;
mod obstacle;
mod pipeline;
mod recovery;
mod reliability;
mod runout;
mod secondary;
mod service;
mod service_studies;
mod service_uncertainty;
mod store;
mod study;
mod tire;
mod uncertainty;
mod web;
