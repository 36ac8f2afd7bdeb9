//! The monitor: a pure aggregation of the world's snapshots, events and the agents'
//! telemetry (`aggregate`), and a Zenoh shell that feeds it, publishes statistics as JSON
//! and writes the run's files (`shell`).

pub mod aggregate;
pub mod shell;

pub use aggregate::{Aggregator, Stats, Summary};
