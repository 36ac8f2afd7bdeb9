//! The `nodswarm` command: one binary for every role (world, agent, monitor), the launcher
//! that runs a whole swarm on this machine, and the offline commands, which are the lab's
//! (`nodswarm-lab`: `sim`, `sweep`, `experiment`, `analyze`, filled here from the flags).
//! This file only declares the modules and dispatches a parsed command to its module; it
//! holds no logic.
//!
//! Imports run one way, never back: `main` -> `dispatch` -> the commands (`launch`,
//! `roles`, `chaos::campaign`, `bench`, `secure`, `view`, and the lab's) -> `config` ->
//! `cli`, `chaos` (the plans), `zenoh_cfg`, `secure::layout`, the lab, the cores and the
//! protocol. Besides `config`, commands use the leaves `chaos::invariants`, `error` and
//! `realtime_report` (the world's `realtime.json`, which `bench realtime` reads);
//! `launch` takes the signal
//! token from `roles`, and `bench` runs swarms through `launch` and the lab's `sim`.
//! `cli` imports nothing of the crate.

mod bench;
mod chaos;
pub mod cli;
mod config;
mod error;
mod launch;
mod realtime_report;
mod roles;
mod secure;
mod view;
mod zenoh_cfg;

use anyhow::Result;

pub use error::{Diverged, Interrupted, UsageError, DIVERGED_EXIT};
pub use roles::{end_with_launcher, last_words};

use cli::Command;
use config::{AgentConfig, ChaosConfig, MonitorConfig, RunConfig, ViewConfig, WorldConfig};

/// Runs one parsed command to its end: flags are validated into a configuration first,
/// then the command runs on that configuration only.
pub async fn dispatch(command: Command) -> Result<()> {
    match command {
        Command::Run(args) => launch::run(RunConfig::from_args(args)?).await,
        Command::World(args) => roles::world(WorldConfig::from_args(args)?).await,
        Command::Agent(args) => roles::agent(AgentConfig::from_args(args)?).await,
        Command::Monitor(args) => roles::monitor(MonitorConfig::from_args(args)?).await,
        Command::Sim(args) => nodswarm_lab::sim::run(config::sim_config(args)?),
        Command::View(args) => view::replay(ViewConfig::from_args(args)?).await,
        Command::Chaos(args) => chaos::campaign::run(ChaosConfig::from_args(args)?).await,
        Command::Analyze(cmd) => nodswarm_lab::analyze::run(cmd.into()),
        Command::Experiment(cmd) => nodswarm_lab::experiment::run(cmd.into()),
        Command::Sweep(args) => nodswarm_lab::sweep::run(config::sweep_config(args)?),
        Command::Bench(cmd) => bench::run(cmd).await,
        Command::Secure(cmd) => secure::run(cmd),
    }
}
