//! Flags of `nodswarm bench ...`: what clap parses, nothing else; `bench.rs` checks and
//! runs them.

use std::path::PathBuf;

use clap::{Args, Subcommand, ValueEnum};

#[derive(Subcommand, Debug)]
pub enum BenchCommand {
    /// The world step with collision avoidance, its filter and its closest pair, timed
    /// apart, for swarms of several sizes at the default scenario's density.
    Filter(FilterBenchArgs),
    /// What the world's per-tick commit (event log and checkpoint, for --resume) costs,
    /// against the tick itself, for the default scenario at several swarm sizes.
    Checkpoint(CheckpointBenchArgs),
    /// Peak memory of the one-process reference (world, agents and the monitor's
    /// aggregator, the rows streamed to files) for runs of increasing length.
    Memory(MemoryBenchArgs),
    /// How the swarm scales on this machine, side by side with the bus's own floor: for
    /// each swarm size, the bare bus's round trip, a minimal echo swarm over Zenoh's
    /// default configuration, null agents, nodswarm's agents (one per
    /// process, and many per process for big swarms) and the one-process reference;
    /// prints a table, writes bench.json and a plot.
    Scale(ScaleBenchArgs),
    /// The largest swarm `run --realtime` keeps on time at each rate: for each tick rate
    /// and process layout, a bisection over the swarm size of real realtime runs, each
    /// passing when at most 0.1 % of its ticks were late, no command was missed and no
    /// agent died; prints a table, writes bench.json and a plot.
    Realtime(RealtimeBenchArgs),
    /// The far end of the bare-bus round trip `scale` measures: echoes every frame on
    /// the ping key back on the pong key. Started by `scale`, not by hand.
    #[command(hide = true)]
    Echo(EchoArgs),
    /// One agent of the echo floor `scale` runs: answers every frame on its key with a
    /// small reply, over Zenoh's default configuration. Started by `scale`, not by hand.
    #[command(hide = true)]
    EchoAgent(EchoAgentArgs),
}

#[derive(Args, Debug)]
pub struct ScaleBenchArgs {
    /// Swarm sizes.
    #[arg(long, value_delimiter = ',', default_values_t = [1u32, 10, 100, 500, 1000])]
    pub agents: Vec<u32>,
    /// Ticks of every run (default: about 40 000 agent-steps per run, 200 to 4 000 ticks).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(8..))]
    pub ticks: Option<u64>,
    /// Swarms of at least this many agents also run in multi-agent processes.
    #[arg(long, value_name = "N", default_value_t = 1000)]
    pub multi_from: u32,
    /// Swarms of more agents than this run only in multi-agent processes (10 000
    /// single-agent processes would not fit this kind of machine).
    #[arg(long, value_name = "N", default_value_t = 1000)]
    pub single_up_to: u32,
    /// Agents per process in those runs.
    #[arg(long, value_name = "K", default_value_t = 100, value_parser = clap::value_parser!(u32).range(2..))]
    pub agents_per_process: u32,
    /// The transports the `null` and `nodswarm` runs reach the world over, each in turn
    /// (`run --transport`): tcp, unix, or tcp,unix to compare them in one run (rows over
    /// unix are labelled `/unix`).
    #[arg(long, value_enum, value_delimiter = ',', default_values_t = [super::Transport::Tcp])]
    pub transport: Vec<super::Transport>,
    /// Round trips timed on the bare bus (after as many to warm up).
    #[arg(long, value_name = "N", default_value_t = 2000, value_parser = clap::value_parser!(u64).range(10..))]
    pub rounds: u64,
    /// Folder for bench.json, the plot and every run's own folder (default:
    /// out/bench-scale-<unix time>).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Remove the results an earlier run left in the output folder before writing (a
    /// folder holding results is otherwise refused).
    #[arg(long)]
    pub replace: bool,
    /// A small version that runs in seconds: 1 and 4 agents, 4 of them also 2 per process,
    /// 100 ticks, 100 round trips.
    #[arg(long)]
    pub quick: bool,
}

/// How `bench realtime` splits a swarm's agents into processes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Layout {
    /// One agent per process.
    Single,
    /// 100 agents per process (`run --agents-per-process 100`).
    K100,
}

