//! Command-line flags of every command, as clap parses them: plain data, no checks and
//! no I/O. `config/` turns them into a validated configuration; nothing downstream of it
//! reads these structs. This module imports no other module of the crate.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand, ValueEnum};

pub mod analyze;
pub mod bench;
pub mod chaos;
pub mod experiment;
pub mod secure;
pub mod sweep;

/// How the processes of a run on one machine reach the world's router: loopback TCP, or
/// a unix socket beside it (`unixsock-stream`, no TLS).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum)]
pub enum Transport {
    /// Loopback TCP (TLS with `--secure`).
    #[default]
    Tcp,
    /// A unix socket in the system's temporary folder; the world listens on TCP too.
    Unix,
}

/// `--name=value`, as the launcher writes a flag with its value on a child's command line:
/// joined, so that no value (a path or a name starting with `-`) is read as a flag.
pub fn flag(name: &str, value: impl std::fmt::Display) -> String {
    format!("{name}={value}")
}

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
    /// Run a whole swarm on this machine: a world, a monitor and the agents' processes.
    Run(RunArgs),
    /// Run the world (embeds the Zenoh router).
    World(WorldArgs),
    /// Run one robot agent, or many in one process (`--ids`).
    Agent(AgentArgs),
    /// Run the monitor, which aggregates statistics and writes the run's files.
    Monitor(MonitorArgs),
    /// Run a scenario in one process, without the bus: the reference the swarm must equal.
    Sim(SimArgs),
    /// Replay a finished run's files in the web view: play, pause and a time slider.
    View(ViewArgs),
    /// Run seeds of random fault plans and check each run's invariants.
    Chaos(chaos::ChaosArgs),
    /// Benchmarks that print figures.
    #[command(subcommand)]
    Bench(bench::BenchCommand),
    /// Many runs of the one-process reference over a grid of parameters and seeds, on
    /// every core; their figures in one table, and a report comparing the policies.
    Sweep(sweep::SweepArgs),
    /// The paper's Section IV claims measured over many seeds.
    #[command(subcommand)]
    Experiment(experiment::ExperimentCommand),
    /// Bifurcation analysis of one agent's coupled model.
    #[command(subcommand)]
    Analyze(analyze::AnalyzeCommand),
    /// Access control for a bus beyond loopback: TLS, one user per process, ACL rules.
    #[command(subcommand)]
    Secure(secure::SecureCommand),
}

/// The scenario and the flags that override it.
#[derive(Args, Debug, Clone, Default)]
pub struct ScenarioArgs {
    #[command(flatten)]
    pub file: ScenarioFileArgs,
    /// Number of robots (overrides robots.count).
    #[arg(long, value_name = "N")]
    pub agents: Option<u32>,
    /// With --agents: grow the arena, the patches and the trash with the number of robots,
    /// so that robots per m^2 stay the scenario's (lengths by sqrt(N / robots.count)).
    #[arg(long, requires = "agents")]
    pub keep_density: bool,
    /// Simulated seconds to run (overrides duration_s).
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    #[command(flatten)]
    pub seed: ScenarioSeedArgs,
}

/// `--scenario`, shared by every command that runs a scenario.
#[derive(Args, Debug, Clone, Default)]
pub struct ScenarioFileArgs {
    /// Scenario file (TOML). Default: the built-in deploy/scenarios/default.toml.
    #[arg(long, value_name = "FILE")]
    pub scenario: Option<PathBuf>,
}

/// `--seed`, shared by every command that runs a scenario.
#[derive(Args, Debug, Clone, Default)]
pub struct ScenarioSeedArgs {
    /// Seed of every random stream (overrides seed).
    #[arg(long, value_name = "N")]
    pub seed: Option<u64>,
}

