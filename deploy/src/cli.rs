//! Command-line flags. Raw flags become a validated scenario or options here, before any
//! process or session starts; a bad value is a `UsageError` naming the flag or field.

use std::path::PathBuf;

use anyhow::Result;
use clap::{Args, Parser, Subcommand};
use nodswarm_world_core::Scenario;

use crate::zenoh_cfg::ZenohArgs;
use crate::UsageError;

#[derive(Parser, Debug)]
#[command(
    name = "nodswarm",
    version,
    about = "Robot swarm task allocation with nonlinear opinion dynamics over Zenoh"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Run a whole swarm on this machine: a world, a monitor and one process per agent.
    Run(RunArgs),
    /// Run the world (embeds the Zenoh router).
    World(WorldArgs),
    /// Run one robot agent.
    Agent(AgentArgs),
    /// Run the monitor, which aggregates statistics and writes the run's files.
    Monitor(MonitorArgs),
    /// Run a scenario in one process, without the bus: the reference the swarm must equal.
    Sim(SimArgs),
    /// Benchmarks that print figures.
    #[command(subcommand)]
    Bench(crate::bench::BenchCommand),
    /// The paper's Section IV claims measured over many seeds.
    #[command(subcommand)]
    Experiment(crate::experiment::ExperimentCommand),
    /// Bifurcation analysis of one agent's coupled model.
    #[command(subcommand)]
    Analyze(crate::analyze::AnalyzeCommand),
    /// Access control for a bus beyond loopback: TLS, one user per process, ACL rules.
    #[command(subcommand)]
    Secure(crate::secure::SecureCommand),
}

/// The scenario and the flags that override it.
#[derive(Args, Debug, Clone, Default)]
pub struct ScenarioArgs {
    /// Scenario file (TOML). Default: the built-in deploy/scenarios/default.toml.
    #[arg(long, value_name = "FILE")]
    pub scenario: Option<PathBuf>,
    /// Number of robots (overrides robots.count).
    #[arg(long, value_name = "N")]
    pub agents: Option<u32>,
    /// Simulated seconds to run (overrides duration_s).
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    /// Seed of every random stream (overrides seed).
    #[arg(long, value_name = "N")]
    pub seed: Option<u64>,
}

/// The scenario in the file at `path`, validated.
pub fn read_scenario(path: &std::path::Path) -> Result<Scenario> {
    let text = std::fs::read_to_string(path).map_err(|e| {
        UsageError(format!(
            "scenario: cannot read scenario {}: {e}",
            path.display()
        ))
    })?;
    Ok(Scenario::from_toml(&text).map_err(|e| UsageError(format!("scenario: {e}")))?)
}

impl ScenarioArgs {
    /// The scenario with the flags applied, validated as a whole.
    pub fn resolve(&self) -> Result<Scenario> {
        let mut s = match &self.scenario {
            Some(path) => crate::cli::read_scenario(path)?,
            None => Scenario::default_scenario(),
        };
        if let Some(n) = self.agents {
            s.robots.count = n;
        }
        if let Some(d) = self.duration {
            s.duration_s = d;
        }
        if let Some(seed) = self.seed {
            s.seed = seed;
        }
        s.validate().map_err(|e| {
            let flag = match &e {
                nodswarm_world_core::ScenarioError::Invalid { field, .. } => match field.as_str() {
                    "robots.count" if self.agents.is_some() => " (from --agents)",
                    "duration_s" if self.duration.is_some() => " (from --duration)",
                    _ => "",
                },
                _ => "",
            };
            UsageError(format!("scenario: {e}{flag}"))
        })?;
        Ok(s)
    }
}

/// The output folder: `--out`, or `out/<scenario>-seed<seed>[-<tag>]-<unix time>`.
pub fn out_dir(out: Option<&PathBuf>, scenario: &Scenario, tag: &str) -> PathBuf {
    out.cloned().unwrap_or_else(|| {
        let stamp = nodswarm_protocol::wall::now_s();
        PathBuf::from(format!(
            "out/{}-seed{}{tag}-{stamp}",
            scenario.name, scenario.seed
        ))
    })
}

/// How the world keeps time, shared by `run` and `world`.
#[derive(Args, Debug, Clone)]
pub struct ClockArgs {
    /// Fixed wall-clock ticks of dt_s using each agent's latest command, instead of lockstep.
    #[arg(long)]
    pub realtime: bool,
    /// Lockstep: how long a tick waits for a live agent's command before moving on.
    #[arg(long, value_name = "MS", default_value_t = 2000)]
    pub deadline_ms: u64,
    /// How long the world waits for every agent (and the monitor) before tick 0.
    #[arg(long, value_name = "S", default_value_t = 120.0)]
    pub join_timeout_s: f64,
}

impl ClockArgs {
    pub fn validate(&self) -> Result<()> {
        if self.deadline_ms == 0 || self.deadline_ms > 600_000 {
            return Err(UsageError("--deadline-ms: must be 1 to 600000".into()).into());
        }
        if !(self.join_timeout_s.is_finite() && self.join_timeout_s > 0.0) {
            return Err(UsageError("--join-timeout-s: must be a number > 0".into()).into());
        }
        Ok(())
    }
}

