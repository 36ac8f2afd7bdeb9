//! Pure aggregation of the world's states and events and the agents' telemetry into a
//! run's statistics, summary and tables (`aggregate`). No clock, no I/O: the crate depends on
//! neither zenoh nor tokio, and `.ci/run` checks that it stays so. The monitor process
//! (`nodswarm-monitor-bus`) and the one-process reference (`sim`) feed it.

pub mod aggregate;

pub use aggregate::{Aggregator, Stats, Summary};
