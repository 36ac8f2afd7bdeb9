//! The world: a pure simulation core (`core`, `scenario`) that owns the trash and the
//! robots' positions, and a Zenoh shell (`shell`) that serves observations, collects
//! commands, tracks liveliness and publishes state. The core has no clock, no I/O and no
//! RNG it was not handed.

pub mod core;
pub mod persist;
pub mod safety;
pub mod scenario;
pub mod shell;

pub use crate::core::{CommandRejection, World};
pub use crate::scenario::{Scenario, ScenarioError};
