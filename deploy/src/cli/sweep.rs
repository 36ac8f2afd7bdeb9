//! `nodswarm sweep`: flags only.

use std::path::PathBuf;

use clap::Args;

#[derive(Args, Debug)]
pub struct SweepArgs {
    /// The sweep's specification (TOML): the scenario, the seeds, what every run sets,
    /// the grid and the cases (docs/experiments.md).
    #[arg(value_name = "SPEC", required_unless_present_any = ["merge", "report", "measure"])]
    pub spec: Option<PathBuf>,
    /// The results folder: runs.csv (one row per run) and sweep.json. Default:
    /// out/sweep-<name of SPEC>.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Remove the results in --out before running or merging (a folder holding another
    /// sweep's results, or another part of this one, is otherwise refused; the same part
    /// of the same sweep is resumed).
    #[arg(long, conflicts_with_all = ["measure", "plan"])]
    pub replace: bool,
    /// Run only part I of N disjoint parts (I from 0 to N-1): the runs whose number is I
    /// modulo N. Join the parts' folders with --merge.
    #[arg(long, value_name = "I/N")]
    pub shard: Option<String>,
    /// Runs at once, each on one thread (default: one per core).
    #[arg(long, value_name = "J")]
    pub jobs: Option<usize>,
    /// Join the results folders of a sweep's parts into --out, checking that they are
    /// parts of the same sweep and that every run is in exactly one of them.
    #[arg(long, value_name = "PART", num_args = 1.., conflicts_with_all = ["spec", "shard", "measure"])]
    pub merge: Vec<PathBuf>,
    /// Check the spec and print its plan (the runs it asks for, case by case) without
    /// running any.
    #[arg(long, requires = "spec")]
    pub plan: bool,
    /// Write report.md and its plots into --out from its runs.csv (after the runs or the
    /// merge, when given a SPEC or --merge).
    #[arg(long)]
    pub report: bool,
    /// Print the sweep's figures of one finished run's folder (from `run` or `sim`) as
    /// CSV, to compare the distributed swarm with the reference.
    #[arg(long, value_name = "RUN_DIR", conflicts_with_all = ["spec", "shard", "merge", "report"])]
    pub measure: Option<PathBuf>,
    /// With --measure: when agents were killed (seconds of simulated time), to measure
    /// re-allocation after the kill from. Default: when the world logged the first fault
    /// of the run's chaos plan that killed agents (its events.csv); none without one.
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    pub kill_at: Option<f64>,
}