#[derive(Args, Debug)]
pub struct RunArgs {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    #[command(flatten)]
    pub clock: ClockArgs,
    /// Output folder. Default: out/<scenario>-seed<seed>-<unix time>.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Name of the run's key space (default: derived from the scenario, pid and time).
    #[arg(long, value_name = "NAME")]
    pub run: Option<String>,
    /// Agents' Zenoh lease: a hung agent counts as dead after about this long.
    #[arg(long, value_name = "MS", default_value_t = 3000)]
    pub lease_ms: u64,
    /// No progress bar (also off when stderr is not a terminal).
    #[arg(long)]
    pub quiet: bool,
    /// Ticks between rows of trajectories.csv.
    #[arg(long, value_name = "N", default_value_t = 5, value_parser = clap::value_parser!(u64).range(1..))]
    pub trajectory_every: u64,
    /// Faults to inject: a file, or an inline plan such as
    /// "kill world at 8s, restart after 1s; stop agent 5 at 50s, cont after 3s".
    #[arg(long, value_name = "PLAN")]
    pub chaos: Option<String>,
    /// Give every agent its own state folder (under OUT/agent-state), so that a restarted
    /// agent resumes its opinion instead of starting afresh.
    #[arg(long)]
    pub agent_state: bool,
    /// fsync the world's state after every tick (survives a power loss; slower).
    #[arg(long, conflicts_with = "no_checkpoint")]
    pub durable: bool,
    /// Do not persist the world's state (a little faster; a killed world cannot resume,
    /// so chaos plans that kill the world are refused).
    #[arg(long)]
    pub no_checkpoint: bool,
    /// A restarted world waits this long for the live agents to reconnect.
    #[arg(long, value_name = "S", default_value_t = 20.0)]
    pub resume_grace_s: f64,
    /// Run on the secure configuration in DIR (from `nodswarm secure init`): TLS links,
    /// one user per process, access control. Used on loopback too.
    #[arg(long, value_name = "DIR")]
    pub secure: Option<PathBuf>,
}

impl RunArgs {
    /// The chaos plan: the file named by --chaos if there is one, else the text itself.
    pub fn chaos_plan(&self) -> Result<Vec<crate::chaos::Fault>> {
        let Some(plan) = &self.chaos else {
            return Ok(Vec::new());
        };
        let path = std::path::Path::new(plan);
        let text = if path.is_file() {
            std::fs::read_to_string(path)
                .map_err(|e| UsageError(format!("--chaos: cannot read {plan}: {e}")))?
        } else {
            plan.clone()
        };
        crate::chaos::parse(&text).map_err(|e| UsageError(format!("--chaos: {e}")).into())
    }
}

#[derive(Args, Debug)]
pub struct WorldArgs {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    #[command(flatten)]
    pub clock: ClockArgs,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
    /// Do not start tick 0 before a monitor is up; in lockstep, also pause while it is
    /// gone (a restarted monitor then misses nothing but what its last snapshot lacked).
    #[arg(long)]
    pub wait_monitor: bool,
    /// Persist every completed tick (a checkpoint and the event log) in DIR, so that a
    /// killed world can be restarted with --resume DIR.
    #[arg(long, value_name = "DIR")]
    pub state_dir: Option<PathBuf>,
    /// Continue the run persisted in DIR from its last completed tick (the scenario comes
    /// from the checkpoint).
    #[arg(long, value_name = "DIR", conflicts_with_all = ["scenario", "agents", "duration", "seed", "state_dir"])]
    pub resume: Option<PathBuf>,
    /// fsync every commit: the state also survives a power loss, at a cost per tick.
    #[arg(long)]
    pub durable: bool,
    /// A resumed world waits this long for the agents live at its checkpoint to reconnect.
    #[arg(long, value_name = "S", default_value_t = 20.0)]
    pub resume_grace_s: f64,
}

#[derive(Args, Debug)]
pub struct AgentArgs {
    /// The robot this agent drives (0-based).
    #[arg(long, value_name = "N")]
    pub id: u32,
    /// Zenoh lease announced by this agent: if it hangs, the world counts it as dead after
    /// about this long.
    #[arg(long, value_name = "MS", default_value_t = 3000)]
    pub lease_ms: u64,
    /// The robot's own disk: save the decision state here after every step and resume
    /// from it when restarted (default: a restarted agent starts afresh from its position).
    #[arg(long, value_name = "DIR")]
    pub state_dir: Option<PathBuf>,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

#[derive(Args, Debug)]
pub struct MonitorArgs {
    /// Folder for summary.json, timeseries.csv, agents.csv and events.csv.
    #[arg(long, value_name = "DIR", default_value = "out/monitor")]
    pub out: PathBuf,
    /// Simulated seconds between rows of timeseries.csv.
    #[arg(long, value_name = "S", default_value_t = 1.0)]
    pub sample_s: f64,
    /// Ticks between rows of trajectories.csv.
    #[arg(long, value_name = "N", default_value_t = 5, value_parser = clap::value_parser!(u64).range(1..))]
    pub trajectory_every: u64,
    /// Continue from the snapshot a killed monitor of this run left in --out: the time
    /// series and files continue, the time it was down is marked as a gap.
    #[arg(long)]
    pub resume: bool,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

#[derive(Args, Debug)]
pub struct SimArgs {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Output folder. Default: out/<scenario>-seed<seed>-sim-<unix time>.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Ticks between rows of trajectories.csv.
    #[arg(long, value_name = "N", default_value_t = 5, value_parser = clap::value_parser!(u64).range(1..))]
    pub trajectory_every: u64,
}

pub fn check_resume_grace(s: f64) -> Result<()> {
    if !(s.is_finite() && s > 0.0 && s <= 3600.0) {
        return Err(UsageError("--resume-grace-s: must be a number in (0, 3600]".into()).into());
    }
    Ok(())
}

pub fn check_lease(lease_ms: u64) -> Result<()> {
    if !(100..=600_000).contains(&lease_ms) {
        return Err(UsageError("--lease-ms: must be 100 to 600000".into()).into());
    }
    Ok(())
}
