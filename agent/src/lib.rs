//! The robot agent: a pure decision core (`model`, `core`) that turns one observation into
//! one velocity command, and a thin Zenoh shell (`shell`) that feeds it. The core has no
//! clock, no I/O and no RNG it was not handed, so the same code runs in one process with
//! the world (reference runs, analysis) and in an agent process on the bus.

pub mod analysis;
pub mod core;
pub mod model;
pub mod shell;

pub use crate::core::{AgentCore, Decision};
