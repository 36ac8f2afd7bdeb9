//! Flags of `nodswarm chaos`: what clap parses, nothing else. They are checked in
//! `config/chaos.rs` (`ChaosConfig`); the campaign runs in `chaos/campaign.rs`.

use std::path::PathBuf;

use clap::Args;

use super::{LeaseArgs, ScenarioFileArgs, ScenarioSeedArgs};

/// The lease a campaign's runs have unless told otherwise. Random plans draw their hangs
/// in leases, so every seed's plan depends on it: changing it changes every plan.
pub const CAMPAIGN_LEASE_MS: &str = "2000";

/// `--scenario`, `--seed` and `--lease-ms` are `run`'s, with the campaign's own help for
/// the seed and the lease, and its own default lease.
#[derive(Args, Debug)]
#[command(
    mut_arg("seed", |a| a.help("Seed of the scenario's random streams, the same in every run (overrides seed)")),
    mut_arg("lease_ms", |a| a
        .help("Agents' Zenoh lease: an agent hung longer than this and a second must be dead")
        .default_value(CAMPAIGN_LEASE_MS)),
)]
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
    #[command(flatten)]
    pub scenario: ScenarioFileArgs,
    #[command(flatten)]
    pub seed: ScenarioSeedArgs,
    /// Agents hosted by each agent process, as `run --agents-per-process`: a fault on an
    /// agent hits its whole process, and the checker expects every agent there to share it.
    #[arg(long, value_name = "K", default_value_t = 1)]
    pub agents_per_process: u32,
    #[command(flatten)]
    pub lease: LeaseArgs,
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
