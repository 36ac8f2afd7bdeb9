//! The invariants of a finished run with a chaos plan, checked from what the run left in
//! its folder: `summary.json`, `events.csv` and `trash.csv` (the monitor's, read back as
//! typed rows) and `world-state/` (the world's own final checkpoint and event log). `read`
//! loads them into a `Record`; `check` is pure and returns every broken invariant by name:
//!
//! - `finished`: the summary, the world's checkpoint and the event log all say the run
//!   ended;
//! - `event-seqs`: `events.csv` has seqs 0, 1, 2, ... without a hole or a repeat;
//! - `events-match-world-log`: `events.csv` is the world's event log, row for row;
//! - `trash-conserved`: initial + added = collected + remaining, per patch and in total,
//!   in the summary and in the world's checkpoint;
//! - `trash-ledger`: `trash.csv` has every piece placed, and every piece collected as
//!   picked;
//! - `totals-match-world`: each total of `summary.json` equals the world's final
//!   checkpoint;
//! - `faults-on-record`: every fault of the plan is a fault event, in order, done (or
//!   skipped, with the reason) no earlier than its time;
//! - `recoveries-on-record`: every restart and continue the plan asks for is an event, no
//!   earlier than its delay, and none comes unasked; only an agent's may be missing, when
//!   the run ended before it was due (the launcher then does not do it);
//! - `consequences-on-record`: each world restart has its `resumed` event, each monitor
//!   kill lies in a monitor gap (one gap per restart at most); a killed agent dies or
//!   rejoins, an agent hung past its lease dies, a restarted one rejoins; every death and
//!   every rejoin follows a fault on that agent; the summary counts the deaths and
//!   rejoins of `events.csv`. A fault on an agent hits its process (`run
//!   --agents-per-process`), so every agent it hosts: each of them must die, and rejoin,
//!   as one agent alone would. While neither the world nor the monitor was hit nearby, a
//!   killed agent dies within half its lease (its token goes with the connection), one
//!   hung past its lease dies no sooner than half the lease and before it is continued,
//!   one hung for less than half its lease does not die, and the agents of one process
//!   die within half a lease of each other;
//! - `same-as-without-faults`: a plan that only kills and restarts the world ends with
//!   the summary of the run without faults (apart from pids, wall-clock figures and the
//!   monitor's own kinds of `dropped`);
//! - `rows-complete`: every tick of the grid of `timeseries.csv` and `trajectories.csv`
//!   (`summary.json`'s `row_grid`) has its rows (a sample; a row per robot), none twice,
//!   unless it lies in a `lost` monitor gap.
//!
//! Each file checks one kind of thing: `ended.rs` that the run ended and its event log
//! is the world's, `trash.rs` that trash is conserved, `totals.rs` the summary's totals,
//! `faults.rs` the plan's faults and recoveries on record, `consequences.rs` and
//! `deaths.rs` what they must have caused, `without_faults.rs` a plan of world kills
//! only, `rows.rs` the rows of the tables.
//!
//! Wall times in `events.csv` come from one machine's clock (the launcher's for faults,
//! the world's for the rest), so they can be compared; `TOLERANCE_MS` absorbs the order
//! in which the launcher reports what it did and the world notices it.

use std::collections::BTreeMap;
use std::fmt;
use std::path::Path;

use anyhow::{Context, Result};
use nodswarm_monitor_core::ledger::Piece;
use nodswarm_monitor_core::tables::{self, EventRow, Row as _};
use nodswarm_monitor_core::Summary;
use nodswarm_protocol::{WorldEvent, WorldState};

use crate::chaos::Fault;

mod consequences;
mod deaths;
mod ended;
mod faults;
mod rows;
mod totals;
mod trash;
mod without_faults;

use faults::Faults;

