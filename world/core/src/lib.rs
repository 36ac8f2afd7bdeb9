//! The world as a pure function of its state: the scenario and its validation
//! (`scenario`), trash, kinematics, pickups and accounting (`world`), and the
//! collision-avoidance filter (`safety`) over a shared neighbour grid (`grid`). No clock,
//! no I/O, no RNG it was not handed, no thread of its own (rayon's data parallelism, with
//! results independent of the thread count): the crate depends on neither zenoh nor
//! tokio, and `.ci/run` checks that it stays so. The world process (`nodswarm-world-bus`)
//! and the one-process reference (`sim`) drive it.

pub mod grid;
pub mod links;
pub mod safety;
pub mod scenario;
pub mod world;

pub use crate::scenario::{Scenario, ScenarioError};
pub use crate::world::{Claimant, CommandRejection, JoinRefusal, World};