/// `--lease-ms`, shared by `run` and `chaos` (which keeps a default of its own).
#[derive(Args, Debug, Clone)]
pub struct LeaseArgs {
    /// Agents' Zenoh lease: a hung agent counts as dead after about this long.
    #[arg(long, value_name = "MS", default_value_t = 3000)]
    pub lease_ms: u64,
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
    /// How long the world waits before tick 0 for the next agent to join (and for the
    /// monitor): it starts with the agents present once this passes with no new join.
    #[arg(long, value_name = "S", default_value_t = 120.0)]
    pub join_timeout_s: f64,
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
    /// Remove the results an earlier run left in the output folder before writing (a
    /// folder holding results is otherwise refused).
    #[arg(long)]
    pub replace: bool,
    /// Name of the run's key space (default: derived from the scenario, pid and time).
    #[arg(long, value_name = "NAME")]
    pub run: Option<String>,
    #[command(flatten)]
    pub lease: LeaseArgs,
    /// Agents hosted by each agent process (consecutive ids; the last process may host
    /// fewer). A fault on one of them hits its process, so every agent it hosts.
    #[arg(long, value_name = "K", default_value_t = 1)]
    pub agents_per_process: u32,
    /// Agent processes started and not yet on the bus at any time (0: start them all at
    /// once). The next one starts once the liveliness tokens of a previous one's agents
    /// are seen, so that the router never has thousands of sessions to accept at once.
    #[arg(long, value_name = "P", default_value_t = 32)]
    pub launch_window: usize,
    /// Niceness added to every agent process (0 to 19): the world and its router keep
    /// the CPU they need when thousands of agents wake at once on a few cores.
    #[arg(long, value_name = "N", default_value_t = 10,
          value_parser = clap::value_parser!(i32).range(0..=19))]
    pub agent_nice: i32,
    /// Null agents (`nodswarm agent --null`): every robot stands still, and the run
    /// measures the bus's own floor for this swarm (what `bench scale` compares with).
    #[arg(long, conflicts_with_all = ["agent_state", "chaos"])]
    pub null_agents: bool,
    /// No progress bar (also off when stderr is not a terminal).
    #[arg(long)]
    pub quiet: bool,
    /// Ticks between rows of trajectories.csv.
    #[arg(long, value_name = "N", default_value_t = 5, value_parser = clap::value_parser!(u64).range(1..))]
    pub trajectory_every: u64,
    /// Faults to inject: a file, an inline plan such as
    /// "kill world at 8s, restart after 1s; stop agent 5 at 50s, cont after 3s", or
    /// random:SEED (a plan drawn from SEED, as `nodswarm chaos` does).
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
    /// How the monitor, the agents and the launcher reach the world's router: tcp
    /// (loopback) or unix (a unix socket; the world listens on loopback TCP as well).
    /// Not unix with --secure, whose links are TLS over TCP.
    #[arg(long, value_enum, default_value_t = Transport::Tcp)]
    pub transport: Transport,
    #[command(flatten)]
    pub http: HttpArgs,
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
    /// With --state-dir: resume the run persisted there if there is one (its scenario
    /// then comes from the checkpoint, as with --resume), else start afresh. One command
    /// line for a service manager that restarts a killed world.
    #[arg(long, requires = "state_dir")]
    pub resume_if_any: bool,
    /// With --state-dir: remove the state an earlier run left there and start afresh (a
    /// folder holding a world's state is otherwise refused, unless --resume-if-any
    /// resumes it).
    #[arg(long, requires = "state_dir", conflicts_with = "resume_if_any")]
    pub replace: bool,
    /// fsync every commit: the state also survives a power loss, at a cost per tick.
    #[arg(long)]
    pub durable: bool,
    /// A resumed world waits this long for the agents live at its checkpoint to reconnect.
    #[arg(long, value_name = "S", default_value_t = 20.0)]
    pub resume_grace_s: f64,
    /// With --resume: log `resumed` only once the fault report with this id (the
    /// launcher's report of this restart, which it sends after the report of the kill)
    /// is logged, or after --resume-grace-s: cause before consequence in the event log.
    #[arg(long, value_name = "ID", requires = "resume")]
    pub await_fault_report: Option<u64>,
    /// Inputs each lane of the world's inbox holds (presence, queries, data; default 4 per
    /// robot + 1024): what a flood pushes beyond it is shed and counted.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..=1 << 24))]
    pub inbox: Option<u64>,
    /// With --realtime: once the last tick is done, write how late the ticks were against
    /// their schedule (ticks, late ticks, percentiles, a histogram) to FILE as JSON
    /// (`run --realtime` writes realtime.json in the run's folder).
    #[arg(long, value_name = "FILE", requires = "realtime")]
    pub realtime_report: Option<PathBuf>,
}

