//! Flags of `nodswarm experiment ...`: what clap parses, nothing else. The base scenario
//! is read in `config/lab.rs`; the experiments run in the lab's `experiment.rs`.

use std::path::PathBuf;

use clap::{Args, Subcommand};

#[derive(Subcommand, Debug)]
pub enum ExperimentCommand {
    /// Fig. 5: after its u drops, does robot 0 (red) switch before robot 1 (blue)?
    Fig5(SeedArgs),
    /// Fig. 6, full task: does the fast robot 0 switch before the slow robot 1?
    Fig6(SeedArgs),
    /// Fig. 6, bifurcation alone: both robots get the same b(t); only K_x differs.
    Fig6Bifurcation(BifurcationArgs),
    /// Fig. 1: how fast the cluster disperses, whether the most slowed robot is among the
    /// last to switch, and whether any run had a safety violation.
    Declustering(SeedArgs),
}

#[derive(Args, Debug)]
pub struct SeedArgs {
    /// Scenario file. Default: the shipped deploy/scenarios file of the figure.
    #[arg(long, value_name = "FILE")]
    pub scenario: Option<PathBuf>,
    /// Seeds 1..=N.
    #[arg(long, default_value_t = 50)]
    pub seeds: u64,
    #[arg(long)]
    pub json: bool,
}

#[derive(Args, Debug)]
pub struct BifurcationArgs {
    /// K_x of the fast and of the slow robot.
    #[arg(long, default_value_t = 0.15)]
    pub kx_fast: f64,
    #[arg(long, default_value_t = 0.11)]
    pub kx_slow: f64,
    #[arg(long, default_value_t = 1.3)]
    pub u: f64,
    /// The shared bias falls from b(0) = 1 - tanh(q_min) at this rate (per second).
    #[arg(long, default_value_t = 0.005)]
    pub rate: f64,
    /// Trials, each with its own waypoint rho/l drawn uniformly in [0.5, 1].
    #[arg(long, default_value_t = 50)]
    pub seeds: u64,
    #[arg(long)]
    pub json: bool,
}