/// Slack between what the launcher did and what the world logged about it.
pub(super) const TOLERANCE_MS: u64 = 50;
/// The name of the invariant that every fault's consequences are on record (checked in
/// `consequences.rs` and, for the faults on agents, `deaths.rs`).
pub(super) const CONSEQUENCES: &str = "consequences-on-record";
/// A consequence (a death, a rejoin) or an agent's recovery is only due if the run went on
/// this long after its cause.
pub(super) const END_SLACK_MS: u64 = 3000;

/// One broken invariant: its name (see the module's list) and what was wrong.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Violation {
    pub invariant: &'static str,
    pub detail: String,
}

impl fmt::Display for Violation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.invariant, self.detail)
    }
}

/// What a finished run left: the monitor's files and the world's own state.
#[derive(Debug, Clone)]
pub struct Record {
    pub summary: Summary,
    pub events: Vec<EventRow>,
    pub trash: Vec<Piece>,
    /// The world's final checkpoint.
    pub world: WorldState,
    /// The world's event log.
    pub world_log: Vec<WorldEvent>,
    /// The ticks of `timeseries.csv`'s rows, in file order.
    pub sample_ticks: Vec<u64>,
    /// How many rows `trajectories.csv` has per tick.
    pub trajectory_rows: BTreeMap<u64, u32>,
}

/// Reads the run in `dir`. (Opening the world's state folder truncates log entries past
/// its checkpoint, of which a finished run has none.)
pub fn read(dir: &Path) -> Result<Record> {
    let path = dir.join("summary.json");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let summary: Summary =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    let path = dir.join(EventRow::FILE);
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let events = tables::parse::<EventRow>(&text).with_context(|| path.display().to_string())?;
    let tables = nodswarm_monitor_files::read_tables(dir)?;
    let mut trajectory_rows = BTreeMap::new();
    for row in &tables.trajectories {
        *trajectory_rows.entry(row.tick).or_insert(0) += 1;
    }
    let sample_ticks = tables.timeseries.iter().map(|s| s.tick).collect();
    let trash = tables.trash;
    let state = dir.join("world-state");
    let (world, store) = nodswarm_world_files::Store::resume(&state, false)
        .with_context(|| format!("reading the world's checkpoint in {}", state.display()))?;
    Ok(Record {
        summary,
        events,
        trash,
        world: world.snapshot(),
        world_log: store.since(0, usize::MAX).to_vec(),
        sample_ticks,
        trajectory_rows,
    })
}

/// What the run should show besides its own consistency.
#[derive(Debug, Clone, Copy)]
pub struct Expect<'a> {
    /// The plan it ran.
    pub faults: &'a [Fault],
    /// The agents' lease: a hang longer than this (and a second) is a death.
    pub lease_ms: u64,
    /// Agents hosted by each agent process (`run --agents-per-process`), at least 1: a
    /// fault on an agent hits every agent of its process.
    pub agents_per_process: u32,
    /// The summary of the same run without faults, to which a plan of world kills only
    /// must lead.
    pub without_faults: Option<&'a Summary>,
}

/// Every invariant `record` breaks, in the order of the module's list.
pub fn check(record: &Record, expect: &Expect<'_>) -> Vec<Violation> {
    let mut v = Violations::default();
    ended::finished(record, &mut v);
    ended::event_seqs(record, &mut v);
    ended::events_match_world_log(record, &mut v);
    trash::trash_conserved(record, &mut v);
    trash::trash_ledger(record, &mut v);
    totals::totals_match_world(record, &mut v);
    let faults = Faults::of(record, expect, &mut v);
    faults.consequences(record, expect, &mut v);
    without_faults::same_as_without_faults(record, expect, &mut v);
    rows::rows_complete(record, &mut v);
    v.0
}

#[derive(Debug, Default)]
pub(super) struct Violations(Vec<Violation>);

impl Violations {
    pub(super) fn push(&mut self, invariant: &'static str, detail: impl Into<String>) {
        self.0.push(Violation {
            invariant,
            detail: detail.into(),
        });
    }
}

#[cfg(test)]
mod tests;
