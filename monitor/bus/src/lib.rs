//! The monitor process: subscribes to the world and the agents, feeds the pure aggregate
//! (`nodswarm-monitor-core`), publishes statistics as JSON (`shell`) and writes the run's
//! files and reads their tables back (`outputs`).

pub mod outputs;
pub mod shell;
