//! The monitor process: subscribes to the world and the agents, feeds the pure aggregate
//! (`nodswarm-monitor-core`), publishes statistics as JSON and writes the run's files
//! (`shell`).

pub mod shell;