#[derive(Args, Debug)]
pub struct RealtimeBenchArgs {
    /// Tick rates, each a search of its own (the scenario's dt_s is 1 / Hz).
    #[arg(long, value_delimiter = ',', default_values_t = [10u32, 20, 30])]
    pub hz: Vec<u32>,
    /// Process layouts, each a search of its own: single (one agent per process), k100
    /// (100 agents per process).
    #[arg(long, value_enum, value_delimiter = ',', default_values_t = [Layout::Single, Layout::K100])]
    pub layouts: Vec<Layout>,
    /// The first swarm size probed: a lower bound expected to pass (the search goes
    /// below it if it does not).
    #[arg(long, value_name = "N", default_value_t = 10)]
    pub from: u32,
    /// The largest swarm size probed: a layout and rate that pass at it are reported at
    /// it, as at least that.
    #[arg(long, value_name = "N", default_value_t = 10_000)]
    pub max_agents: u32,
    /// Wall-clock seconds of ticks in every probe (rate x seconds ticks), after its agents
    /// have joined (the join is not counted).
    #[arg(long, value_name = "S", default_value_t = 20.0)]
    pub seconds: f64,
    /// Folder for bench.json, the plot and every probe's own run folder (default:
    /// out/bench-realtime-<unix time>).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Remove the results an earlier run left in the output folder before writing (a
    /// folder holding results is otherwise refused).
    #[arg(long)]
    pub replace: bool,
    /// A small version that runs in a minute: 10 Hz only, 1 to 8 agents, 3 s probes (the
    /// layouts as --layouts says).
    #[arg(long)]
    pub quick: bool,
}

#[derive(Args, Debug)]
pub struct EchoArgs {
    /// The benchmark's router to connect to.
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: String,
    /// The key space of this measurement.
    #[arg(long, value_name = "NAME")]
    pub run: String,
}

#[derive(Args, Debug)]
pub struct EchoAgentArgs {
    /// The echo floor's router to connect to.
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: String,
    /// The key space of this echo run.
    #[arg(long, value_name = "NAME")]
    pub run: String,
    /// This agent's id: the key it answers on.
    #[arg(long, value_name = "I")]
    pub agent: u32,
}

#[derive(Args, Debug)]
pub struct MemoryBenchArgs {
    /// Robots in every run.
    #[arg(long, default_value_t = 1000)]
    pub robots: u32,
    /// Run lengths in ticks, one run each, in this order.
    #[arg(long, value_delimiter = ',', default_values_t = [1000u64, 2000, 4000, 8000])]
    pub ticks: Vec<u64>,
    /// Ticks between rows of trajectories.csv.
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u64).range(1..))]
    pub trajectory_every: u64,
    /// A small, fast version: 50 robots, 500, 1000 and 2000 ticks.
    #[arg(long)]
    pub quick: bool,
    /// Folder for the streamed files (default: a fresh folder under the system temp dir).
    #[arg(long, value_name = "DIR")]
    pub dir: Option<PathBuf>,
}

#[derive(Args, Debug)]
pub struct CheckpointBenchArgs {
    #[arg(long, value_delimiter = ',', default_values_t = [12u32, 50, 200])]
    pub robots: Vec<u32>,
    /// Ticks measured per size.
    #[arg(long, default_value_t = 2000)]
    pub ticks: u64,
    /// fsync every commit, as `--durable` does.
    #[arg(long)]
    pub durable: bool,
    /// Folder for the state files (default: a fresh folder under the system temp dir).
    #[arg(long, value_name = "DIR")]
    pub dir: Option<PathBuf>,
}

#[derive(Args, Debug)]
pub struct FilterBenchArgs {
    /// Swarm sizes, each the default scenario with collision avoidance at its own density
    /// (`--keep-density`).
    #[arg(long, value_delimiter = ',', default_values_t = [100u32, 1000, 10000])]
    pub robots: Vec<u32>,
    /// Ticks run before measuring, so that the robots are moving.
    #[arg(long, default_value_t = 20)]
    pub warmup: u64,
    /// Ticks measured per size; medians are reported.
    #[arg(long, default_value_t = 50)]
    pub ticks: u64,
}
