//! crashfit's integration tests: one binary, one module per area.

mod case;
mod cli;
mod collision;
mod common;
mod evidence;
mod runout;
mod tire;
