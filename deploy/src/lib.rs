//! The `nodswarm` command: one binary for every role (world, agent, monitor) and the
//! launcher that runs a whole swarm on this machine.

pub mod analyze;
pub mod bench;
pub mod chaos;
pub mod cli;
pub mod declustering;
pub mod experiment;
pub mod launcher;
pub mod plots;
pub mod report;
pub mod roles;
pub mod secure;
pub mod sim;
pub mod zenoh_cfg;

use std::fmt;

/// A bad flag or scenario value: reported on one line, exit code 2.
#[derive(Debug)]
pub struct UsageError(pub String);

impl fmt::Display for UsageError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for UsageError {}
