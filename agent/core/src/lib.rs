//! One robot's decision as a pure function: the coupled opinion model (`model`), its
//! bifurcation analysis on the same functions (`analysis`), and the agent's step from one
//! observation to one command (`decision`). No clock, no I/O, no RNG it was not handed: the
//! crate depends on neither zenoh nor tokio, and `.ci/run` checks that it stays so. The
//! agent process (`nodswarm-agent-bus`) and the one-process reference (`sim`) drive it.

pub mod analysis;
mod common;
pub mod decision;
pub mod model;
pub mod policy;

pub use crate::decision::{AgentCore, Decision};
