//! The world as a pure function of its state: the scenario and its validation
//! (`scenario`), trash, kinematics, pickups and accounting (`world`), and the
//! collision-avoidance filter (`safety`). No clock, no I/O, no RNG it was not handed: the
//! crate depends on neither zenoh nor tokio, and `.ci/run` checks that it stays so. The
//! world process (`nodswarm-world-bus`) and the one-process reference (`sim`) drive it.

pub mod grid;
pub mod safety;
pub mod scenario;
pub mod world;

pub use crate::scenario::{Scenario, ScenarioError};
pub use crate::world::{Claimant, CommandRejection, JoinRefusal, World};
