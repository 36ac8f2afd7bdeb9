//! The monitor process: subscribes to the world and the agents, feeds the pure aggregate
//! (`nodswarm-monitor-core`), publishes statistics as JSON (`shell`), and writes the run's
//! files through `nodswarm-monitor-files`.

pub mod shell;
