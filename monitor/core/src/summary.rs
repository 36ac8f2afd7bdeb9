//! What the monitor reports of a run: `summary.json` (`Summary`), written at its end and
//! read back by every command that looks at a finished run, and the live statistics
//! published on the bus (`Stats`). Plain data: the aggregator (`aggregate`) fills them.

use std::collections::BTreeMap;

use nodswarm_protocol::ArenaGeometry;
use serde::{Deserialize, Serialize};

use crate::gaps::{Gap, Recovered};
use crate::series::Allocation;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PatchSummary {
    pub id: u8,
    pub agents_at_end: u32,
    pub initial: u64,
    pub added: u64,
    pub collected: u64,
    pub remaining: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DeathSummary {
    pub agent: u32,
    pub t_s: f64,
}

/// Wall-clock figures: the only part of a summary that differs between identical runs.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct WallClock {
    pub elapsed_s: f64,
    pub ticks_per_s: f64,
}

/// `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub finished: bool,
    /// The tick at which the world was stopped by a signal (`interrupted` in `events.csv`),
    /// if it was: the run ends there, not finished. Absent for a run that was not.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub interrupted_at_tick: Option<u64>,
    pub sim_time_s: f64,
    pub ticks: u64,
    pub agents: u32,
    pub agents_alive: u32,
    /// One OS process id per robot whose agent joined (by robot id).
    pub agent_pids: Vec<Option<u32>>,
    pub switches_total: u64,
    pub trash_initial_total: u64,
    pub trash_added_total: u64,
    pub trash_collected_total: u64,
    pub trash_remaining_total: u64,
    pub patches: Vec<PatchSummary>,
    pub deaths: Vec<DeathSummary>,
    pub missed_commands: u64,
    pub rejoins: u64,
    /// Observations and commands the scenario's lossy links dropped (`[links]`), over all
    /// robots; per robot in `agents.csv`.
    #[serde(default)]
    pub observations_lost_total: u64,
    #[serde(default)]
    pub commands_lost_total: u64,
    /// Closest two robots came over the run (among pairs within the neighbour range).
    pub min_pair_distance_m: Option<f64>,
    /// Ticks after which some pair was closer than the safety radius.
    pub safety_violations: u64,
    /// Robot-steps whose safety QP was infeasible.
    pub infeasible_solves: u64,
    /// Inputs the world and the monitor dropped, by kind (`DropKind::summary_key`).
    pub dropped: BTreeMap<String, u64>,
    /// Simulated-time spans the monitor did not see as they happened: `down` while it was
    /// down (restarted with `--resume`; the trajectories have no telemetry there, the rows
    /// came from the world's ring of recent states), `lost` where no state reached it, live
    /// or from the ring (those ticks have no rows). Every total above comes from the
    /// world's cumulative counters and is complete.
    pub monitor_gaps: Vec<Gap>,
    /// Spans of ticks whose states the monitor took from the world's ring after missing
    /// them (its own stall, or its restart): their rows are complete, their opinions only
    /// where the agents' telemetry still reached the monitor.
    #[serde(default)]
    pub monitor_recovered: Vec<Recovered>,
    /// The grid of the streamed tables: which ticks have rows in `timeseries.csv` and
    /// `trajectories.csv` (absent in summaries written before it was recorded).
    #[serde(default)]
    pub row_grid: Option<RowGrid>,
    /// The arena and its patches, for a reader that draws the run (`nodswarm view`).
    pub arena: ArenaGeometry,
    pub wall: WallClock,
}

/// Which ticks have rows: a sample of `timeseries.csv` at the first tick at or past every
/// multiple of `sample_every_s` (and the last tick), a row per robot in
/// `trajectories.csv` at every multiple of `trajectory_every_ticks` (and the last tick).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RowGrid {
    pub sample_every_s: f64,
    pub trajectory_every_ticks: u64,
}

/// The live statistics published as JSON on the bus.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Stats {
    pub tick: u64,
    pub ticks_total: u64,
    pub t_s: f64,
    pub finished: bool,
    pub agents: u32,
    pub agents_alive: u32,
    pub allocation: Allocation,
    pub switches_total: u64,
    pub switches_per_agent: Vec<u64>,
    pub collected: [u64; 2],
    pub remaining: [u64; 2],
    /// Pieces per simulated second over the whole run so far.
    pub collection_rate_per_s: f64,
    pub ticks_per_s: f64,
    pub deaths: u32,
    pub missed_commands: u64,
}
