//! The `nodswarm` command: one binary for every role (world, agent, monitor), the launcher
//! that runs a whole swarm on this machine, and the offline commands. This file only
//! declares the modules and dispatches a parsed command to its module; it holds no logic.
//!
//! Imports run one way, never back: `main` -> `dispatch` -> the commands (`launch`,
//! `roles`, `sim`, `campaign`, `analyze`, `bench`, `experiment`, `sweep`, `secure`) ->
//! `config` -> `cli`, `chaos`, `sweep::spec`, `sweep::table` (a results folder's manifest),
//! `zenoh_cfg`, `secure::layout`, `folder`, the cores and the protocol. Besides `config`,
//! commands use the leaves `folder` (the rule for results folders), `outputs`, `report`,
//! `plots`, `declustering`, `invariants` and `error`; `launch` takes the signal token from `roles`,
//! `experiment` and `sweep` the loop of `sim`, and `bench` runs swarms through `launch`
//! and the loop of `sim`. `cli` imports nothing of the crate.

mod analyze;
mod bench;
mod campaign;
mod chaos;
pub mod cli;
mod config;
mod declustering;
mod error;
mod experiment;
mod folder;
mod invariants;
mod launch;
mod outputs;
mod plots;
mod report;
mod roles;
mod secure;
mod sim;
mod sweep;
mod view;
mod zenoh_cfg;

use anyhow::Result;

pub use error::{Diverged, Interrupted, UsageError, DIVERGED_EXIT};
pub use roles::{end_with_launcher, last_words};

use cli::Command;
use config::{
    AgentConfig, ChaosConfig, MonitorConfig, RunConfig, SimConfig, SweepConfig, ViewConfig,
    WorldConfig,
};

/// Runs one parsed command to its end: flags are validated into a configuration first,
/// then the command runs on that configuration only.
pub async fn dispatch(command: Command) -> Result<()> {
    match command {
        Command::Run(args) => launch::run(RunConfig::from_args(args)?).await,
        Command::World(args) => roles::world(WorldConfig::from_args(args)?).await,
        Command::Agent(args) => roles::agent(AgentConfig::from_args(args)?).await,
        Command::Monitor(args) => roles::monitor(MonitorConfig::from_args(args)?).await,
        Command::Sim(args) => sim::run(SimConfig::from_args(args)?),
        Command::View(args) => view::replay(ViewConfig::from_args(args)?).await,
        Command::Chaos(args) => campaign::run(ChaosConfig::from_args(args)?).await,
        Command::Analyze(cmd) => analyze::run(cmd),
        Command::Experiment(cmd) => experiment::run(cmd),
        Command::Sweep(args) => sweep::run(SweepConfig::from_args(args)?),
        Command::Bench(cmd) => bench::run(cmd).await,
        Command::Secure(cmd) => secure::run(cmd),
    }
}