#[derive(Args, Debug)]
pub struct AgentArgs {
    /// The robot this agent drives (0-based).
    #[arg(
        long,
        value_name = "N",
        required_unless_present = "ids",
        conflicts_with = "ids"
    )]
    pub id: Option<u32>,
    /// Host many agents in this process, robots A to B-1 (half-open, as a Rust range:
    /// 0..100 is 100 agents), each with its own join, liveliness token and state.
    #[arg(long, value_name = "A..B")]
    pub ids: Option<String>,
    /// Zenoh lease announced by this agent: if it hangs, the world counts it as dead after
    /// about this long.
    #[arg(long, value_name = "MS", default_value_t = 3000)]
    pub lease_ms: u64,
    /// The robot's own disk: save the decision state here after every step and resume
    /// from it when restarted (default: a restarted agent starts afresh from its position).
    #[arg(long, value_name = "DIR")]
    pub state_dir: Option<PathBuf>,
    /// A null agent: join, then answer every observation with a command to stand still
    /// and do nothing else (no decision, no telemetry): the bus's own floor, which `bench
    /// scale` measures nodswarm against.
    #[arg(long, conflicts_with = "state_dir")]
    pub null: bool,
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
    pub http: HttpArgs,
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
    /// Remove the results an earlier run left in the output folder before writing (a
    /// folder holding results is otherwise refused).
    #[arg(long)]
    pub replace: bool,
    /// Ticks between rows of trajectories.csv.
    #[arg(long, value_name = "N", default_value_t = 5, value_parser = clap::value_parser!(u64).range(1..))]
    pub trajectory_every: u64,
}

/// Where the monitor serves its metrics and web view.
#[derive(Args, Debug, Clone, Default)]
pub struct HttpArgs {
    /// Serve Prometheus metrics (/metrics) and the live web view (/) on ADDR, HOST:PORT
    /// (for example 127.0.0.1:9464; port 0 picks a free one).
    #[arg(long, value_name = "ADDR")]
    pub http: Option<String>,
    /// With --http: go on serving the final frame and metrics this long after the run has
    /// ended (for a last scrape, or a last look).
    #[arg(long, value_name = "S", default_value_t = 0.0, requires = "http")]
    pub http_linger_s: f64,
}

/// `nodswarm view`.
#[derive(Args, Debug)]
pub struct ViewArgs {
    /// A finished run's output folder (summary.json, trajectories.csv, trash.csv,
    /// events.csv, timeseries.csv).
    pub out_dir: PathBuf,
    /// Where to serve the replay, HOST:PORT.
    #[arg(long, value_name = "ADDR", default_value = "127.0.0.1:8080")]
    pub http: String,
}

// One set of Zenoh flags for every role; `zenoh_cfg.rs` turns them into a Zenoh
// configuration. (No doc comment: it would become the help text of the commands that
// flatten it.)
#[derive(Args, Debug, Clone, Default)]
pub struct ZenohArgs {
    /// Zenoh endpoint to connect to (repeatable), e.g. tcp/10.0.0.5:7447.
    /// Default for agents and the monitor: tcp/127.0.0.1:7447.
    #[arg(long = "connect", value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Zenoh endpoint to listen on (repeatable). Default for the world: tcp/127.0.0.1:7447
    /// (loopback only; name an interface's address to accept other machines).
    #[arg(long = "listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// A Zenoh JSON5 configuration file, the base on which these flags are applied.
    #[arg(long = "config", value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// The run's name: every key lives under nodswarm/<run>/.
    #[arg(long = "run", value_name = "NAME", default_value = "default")]
    pub run: String,
}
