//! Flags of `nodswarm chaos`: what clap parses, nothing else. They are checked in
//! `config.rs` (`ChaosConfig`); the campaign runs in `campaign.rs`.

use std::path::PathBuf;

use clap::Args;

#[derive(Args, Debug)]
pub struct ChaosArgs {
    /// How many seeds to run, one after another: each draws its own fault plan.
    #[arg(long, value_name = "N", default_value_t = 3)]
    pub seeds: u64,
    /// The first seed: the campaign runs seeds S, S+1, ..., S+N-1.
    #[arg(long, value_name = "S", default_value_t = 1)]
    pub first: u64,
    /// Robots in each run (overrides robots.count).
    #[arg(long, value_name = "K", default_value_t = 5)]
    pub agents: u32,
    /// Ticks of each run: its duration is T times the scenario's dt_s.
    #[arg(long, value_name = "T", default_value_t = 4000)]
    pub ticks: u64,
    /// Scenario file (TOML). Default: the built-in deploy/scenarios/default.toml.
    #[arg(long, value_name = "FILE")]
    pub scenario: Option<PathBuf>,
    /// Seed of the scenario's random streams, the same in every run (overrides seed).
    #[arg(long, value_name = "N")]
    pub seed: Option<u64>,
    /// Agents hosted by each agent process, as `run --agents-per-process`: a fault on an
    /// agent hits its whole process, and the checker expects every agent there to share it.
    #[arg(long, value_name = "K", default_value_t = 1)]
    pub agents_per_process: u32,
    /// Agents' Zenoh lease: an agent hung longer than this and a second must be dead.
    #[arg(long, value_name = "MS", default_value_t = 2000)]
    pub lease_ms: u64,
    /// How long a restarted world waits for the live agents to reconnect.
    #[arg(long, value_name = "S", default_value_t = 10.0)]
    pub resume_grace_s: f64,
    /// Give every agent its own state folder (as `run --agent-state`).
    #[arg(long)]
    pub agent_state: bool,
    /// A run that has not ended after this many wall seconds is stopped and fails.
    #[arg(long, value_name = "S", default_value_t = 300)]
    pub timeout_s: u64,
    /// Campaign folder: one run folder per seed. Default: out/chaos-<unix time>.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Remove the results an earlier campaign left in the folder before running (a
    /// folder holding results is otherwise refused).
    #[arg(long)]
    pub replace: bool,
}
