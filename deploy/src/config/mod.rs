//! Raw flags (`cli`) to a typed, validated configuration, once per command, before any
//! process or session starts: `RunConfig::from_args(RunArgs)` and the same for the world,
//! an agent, the monitor and `chaos`; `sim_config` and `sweep_config` fill the lab's
//! `SimConfig` and `SweepConfig`. Every check of these commands' flags and of the
//! scenario is here, each failure a `UsageError` naming the flag or field (exit code 2);
//! a refused command has written nothing. It reads what the flags name (scenario, chaos
//! plan, secure manifest) but writes nothing and starts nothing; downstream code takes
//! only these configurations, never the clap structs. (Opening the world's state folder
//! is the world role's first step, not a check: its errors name `--resume` or
//! `--state-dir`. The offline commands, `analyze`, `experiment`, `bench` and `secure`,
//! check their few flags where they start: `analyze` and `experiment` in the lab, on the
//! lab's own types, which `lab` fills from the flags.)
//!
//! One file per command group: `run`, `roles` (world, agent, monitor), `chaos` (the
//! campaign and `run --chaos`'s plan), `view`, `lab`; what several share is in `shared`.
//! Imports run one way: `run` -> `chaos` -> `shared`, and every group -> `shared`.

mod chaos;
mod lab;
mod roles;
mod run;
mod shared;
#[cfg(test)]
mod tests;
mod view;

pub(crate) use chaos::{plan_bounds, ChaosConfig};
pub(crate) use lab::{sim_config, sweep_config};
pub(crate) use roles::{AgentConfig, MonitorConfig, WorldConfig, WorldStart};
pub(crate) use run::RunConfig;
pub(crate) use shared::{split_ids, ClockConfig, HttpConfig};
pub(crate) use view::ViewConfig;
