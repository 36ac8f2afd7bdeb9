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
//! Wall times in `events.csv` come from one machine's clock (the launcher's for faults,
//! the world's for the rest), so they can be compared; `TOLERANCE_MS` absorbs the order
//! in which the launcher reports what it did and the world notices it.

use std::collections::BTreeMap;
use std::fmt;
use std::ops::Range;
use std::path::Path;

use anyhow::{Context, Result};
use nodswarm_monitor_core::gaps::GapKind;
use nodswarm_monitor_core::ledger::Piece;
use nodswarm_monitor_core::tables::{self, EventRow, Fields, ReadRow, Row};
use nodswarm_monitor_core::Summary;
use nodswarm_protocol::{DropKind, PatchId, WorldEvent, WorldState};

use crate::chaos::{self, Action, Fault, Process, Target};

/// Slack between what the launcher did and what the world logged about it.
const TOLERANCE_MS: u64 = 50;
/// A consequence (a death, a rejoin) or an agent's recovery is only due if the run went on
/// this long after its cause.
const END_SLACK_MS: u64 = 3000;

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

/// One row of `events.csv` read back. The monitor writes `EventRow`, whose event names
/// are static; this is the same row with the name as text, and the same columns.
#[derive(Debug, Clone, PartialEq)]
pub struct EventLine {
    pub seq: u64,
    pub tick: u64,
    pub t_s: f64,
    pub wall_ms: u64,
    pub event: String,
    pub agent: Option<u32>,
    pub detail: String,
}

impl From<&EventRow> for EventLine {
    fn from(r: &EventRow) -> Self {
        Self {
            seq: r.seq,
            tick: r.tick,
            t_s: r.t_s,
            wall_ms: r.wall_ms,
            event: r.event.to_owned(),
            agent: r.agent,
            detail: r.detail.clone(),
        }
    }
}

impl Row for EventLine {
    const FILE: &'static str = EventRow::FILE;
    const COLUMNS: &'static [&'static str] = EventRow::COLUMNS;

    fn write_fields(&self, out: &mut String) {
        use std::fmt::Write as _;
        let agent = self.agent.map_or(String::new(), |a| a.to_string());
        let _ = write!(
            out,
            "{},{},{},{},{},{agent},{}",
            self.seq, self.tick, self.t_s, self.wall_ms, self.event, self.detail
        );
    }
}

impl ReadRow for EventLine {
    fn read_fields(f: &Fields<'_>) -> Result<Self, String> {
        Ok(Self {
            seq: f.get("seq")?,
            tick: f.get("tick")?,
            t_s: f.get("t_s")?,
            wall_ms: f.get("wall_ms")?,
            event: f.get("event")?,
            agent: f.opt("agent")?,
            detail: f.get("detail")?,
        })
    }
}

/// What a finished run left: the monitor's files and the world's own state.
#[derive(Debug, Clone)]
pub struct Record {
    pub summary: Summary,
    pub events: Vec<EventLine>,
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
    let path = dir.join(EventLine::FILE);
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let events = tables::parse::<EventLine>(&text).with_context(|| path.display().to_string())?;
    let tables = nodswarm_monitor_bus::outputs::read_tables(dir)?;
    let mut trajectory_rows = BTreeMap::new();
    for row in &tables.trajectories {
        *trajectory_rows.entry(row.tick).or_insert(0) += 1;
    }
    let sample_ticks = tables.timeseries.iter().map(|s| s.tick).collect();
    let trash = tables.trash;
    let state = dir.join("world-state");
    let (world, store) = nodswarm_world_bus::persist::Store::resume(&state, false)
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
    finished(record, &mut v);
    event_seqs(record, &mut v);
    events_match_world_log(record, &mut v);
    trash_conserved(record, &mut v);
    trash_ledger(record, &mut v);
    totals_match_world(record, &mut v);
    let faults = Faults::of(record, expect, &mut v);
    faults.consequences(record, expect, &mut v);
    same_as_without_faults(record, expect, &mut v);
    rows_complete(record, &mut v);
    v.0
}

#[derive(Debug, Default)]
struct Violations(Vec<Violation>);

impl Violations {
    fn push(&mut self, invariant: &'static str, detail: impl Into<String>) {
        self.0.push(Violation {
            invariant,
            detail: detail.into(),
        });
    }
}

fn finished(r: &Record, v: &mut Violations) {
    let logged = r.events.iter().any(|e| e.event == "finished");
    if !(r.summary.finished && r.world.finished && logged) {
        // A run stopped by a signal did not end well either, and says where it stood.
        let stopped = r
            .events
            .iter()
            .find(|e| e.event == "interrupted")
            .map_or(String::new(), |e| {
                format!(" (a signal stopped the world at tick {})", e.tick)
            });
        v.push(
            "finished",
            format!(
                "summary.json finished {}, the world's checkpoint finished {}, a finished \
                 event in events.csv {logged}{stopped}",
                r.summary.finished, r.world.finished
            ),
        );
    }
}

fn event_seqs(r: &Record, v: &mut Violations) {
    for (i, e) in r.events.iter().enumerate() {
        if e.seq != i as u64 {
            let what = if e.seq < i as u64 {
                "a repeat"
            } else {
                "a hole"
            };
            v.push(
                "event-seqs",
                format!("row {i} of events.csv has seq {}: {what}", e.seq),
            );
            return;
        }
    }
}

fn events_match_world_log(r: &Record, v: &mut Violations) {
    if r.events.len() != r.world_log.len() {
        v.push(
            "events-match-world-log",
            format!(
                "events.csv has {} rows, the world's log {} events",
                r.events.len(),
                r.world_log.len()
            ),
        );
    }
    for (i, (row, e)) in r.events.iter().zip(&r.world_log).enumerate() {
        let logged = EventLine::from(&EventRow::new(e));
        if *row != logged {
            v.push(
                "events-match-world-log",
                format!("row {i} of events.csv is {row:?}, the world logged {logged:?}"),
            );
            return;
        }
    }
}

/// initial + added = collected + remaining for each `(name, initial, added, collected,
/// remaining)`.
fn balance(v: &mut Violations, rows: impl IntoIterator<Item = (String, [u64; 4])>) {
    for (name, [initial, added, collected, remaining]) in rows {
        if initial + added != collected + remaining {
            v.push(
                "trash-conserved",
                format!(
                    "{name}: initial {initial} + added {added} != collected {collected} + \
                     remaining {remaining}"
                ),
            );
        }
    }
}

fn trash_conserved(r: &Record, v: &mut Violations) {
    let s = &r.summary;
    balance(
        v,
        [(
            "summary.json totals".to_owned(),
            [
                s.trash_initial_total,
                s.trash_added_total,
                s.trash_collected_total,
                s.trash_remaining_total,
            ],
        )],
    );
    balance(
        v,
        s.patches.iter().map(|p| {
            (
                format!("summary.json patch {}", p.id),
                [p.initial, p.added, p.collected, p.remaining],
            )
        }),
    );
    balance(
        v,
        PatchId::ALL.iter().map(|&id| {
            let p = r.world.patches[id.index()];
            (
                format!("the world's patch {}", id.number()),
                [p.initial, p.added, p.collected, p.remaining],
            )
        }),
    );
}

fn trash_ledger(r: &Record, v: &mut Violations) {
    for &id in &PatchId::ALL {
        let p = r.world.patches[id.index()];
        let pieces: Vec<&Piece> = r.trash.iter().filter(|t| t.patch == id).collect();
        let picked = pieces.iter().filter(|t| t.picked.is_some()).count() as u64;
        if pieces.len() as u64 != p.initial + p.added || picked != p.collected {
            v.push(
                "trash-ledger",
                format!(
                    "patch {}: trash.csv has {} pieces ({picked} picked), the world placed {} \
                     and collected {}",
                    id.number(),
                    pieces.len(),
                    p.initial + p.added,
                    p.collected
                ),
            );
        }
    }
}

fn totals_match_world(r: &Record, v: &mut Violations) {
    let (s, w) = (&r.summary, &r.world);
    let c = w.counters;
    let sum = |f: fn(&nodswarm_protocol::PatchTrash) -> u64| w.patches.iter().map(f).sum::<u64>();
    let mut pairs: Vec<(&str, String, String)> = vec![
        ("finished", s.finished.to_string(), w.finished.to_string()),
        ("ticks", s.ticks.to_string(), w.tick.to_string()),
        ("agents", s.agents.to_string(), w.robots.len().to_string()),
        (
            "agents_alive",
            s.agents_alive.to_string(),
            w.robots.iter().filter(|r| r.alive).count().to_string(),
        ),
        (
            "switches_total",
            s.switches_total.to_string(),
            w.robots.iter().map(|r| r.switches).sum::<u64>().to_string(),
        ),
        (
            "trash_initial_total",
            s.trash_initial_total.to_string(),
            sum(|p| p.initial).to_string(),
        ),
        (
            "trash_added_total",
            s.trash_added_total.to_string(),
            sum(|p| p.added).to_string(),
        ),
        (
            "trash_collected_total",
            s.trash_collected_total.to_string(),
            sum(|p| p.collected).to_string(),
        ),
        (
            "trash_remaining_total",
            s.trash_remaining_total.to_string(),
            sum(|p| p.remaining).to_string(),
        ),
        (
            "deaths",
            format!("{:?}", s.deaths.iter().map(|d| d.agent).collect::<Vec<_>>()),
            format!("{:?}", w.deaths.iter().map(|d| d.agent).collect::<Vec<_>>()),
        ),
        ("rejoins", s.rejoins.to_string(), c.rejoins.to_string()),
        (
            "missed_commands",
            s.missed_commands.to_string(),
            c.missed_commands.to_string(),
        ),
    ];
    for p in &s.patches {
        let Some(id) = PatchId::from_number(p.id) else {
            v.push(
                "totals-match-world",
                format!("summary.json has a patch {}", p.id),
            );
            continue;
        };
        let t = w.patches[id.index()];
        pairs.push((
            "patches",
            format!("{:?}", [p.initial, p.added, p.collected, p.remaining]),
            format!("{:?}", [t.initial, t.added, t.collected, t.remaining]),
        ));
    }
    // The world's kinds of `dropped` are the world's counters; the monitor's own kinds
    // (its rejections) are not in the world's checkpoint.
    let dropped: BTreeMap<String, Option<u64>> = DropKind::WORLD
        .into_iter()
        .map(|k| (k.summary_key().to_owned(), Some(c.drops(k))))
        .collect();
    let summary_world: BTreeMap<String, Option<u64>> = DropKind::WORLD
        .into_iter()
        .map(|k| {
            let key = k.summary_key().to_owned();
            let n = s.dropped.get(&key).copied();
            (key, n)
        })
        .collect();
    pairs.push((
        "dropped",
        format!("{summary_world:?}"),
        format!("{dropped:?}"),
    ));
    // Times are compared to a nanosecond: summary.json is read back with serde_json's
    // default float parsing, which can miss the written value by one unit in the last
    // place.
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * a.abs().max(1.0);
    let times = std::iter::once((s.sim_time_s, w.t_s))
        .chain(s.deaths.iter().zip(&w.deaths).map(|(a, b)| (a.t_s, b.t_s)));
    for (monitor, world) in times {
        if !close(monitor, world) {
            v.push(
                "totals-match-world",
                format!("a time: summary.json {monitor} s, the world's checkpoint {world} s"),
            );
        }
    }
    for (name, monitor, world) in pairs {
        if monitor != world {
            v.push(
                "totals-match-world",
                format!("{name}: summary.json {monitor}, the world's checkpoint {world}"),
            );
        }
    }
}

/// A fault event as the launcher reported it: an injection (`kill agent 3 at t = 8.05
/// s`, `skipped (...): ...`) or a recovery (`restart agent 3`, `cont world`).
#[derive(Debug, Clone)]
struct Reported<'a> {
    row: &'a EventLine,
    /// The report without its time and agent list.
    what: &'a str,
    /// The simulated time the injection was done at (recoveries have none).
    t_s: Option<f64>,
    agents: Vec<u32>,
}

impl<'a> Reported<'a> {
    fn of(row: &'a EventLine) -> Option<Self> {
        if row.event != "fault" {
            return None;
        }
        let (body, listed) = match row.detail.find(" (agents [") {
            Some(i) => (
                &row.detail[..i],
                row.detail[i + " (agents [".len()..]
                    .trim_end_matches("])")
                    .split_whitespace()
                    .filter_map(|a| a.parse().ok())
                    .collect(),
            ),
            None => (row.detail.as_str(), Vec::new()),
        };
        let agents = row.agent.map_or(listed, |a| vec![a]);
        let (what, t_s) = match body.rfind(" at t = ") {
            Some(i) => (
                &body[..i],
                Some(
                    body[i + " at t = ".len()..]
                        .trim_end_matches(" s")
                        .parse()
                        .unwrap_or(f64::NAN),
                ),
            ),
            None => (body, None),
        };
        Some(Self {
            row,
            what,
            t_s,
            agents,
        })
    }
}

/// What a fault took down: the world, the monitor, or one agent process with the agents
/// it hosts (one agent, with one agent per process).
#[derive(Debug, Clone, PartialEq, Eq)]
enum Hit {
    World,
    Monitor,
    Agents(Range<u32>),
}

/// The name the launcher gives the process hosting `ids` (`agent 3`, `agents 0..4`).
fn process_name(ids: &Range<u32>) -> String {
    if ids.len() == 1 {
        format!("agent {}", ids.start)
    } else {
        format!("agents {}..{}", ids.start, ids.end)
    }
}

/// Agent `id` in messages: with the process it shares, if it shares one.
fn agent_of(id: u32, ids: &Range<u32>) -> String {
    if ids.len() == 1 {
        format!("agent {id}")
    } else {
        format!(
            "agent {id} of its process (agents {}..{})",
            ids.start, ids.end
        )
    }
}

/// The process of `hosts` that hosts agent `id` (agent `id` alone if none does).
fn host_of(hosts: &[Range<u32>], id: u32) -> Range<u32> {
    hosts
        .iter()
        .find(|h| h.contains(&id))
        .cloned()
        .unwrap_or(id..id.saturating_add(1))
}

/// `agents` as the whole processes of `hosts` they make up, in order, each once; `None`
/// if they are not: an agent missing from its process, a repeat, or out of order.
fn whole_processes(hosts: &[Range<u32>], agents: &[u32]) -> Option<Vec<Range<u32>>> {
    let mut processes = Vec::new();
    let mut rest = agents;
    while let Some(&first) = rest.first() {
        let host = hosts.iter().find(|h| h.start == first)?.clone();
        let n = host.len();
        if rest.len() < n || !rest[..n].iter().copied().eq(host.clone()) {
            return None;
        }
        if processes
            .last()
            .is_some_and(|p: &Range<u32>| p.start >= host.start)
        {
            return None;
        }
        processes.push(host);
        rest = &rest[n..];
    }
    Some(processes)
}

/// What the launcher adds to a fault's report when it hit processes of several agents:
/// ` (its process, agents 0..4)`, ` (their processes, agents 0..4, 4..8)`, with `;` for
/// `,` as `events.csv` writes them.
fn shared_suffix(hits: &[Hit]) -> String {
    let shared: Vec<String> = hits
        .iter()
        .filter_map(|h| match h {
            Hit::Agents(ids) if ids.len() > 1 => Some(format!("{}..{}", ids.start, ids.end)),
            _ => None,
        })
        .collect();
    match shared.len() {
        0 => String::new(),
        1 => format!(" (its process; agents {})", shared[0]),
        _ => format!(" (their processes; agents {})", shared.join("; ")),
    }
}

/// A fault of the plan that was done, the processes it hit and their recoveries.
#[derive(Debug, Clone)]
struct Done<'a> {
    fault: &'a Fault,
    wall_ms: u64,
    /// The simulated time it was done at.
    t_s: f64,
    hits: Vec<Hit>,
    /// For each hit, the wall time of its recovery on record.
    recovered_ms: Vec<Option<u64>>,
}

/// The plan's faults as the record shows them.
#[derive(Debug, Default)]
struct Faults<'a> {
    done: Vec<Done<'a>>,
    /// Every recovery on record: what, and when.
    recoveries: Vec<Reported<'a>>,
    /// When the world logged the end (never, as far as a due check goes, without one).
    finished_ms: u64,
}

/// The recovery the launcher reports for a fault `action` on `hit`.
fn recovery_text(action: Action, hit: &Hit) -> String {
    match (action, hit) {
        (Action::Kill, Hit::World) => "restart world (resume)".into(),
        (Action::Kill, Hit::Monitor) => "restart monitor (resume)".into(),
        (Action::Kill, Hit::Agents(ids)) => format!("restart {}", process_name(ids)),
        (Action::Stop, Hit::World) => "cont world".into(),
        (Action::Stop, Hit::Monitor) => "cont monitor".into(),
        (Action::Stop, Hit::Agents(ids)) => format!("cont {}", process_name(ids)),
    }
}

impl<'a> Faults<'a> {
    /// Matches the plan to the fault events: `faults-on-record` and
    /// `recoveries-on-record`.
    fn of(r: &'a Record, e: &Expect<'a>, v: &mut Violations) -> Self {
        let reported: Vec<Reported<'a>> = r.events.iter().filter_map(Reported::of).collect();
        let (injections, recoveries): (Vec<_>, Vec<_>) =
            reported.into_iter().partition(|x| x.t_s.is_some());
        let finished_ms = r
            .events
            .iter()
            .find(|x| x.event == "finished")
            .map_or(u64::MAX, |x| x.wall_ms);
        if injections.len() != e.faults.len() {
            v.push(
                "faults-on-record",
                format!(
                    "the plan has {} faults, events.csv {} fault events with a time",
                    e.faults.len(),
                    injections.len()
                ),
            );
        }
        let agents = r.world.robots.len();
        let hosts = crate::config::split_ids(agents as u32, e.agents_per_process);
        let mut done = Vec::new();
        for (f, inj) in e.faults.iter().zip(&injections) {
            let t = inj.t_s.unwrap_or(f64::NAN);
            if t.is_nan() || t < f.at_s - 0.006 {
                v.push(
                    "faults-on-record",
                    format!("`{f}` was done at t = {t} s (seq {})", inj.row.seq),
                );
            }
            if inj.what.starts_with("skipped (") {
                if !inj.what.ends_with(&f.text.replace(',', ";")) {
                    v.push(
                        "faults-on-record",
                        format!("`{f}`: seq {} reports `{}`", inj.row.seq, inj.what),
                    );
                }
                continue;
            }
            // A fault on an agent hits its whole process; a choice of agents hits each
            // chosen agent's process once, so at most as many processes as it names.
            let (hits, right_agents) = match f.target {
                Target::One(Process::Agent(id)) => {
                    let host = host_of(&hosts, id);
                    let right = inj.agents.iter().copied().eq(host.clone());
                    (vec![Hit::Agents(host)], right)
                }
                Target::One(Process::World) => (vec![Hit::World], inj.agents.is_empty()),
                Target::One(Process::Monitor) => (vec![Hit::Monitor], inj.agents.is_empty()),
                Target::Agents(_) | Target::Percent(_) => {
                    match whole_processes(&hosts, &inj.agents) {
                        Some(processes) => (
                            processes.iter().cloned().map(Hit::Agents).collect(),
                            (1..=chaos::count_of(f.target, agents)).contains(&processes.len()),
                        ),
                        None => (
                            inj.agents
                                .iter()
                                .map(|&a| Hit::Agents(a..a.saturating_add(1)))
                                .collect(),
                            false,
                        ),
                    }
                }
            };
            let want = format!("{} {}{}", f.action, f.target, shared_suffix(&hits));
            if inj.what != want {
                v.push(
                    "faults-on-record",
                    format!("`{f}`: seq {} reports `{}`", inj.row.seq, inj.what),
                );
                continue;
            }
            if !right_agents {
                v.push(
                    "faults-on-record",
                    format!("`{f}` hit agents {:?} (seq {})", inj.agents, inj.row.seq),
                );
            }
            done.push(Done {
                fault: f,
                wall_ms: inj.row.wall_ms,
                t_s: t,
                recovered_ms: vec![None; hits.len()],
                hits,
            });
        }
        let mut faults = Self {
            done,
            recoveries,
            finished_ms,
        };
        faults.match_recoveries(v);
        faults
    }

    /// `recoveries-on-record`: each restart or continue the plan asks for, in order of
    /// when it is due, is the first one on record with its text no earlier than that.
    fn match_recoveries(&mut self, v: &mut Violations) {
        let mut wanted: Vec<(u64, usize, usize)> = Vec::new();
        for (i, d) in self.done.iter().enumerate() {
            if let Some(after) = d.fault.recover_after_s {
                let due = d.wall_ms + (after * 1000.0).round() as u64;
                wanted.extend((0..d.hits.len()).map(|k| (due, i, k)));
            }
        }
        wanted.sort_unstable();
        let mut used = vec![false; self.recoveries.len()];
        for (due, i, k) in wanted {
            let d = &self.done[i];
            let who = &d.hits[k];
            let text = recovery_text(d.fault.action, who);
            // A recovery names every agent of the process it brings back.
            let agents: Vec<u32> = match who {
                Hit::Agents(ids) => ids.clone().collect(),
                Hit::World | Hit::Monitor => Vec::new(),
            };
            let found = self.recoveries.iter().enumerate().position(|(j, x)| {
                !used[j]
                    && x.what == text
                    && x.agents == agents
                    && x.row.wall_ms + TOLERANCE_MS >= due
            });
            match found {
                Some(j) => {
                    used[j] = true;
                    self.done[i].recovered_ms[k] = Some(self.recoveries[j].row.wall_ms);
                }
                None => {
                    let overtaken = matches!(who, Hit::Agents(_))
                        && due.saturating_add(END_SLACK_MS) >= self.finished_ms;
                    if !overtaken {
                        v.push(
                            "recoveries-on-record",
                            format!(
                                "`{}`: no `{text}` in events.csv from {} ms after it on",
                                d.fault,
                                due - d.wall_ms
                            ),
                        );
                    }
                }
            }
        }
        for (x, used) in self.recoveries.iter().zip(used) {
            if !used {
                v.push(
                    "recoveries-on-record",
                    format!(
                        "`{}` (seq {}) answers no fault of the plan, or came early",
                        x.what, x.row.seq
                    ),
                );
            }
        }
    }

    /// `consequences-on-record`.
    fn consequences(&self, r: &Record, e: &Expect<'_>, v: &mut Violations) {
        const C: &str = "consequences-on-record";
        let count = |what: &str| self.recoveries.iter().filter(|x| x.what == what).count();
        let resumed = r.events.iter().filter(|x| x.event == "resumed").count();
        let world_restarts = count("restart world (resume)");
        if resumed != world_restarts {
            v.push(
                C,
                format!("{world_restarts} world restarts, {resumed} resumed events"),
            );
        }
        // A monitor killed again before its first snapshot resumes from the same old one:
        // its two restarts leave one gap. Each kill lies in a gap.
        let monitor_restarts = count("restart monitor (resume)");
        // `lost` gaps are the rows' invariant's (`rows-complete`).
        let gaps: Vec<_> = r
            .summary
            .monitor_gaps
            .iter()
            .filter(|g| g.kind == GapKind::Down)
            .collect();
        if gaps.len() > monitor_restarts || (monitor_restarts > 0 && gaps.is_empty()) {
            v.push(
                C,
                format!(
                    "{monitor_restarts} monitor restarts, {} monitor gaps",
                    gaps.len()
                ),
            );
        }
        for d in &self.done {
            if d.fault.action != Action::Kill || d.fault.target != Target::One(Process::Monitor) {
                continue;
            }
            let t = d.t_s;
            if !gaps
                .iter()
                .any(|g| g.from_t_s <= t + 0.5 && g.to_t_s + 0.5 >= t)
            {
                v.push(C, format!("`{}`: no monitor gap around t = {t} s", d.fault));
            }
        }
        let of_agent = |id: u32, events: &[&str], from_ms: u64| {
            r.events.iter().find(|x| {
                x.agent == Some(id)
                    && events.contains(&x.event.as_str())
                    && x.wall_ms + TOLERANCE_MS >= from_ms
            })
        };
        let ran_on = |from_ms: u64| from_ms.saturating_add(END_SLACK_MS) < self.finished_ms;
        let joined_between = |id: u32, from_ms: u64, to_ms: u64| {
            r.events.iter().any(|x| {
                x.agent == Some(id)
                    && (x.event == "joined" || x.event == "rejoined")
                    && x.wall_ms + TOLERANCE_MS >= from_ms
                    && x.wall_ms <= to_ms + TOLERANCE_MS
            })
        };
        // The kills of agent `id`'s process, at their wall times, with when it restarted.
        let kills_of = |id: u32| {
            self.done
                .iter()
                .filter(|d| d.fault.action == Action::Kill)
                .flat_map(move |d| {
                    d.hits
                        .iter()
                        .zip(&d.recovered_ms)
                        .filter_map(move |(hit, rec)| match hit {
                            Hit::Agents(ids) if ids.contains(&id) => Some((d.wall_ms, *rec)),
                            _ => None,
                        })
                })
        };
        // A kill that finds agent `id` restarted but not joined yet: a loaded machine may
        // start the new process more slowly than a fast lockstep run reaches its next
        // fault. Its process had no session, so it can neither die nor have rejoined.
        let unjoined_at = |id: u32, at_ms: u64| {
            kills_of(id).any(|(_, restarted)| {
                restarted.is_some_and(|r| r < at_ms && !joined_between(id, r, at_ms))
            })
        };
        // A restart whose process a later kill ended before it joined: no rejoin is due.
        let killed_before_joining = |id: u32, restarted_ms: u64| {
            kills_of(id).any(|(kill_ms, _)| {
                kill_ms > restarted_ms && !joined_between(id, restarted_ms, kill_ms)
            })
        };
        // Spans in which the world was down or waiting for the monitor.
        let outages: Vec<(u64, u64)> = self
            .done
            .iter()
            .filter(|d| {
                matches!(
                    d.fault.target,
                    Target::One(Process::World | Process::Monitor)
                )
            })
            .map(|d| {
                let until = d.recovered_ms[0].map_or(u64::MAX, |t| t + END_SLACK_MS);
                (d.wall_ms.saturating_sub(END_SLACK_MS), until)
            })
            .collect();
        // Half the lease parts a kill's deaths (the token goes with the connection at once)
        // from a hang's (the token goes when the lease runs out).
        let half_lease_ms = e.lease_ms / 2;
        for d in &self.done {
            let f = d.fault;
            let watched_until = d.wall_ms + e.lease_ms + 2000;
            // Neither the world nor the monitor was hit around this fault: the deaths of
            // its agents are its own, and come when its kind of fault makes them come.
            let quiet = outages
                .iter()
                .all(|&(a, b)| b < d.wall_ms || a > watched_until);
            let hang_ms = f.recover_after_s.map(|s| s * 1000.0);
            let long = hang_ms.is_none_or(|ms| ms >= (e.lease_ms + 1000) as f64);
            let short = hang_ms.is_some_and(|ms| ms < half_lease_ms as f64);
            for (k, hit) in d.hits.iter().enumerate() {
                let Hit::Agents(ids) = hit else { continue };
                let recovered = d.recovered_ms[k];
                // The deaths of this process's agents of this fault, to see them together.
                let mut deaths_ms = Vec::new();
                for id in ids.clone() {
                    let who = agent_of(id, ids);
                    let death = of_agent(id, &["died"], d.wall_ms);
                    if f.action == Action::Kill && ran_on(d.wall_ms) && !unjoined_at(id, d.wall_ms)
                    {
                        match death {
                            Some(x) if quiet => {
                                deaths_ms.push(x.wall_ms);
                                if x.wall_ms > d.wall_ms + half_lease_ms {
                                    v.push(
                                        C,
                                        format!(
                                            "`{f}`: {who} died {} ms after the kill, later than \
                                             half its lease ({half_lease_ms} ms)",
                                            x.wall_ms - d.wall_ms
                                        ),
                                    );
                                }
                            }
                            Some(_) => {}
                            None if quiet => v.push(C, format!("`{f}`: {who} did not die")),
                            None => {
                                if of_agent(id, &["rejoined", "joined"], d.wall_ms).is_none() {
                                    v.push(C, format!("`{f}`: {who} neither died nor rejoined"));
                                }
                            }
                        }
                    }
                    if f.action == Action::Stop && long && quiet && ran_on(watched_until) {
                        match death {
                            None => v.push(
                                C,
                                format!(
                                    "`{f}`: {who} hung past its lease ({} ms) was not declared \
                                     dead",
                                    e.lease_ms
                                ),
                            ),
                            Some(x) if x.wall_ms + TOLERANCE_MS < d.wall_ms + half_lease_ms => {
                                deaths_ms.push(x.wall_ms);
                                v.push(
                                    C,
                                    format!(
                                        "`{f}`: {who} died {} ms after the stop, sooner than \
                                         half its lease ({half_lease_ms} ms)",
                                        x.wall_ms.saturating_sub(d.wall_ms)
                                    ),
                                )
                            }
                            Some(x)
                                if recovered.is_some_and(|at| x.wall_ms > at + TOLERANCE_MS) =>
                            {
                                deaths_ms.push(x.wall_ms);
                                v.push(
                                    C,
                                    format!(
                                        "`{f}`: {who} was declared dead only after its cont \
                                         (seq {})",
                                        x.seq
                                    ),
                                )
                            }
                            Some(x) => deaths_ms.push(x.wall_ms),
                        }
                    }
                    if let (Action::Stop, true, true, Some(at)) =
                        (f.action, short, quiet, recovered)
                    {
                        // Up to the cont only: a fault right after it may kill the process.
                        let died = r.events.iter().find(|x| {
                            x.event == "died"
                                && x.agent == Some(id)
                                && x.wall_ms + TOLERANCE_MS >= d.wall_ms
                                && x.wall_ms < at
                        });
                        if let Some(x) = died {
                            v.push(
                                C,
                                format!(
                                    "`{f}`: {who} died (seq {}) of a hang shorter than half its \
                                     lease ({half_lease_ms} ms)",
                                    x.seq
                                ),
                            );
                        }
                    }
                    if let Some(at) = recovered {
                        let died = r.events.iter().any(|x| {
                            x.event == "died"
                                && x.agent == Some(id)
                                && x.wall_ms + TOLERANCE_MS >= d.wall_ms
                                && x.wall_ms <= at + TOLERANCE_MS
                        });
                        let must_rejoin = f.action == Action::Kill || died;
                        if must_rejoin
                            && ran_on(at)
                            && !killed_before_joining(id, at)
                            && of_agent(id, &["rejoined", "joined"], at).is_none()
                        {
                            v.push(C, format!("`{f}`: {who} did not rejoin after its recovery"));
                        }
                    }
                }
                // One process, one connection: its agents' tokens go together.
                if let (Some(first), Some(last)) = (deaths_ms.iter().min(), deaths_ms.iter().max())
                {
                    if last - first > half_lease_ms {
                        v.push(
                            C,
                            format!(
                                "`{f}`: the agents of its process (agents {}..{}) died {} ms \
                                 apart, more than half their lease ({half_lease_ms} ms)",
                                ids.start,
                                ids.end,
                                last - first
                            ),
                        );
                    }
                }
            }
        }
        self.explained(r, v);
        let died = r.events.iter().filter(|x| x.event == "died").count();
        let rejoined = r.events.iter().filter(|x| x.event == "rejoined").count() as u64;
        if r.summary.deaths.len() != died || r.summary.rejoins != rejoined {
            v.push(
                C,
                format!(
                    "summary.json has {} deaths and {} rejoins, events.csv {died} and {rejoined}",
                    r.summary.deaths.len(),
                    r.summary.rejoins
                ),
            );
        }
    }

    /// Every death of an agent follows a fault on it, every rejoin a recovery of it: by
    /// any time, an agent has died at most as often as it was hit, and rejoined at most
    /// as often as it was restarted or continued.
    fn explained(&self, r: &Record, v: &mut Violations) {
        let mut causes: BTreeMap<u32, (Vec<u64>, Vec<u64>)> = BTreeMap::new();
        for d in &self.done {
            for hit in &d.hits {
                if let Hit::Agents(ids) = hit {
                    for id in ids.clone() {
                        causes.entry(id).or_default().0.push(d.wall_ms);
                    }
                }
            }
        }
        for x in &self.recoveries {
            for &id in &x.agents {
                causes.entry(id).or_default().1.push(x.row.wall_ms);
            }
        }
        let mut seen: BTreeMap<(u32, bool), usize> = BTreeMap::new();
        for x in &r.events {
            let (Some(id), rejoin) = (x.agent, x.event == "rejoined") else {
                continue;
            };
            if !(rejoin || x.event == "died") {
                continue;
            }
            let n = seen.entry((id, rejoin)).or_default();
            *n += 1;
            let (hits, recoveries) = causes
                .get(&id)
                .map_or((&[][..], &[][..]), |(h, c)| (h.as_slice(), c.as_slice()));
            let before = if rejoin { recoveries } else { hits };
            let causes = before
                .iter()
                .filter(|&&t| t <= x.wall_ms + TOLERANCE_MS)
                .count();
            if *n > causes {
                let (what, cause) = if rejoin {
                    ("rejoined", "restart or continue")
                } else {
                    ("died", "fault")
                };
                v.push(
                    "consequences-on-record",
                    format!(
                        "agent {id} {what} (seq {}) {} times, after {causes} {cause}s of it",
                        x.seq, *n
                    ),
                );
            }
        }
    }
}

/// Every tick of the rows' grid has its rows, or lies in a `lost` gap; no tick has them
/// twice. The grid is walked as the monitor walks it when it sees every tick.
fn rows_complete(r: &Record, v: &mut Violations) {
    const R: &str = "rows-complete";
    let Some(grid) = r.summary.row_grid else {
        return;
    };
    let (total, dt_s) = (r.world.ticks_total, r.world.dt_s);
    let t_of = |tick: u64| tick as f64 * dt_s;
    let lost = |tick: u64| {
        let t = t_of(tick);
        r.summary
            .monitor_gaps
            .iter()
            .any(|g| g.kind == GapKind::Lost && g.from_t_s <= t + 1e-9 && t + 1e-9 < g.to_t_s)
    };
    let mut missing = Vec::new();
    let mut next_t_s = 0.0;
    let mut samples = r.sample_ticks.iter().peekable();
    for tick in 0..=total {
        let t = t_of(tick);
        if !(t + 1e-9 >= next_t_s || tick == total) {
            continue;
        }
        while next_t_s <= t + 1e-9 {
            next_t_s += grid.sample_every_s;
        }
        while samples.next_if(|&&s| s < tick).is_some() {}
        if samples.next_if(|&&s| s == tick).is_none() && !lost(tick) {
            missing.push(format!("timeseries.csv tick {tick} (t = {t} s)"));
        }
    }
    if let Some(w) = r.sample_ticks.windows(2).find(|w| w[1] <= w[0]) {
        v.push(
            R,
            format!("timeseries.csv has tick {} after tick {}", w[1], w[0]),
        );
    }
    let every = grid.trajectory_every_ticks.max(1);
    for tick in (0..total).step_by(every as usize).chain([total]) {
        let rows = r.trajectory_rows.get(&tick).copied().unwrap_or(0);
        if rows > r.summary.agents {
            v.push(
                R,
                format!(
                    "trajectories.csv has {rows} rows of tick {tick} for {} robots",
                    r.summary.agents
                ),
            );
        } else if rows < r.summary.agents && !lost(tick) {
            missing.push(format!(
                "trajectories.csv tick {tick} (t = {} s): {rows} of {} rows",
                t_of(tick),
                r.summary.agents
            ));
        }
    }
    if !missing.is_empty() {
        let shown: Vec<&str> = missing.iter().take(5).map(String::as_str).collect();
        v.push(
            R,
            format!(
                "{} grid ticks without their rows and in no lost monitor gap: {}{}",
                missing.len(),
                shown.join("; "),
                if missing.len() > shown.len() {
                    "; ..."
                } else {
                    ""
                }
            ),
        );
    }
}

fn same_as_without_faults(r: &Record, e: &Expect<'_>, v: &mut Violations) {
    let Some(reference) = e.without_faults else {
        return;
    };
    if !chaos::random::world_kills_only(e.faults) {
        return;
    }
    let world_kinds: Vec<&str> = DropKind::WORLD.iter().map(|k| k.summary_key()).collect();
    let comparable = |s: &Summary| {
        let mut value = serde_json::to_value(s).unwrap_or_default();
        if let Some(o) = value.as_object_mut() {
            o.remove("agent_pids");
            o.remove("wall");
            // The monitor's own rejections are not the run's outcome: a resumed world
            // publishes states again from its checkpoint's tick, which the monitor drops
            // as stale (three world kills within a second gave 9).
            if let Some(d) = o.get_mut("dropped").and_then(|d| d.as_object_mut()) {
                d.retain(|k, _| world_kinds.contains(&k.as_str()));
            }
        }
        value
    };
    let (a, b) = (comparable(&r.summary), comparable(reference));
    let (Some(a), Some(b)) = (a.as_object(), b.as_object()) else {
        return;
    };
    let differ: Vec<String> = a
        .iter()
        .filter(|(k, x)| b.get(*k) != Some(*x))
        .map(|(k, x)| {
            format!(
                "{k}: {x} against {}",
                b.get(k).unwrap_or(&Default::default())
            )
        })
        .collect();
    if !differ.is_empty() {
        v.push("same-as-without-faults", differ.join("; "));
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::Vector2;
    use nodswarm_monitor_core::aggregate::{DeathSummary, Gap, PatchSummary, RowGrid, WallClock};
    use nodswarm_protocol::{
        Death, EventKind, PatchTrash, RobotSnapshot, SafetyStats, WorldCounters,
    };

    use super::*;

    const PLAN: &str = "kill agent 1 at 1 s, restart after 0.5 s";

    fn event(seq: u64, tick: u64, wall_ms: u64, kind: EventKind) -> WorldEvent {
        WorldEvent {
            seq,
            tick,
            t_s: tick as f64 * 0.05,
            wall_ms,
            kind,
        }
    }

    fn line(
        seq: u64,
        tick: u64,
        wall_ms: u64,
        event: &str,
        agent: Option<u32>,
        detail: &str,
    ) -> EventLine {
        EventLine {
            seq,
            tick,
            t_s: tick as f64 * 0.05,
            wall_ms,
            event: event.into(),
            agent,
            detail: detail.into(),
        }
    }

    fn robot(id: u32, pid: u32, patch: Option<PatchId>) -> RobotSnapshot {
        RobotSnapshot {
            id,
            position: Vector2::new(0.7, 0.0),
            velocity: Vector2::zeros(),
            alive: true,
            pid: Some(pid),
            patch,
            collected: u64::from(id == 0),
            distance_m: 1.0,
            held_back_m: 0.0,
            switches: 0,
            time_in_patch_s: [1.0, 0.0],
            observations_lost: 0,
            commands_lost: 0,
        }
    }

    /// Two agents, three pieces of trash, agent 1 killed at 1 s and restarted 0.5 s
    /// later: a run that keeps every invariant, written out by hand.
    fn record() -> Record {
        let v = Vector2::new;
        let fault = |id, what: &str, wall_ms| EventKind::Fault {
            id,
            what: what.into(),
            agents: vec![1],
            wall_ms,
        };
        let world_log = vec![
            event(
                0,
                0,
                1000,
                EventKind::TrashPlaced {
                    patch: PatchId::One,
                    initial: true,
                    pieces: vec![v(0.6, 0.1), v(0.7, 0.2)],
                },
            ),
            event(
                1,
                0,
                1000,
                EventKind::TrashPlaced {
                    patch: PatchId::Two,
                    initial: true,
                    pieces: vec![v(-0.8, 0.0)],
                },
            ),
            event(
                2,
                0,
                1001,
                EventKind::Joined {
                    agent: 0,
                    pid: 100,
                    rejoin: false,
                },
            ),
            event(
                3,
                0,
                1002,
                EventKind::Joined {
                    agent: 1,
                    pid: 101,
                    rejoin: false,
                },
            ),
            event(4, 0, 1003, EventKind::Started { agents: 2 }),
            event(
                5,
                10,
                5000,
                EventKind::Pickup {
                    patch: PatchId::One,
                    agent: 0,
                    pieces: vec![v(0.6, 0.1)],
                },
            ),
            event(
                6,
                20,
                10_030,
                fault(1, "kill agent 1 at t = 1.00 s", 10_000),
            ),
            event(7, 20, 10_004, EventKind::Died { agent: 1 }),
            event(8, 20, 10_540, fault(2, "restart agent 1", 10_520)),
            event(
                9,
                20,
                10_560,
                EventKind::Joined {
                    agent: 1,
                    pid: 102,
                    rejoin: true,
                },
            ),
            event(10, 40, 20_000, EventKind::Finished),
        ];
        let events = vec![
            line(0, 0, 1000, "trash-initial", None, "2 in patch 1"),
            line(1, 0, 1000, "trash-initial", None, "1 in patch 2"),
            line(2, 0, 1001, "joined", Some(0), "pid 100"),
            line(3, 0, 1002, "joined", Some(1), "pid 101"),
            line(4, 0, 1003, "started", None, "2 agents"),
            line(5, 10, 5000, "pickup", Some(0), "1 in patch 1"),
            line(
                6,
                20,
                10_000,
                "fault",
                Some(1),
                "kill agent 1 at t = 1.00 s",
            ),
            line(7, 20, 10_004, "died", Some(1), ""),
            line(8, 20, 10_520, "fault", Some(1), "restart agent 1"),
            line(9, 20, 10_560, "rejoined", Some(1), "pid 102"),
            line(10, 40, 20_000, "finished", None, ""),
        ];
        let patches = [
            PatchTrash {
                initial: 2,
                added: 0,
                collected: 1,
                remaining: 1,
            },
            PatchTrash {
                initial: 1,
                added: 0,
                collected: 0,
                remaining: 1,
            },
        ];
        let world = WorldState {
            run_id: 1,
            tick: 40,
            t_s: 2.0,
            ticks_total: 40,
            dt_s: 0.05,
            finished: true,
            arena: nodswarm_protocol::ArenaGeometry {
                half_width_m: 1.5,
                half_height_m: 1.0,
                patches: nodswarm_protocol::PatchGeometry {
                    inner_x_m: 0.5,
                    outer_x_m: 1.0,
                    half_height_m: 0.75,
                },
            },
            patches,
            robots: vec![robot(0, 100, Some(PatchId::One)), robot(1, 102, None)],
            deaths: vec![Death {
                agent: 1,
                t_s: 1.0,
                tick: 20,
            }],
            counters: WorldCounters {
                rejoins: 1,
                ..Default::default()
            },
            safety: SafetyStats::default(),
        };
        let summary = Summary {
            finished: true,
            interrupted_at_tick: None,
            sim_time_s: 2.0,
            ticks: 40,
            agents: 2,
            agents_alive: 2,
            agent_pids: vec![Some(100), Some(102)],
            switches_total: 0,
            trash_initial_total: 3,
            trash_added_total: 0,
            trash_collected_total: 1,
            trash_remaining_total: 2,
            patches: vec![
                PatchSummary {
                    id: 1,
                    agents_at_end: 1,
                    initial: 2,
                    added: 0,
                    collected: 1,
                    remaining: 1,
                },
                PatchSummary {
                    id: 2,
                    agents_at_end: 0,
                    initial: 1,
                    added: 0,
                    collected: 0,
                    remaining: 1,
                },
            ],
            deaths: vec![DeathSummary { agent: 1, t_s: 1.0 }],
            missed_commands: 0,
            rejoins: 1,
            observations_lost_total: 0,
            commands_lost_total: 0,
            min_pair_distance_m: None,
            safety_violations: 0,
            infeasible_solves: 0,
            // The monitor's own rejections sit beside the world's counts.
            dropped: DropKind::WORLD
                .into_iter()
                .map(|k| (k.summary_key().to_owned(), 0))
                .chain([("inconsistent_state".to_owned(), 2)])
                .collect(),
            monitor_gaps: Vec::new(),
            monitor_recovered: Vec::new(),
            row_grid: Some(RowGrid {
                sample_every_s: 1.0,
                trajectory_every_ticks: 10,
            }),
            arena: world.arena,
            wall: WallClock::default(),
        };
        let piece = |x, y, patch, picked| Piece {
            x,
            y,
            patch,
            placed_t_s: 0.0,
            picked,
        };
        Record {
            summary,
            events,
            trash: vec![
                piece(0.6, 0.1, PatchId::One, Some((0.5, 0))),
                piece(0.7, 0.2, PatchId::One, None),
                piece(-0.8, 0.0, PatchId::Two, None),
            ],
            world,
            world_log,
            // dt = 0.05 s: a sample a second, trajectories every 10 ticks, 2 robots.
            sample_ticks: vec![0, 20, 40],
            trajectory_rows: [0, 10, 20, 30, 40].into_iter().map(|t| (t, 2)).collect(),
        }
    }

    #[test]
    fn a_grid_tick_without_its_rows_breaks_rows_complete_unless_a_lost_gap_holds_it() {
        let mut r = record();
        r.sample_ticks = vec![0, 40];
        r.trajectory_rows.insert(30, 1);
        let rows = |r: &Record| {
            let mut v = Violations::default();
            rows_complete(r, &mut v);
            v.0
        };
        let found = rows(&r);
        assert_eq!(found.len(), 1, "{found:?}");
        assert!(
            found[0].detail.contains("timeseries.csv tick 20")
                && found[0].detail.contains("trajectories.csv tick 30")
                && found[0].detail.starts_with("2 grid ticks"),
            "{found:?}"
        );
        // A `down` gap does not excuse missing rows (the ring should have given them back),
        // a `lost` one does.
        r.summary.monitor_gaps = vec![Gap {
            from_t_s: 0.95,
            to_t_s: 1.6,
            kind: GapKind::Down,
        }];
        assert_eq!(rows(&r).len(), 1);
        r.summary.monitor_gaps[0].kind = GapKind::Lost;
        assert!(rows(&r).is_empty(), "{:?}", rows(&r));
        // Rows twice are broken too.
        r.trajectory_rows.insert(10, 4);
        r.sample_ticks = vec![0, 20, 20, 40];
        let found = rows(&r);
        assert_eq!(found.len(), 2, "{found:?}");
    }

    fn violations(r: &Record, plan: &str) -> Vec<&'static str> {
        let faults = chaos::parse(plan).expect("plan");
        let found = check(
            r,
            &Expect {
                faults: &faults,
                lease_ms: 1000,
                agents_per_process: 1,
                without_faults: None,
            },
        );
        found.iter().map(|v| v.invariant).collect()
    }

    #[test]
    fn a_run_that_keeps_every_invariant_breaks_none() {
        let r = record();
        let faults = chaos::parse(PLAN).expect("plan");
        let found = check(
            &r,
            &Expect {
                faults: &faults,
                lease_ms: 1000,
                agents_per_process: 1,
                without_faults: Some(&r.summary),
            },
        );
        assert_eq!(found, vec![]);
    }

    #[test]
    fn a_restarted_agent_killed_again_before_it_joined_owes_no_rejoin_and_no_death() {
        // Agent 1 is killed, restarted, and killed again before its new process joined
        // (a loaded machine started it more slowly than the run reached the next fault):
        // that process had no session, so it neither rejoins nor dies.
        let mut r = record();
        let second = |wall_ms| EventKind::Fault {
            id: 3,
            what: "kill agent 1 at t = 1.50 s".into(),
            agents: vec![1],
            wall_ms,
        };
        r.world_log.truncate(9);
        r.world_log.push(event(9, 30, 10_560, second(10_550)));
        r.world_log.push(event(10, 40, 20_000, EventKind::Finished));
        r.events.truncate(9);
        r.events.push(line(
            9,
            30,
            10_550,
            "fault",
            Some(1),
            "kill agent 1 at t = 1.50 s",
        ));
        r.events.push(line(10, 40, 20_000, "finished", None, ""));
        let faults =
            chaos::parse("kill agent 1 at 1 s, restart after 0.5 s; kill agent 1 at 1.5 s")
                .expect("plan");
        let found = check(
            &r,
            &Expect {
                faults: &faults,
                lease_ms: 1000,
                agents_per_process: 1,
                without_faults: None,
            },
        );
        assert!(
            !found
                .iter()
                .any(|v| v.invariant == "consequences-on-record" && v.detail.contains("agent 1")),
            "{found:?}"
        );
    }

    #[test]
    fn a_hole_or_a_repeat_in_the_event_seqs_is_flagged() {
        let mut r = record();
        r.events.remove(5);
        let found = violations(&r, PLAN);
        assert!(found.contains(&"event-seqs"), "{found:?}");
        assert!(found.contains(&"events-match-world-log"), "{found:?}");
        let mut r = record();
        let again = r.events[5].clone();
        r.events.insert(6, again);
        assert!(violations(&r, PLAN).contains(&"event-seqs"));
    }

    #[test]
    fn trash_that_is_not_conserved_is_flagged() {
        let mut r = record();
        r.summary.patches[1].remaining = 0;
        r.summary.trash_remaining_total = 1;
        assert!(violations(&r, PLAN).contains(&"trash-conserved"));
        let mut r = record();
        r.world.patches[0].added = 5;
        let found = violations(&r, PLAN);
        assert!(found.contains(&"trash-conserved"), "{found:?}");
        assert!(found.contains(&"trash-ledger"), "{found:?}");
    }

    #[test]
    fn totals_that_differ_from_the_world_s_checkpoint_are_flagged() {
        // Balanced, but not what the world counted.
        let mut r = record();
        r.summary.trash_collected_total = 2;
        r.summary.trash_remaining_total = 1;
        r.summary.patches[0].collected = 2;
        r.summary.patches[0].remaining = 0;
        let found = violations(&r, PLAN);
        assert!(
            !found.is_empty() && found.iter().all(|v| *v == "totals-match-world"),
            "{found:?}"
        );
        let mut r = record();
        r.summary.switches_total = 3;
        r.summary.deaths.clear();
        let found = violations(&r, PLAN);
        assert!(found.contains(&"totals-match-world"), "{found:?}");
        assert!(found.contains(&"consequences-on-record"), "{found:?}");
    }

    #[test]
    fn a_fault_or_a_recovery_missing_from_the_record_is_flagged() {
        let r = record();
        let found = violations(
            &r,
            &format!("{PLAN}; kill monitor at 1.5 s, restart after 1 s"),
        );
        assert!(found.contains(&"faults-on-record"), "{found:?}");
        // The restart on record came 0.52 s after the kill: too early for this plan.
        let found = violations(&r, "kill agent 1 at 1 s, restart after 2 s");
        assert!(found.contains(&"recoveries-on-record"), "{found:?}");
        // A death nobody caused.
        let found = violations(&r, "kill agent 0 at 1 s, restart after 0.5 s");
        assert!(found.contains(&"faults-on-record"), "{found:?}");
        assert!(found.contains(&"consequences-on-record"), "{found:?}");
    }

    #[test]
    fn a_world_only_plan_must_end_as_the_run_without_faults() {
        let mut r = record();
        let reference = r.summary.clone();
        r.summary.switches_total = 1;
        let faults = chaos::parse("kill world at 1 s, restart after 1 s").expect("plan");
        let found = check(
            &r,
            &Expect {
                faults: &faults,
                lease_ms: 1000,
                agents_per_process: 1,
                without_faults: Some(&reference),
            },
        );
        assert!(
            found.iter().any(|v| v.invariant == "same-as-without-faults"
                && v.detail.starts_with("switches_total: 1 against 0")),
            "{found:?}"
        );
    }

    /// States a resumed world publishes again are dropped by the monitor as stale: the
    /// monitor's kinds of `dropped` may differ, the world's may not.
    #[test]
    fn a_world_only_plan_may_differ_in_the_monitors_drops_only() {
        let mut r = record();
        let reference = r.summary.clone();
        let faults = chaos::parse("kill world at 1 s, restart after 1 s").expect("plan");
        let expect = Expect {
            faults: &faults,
            lease_ms: 1000,
            agents_per_process: 1,
            without_faults: Some(&reference),
        };
        r.summary.dropped.insert("stale_state".into(), 9);
        let found = check(&r, &expect);
        assert!(
            !found
                .iter()
                .any(|v| v.invariant == "same-as-without-faults"),
            "{found:?}"
        );
        r.summary.dropped.insert("stale_tick".into(), 1);
        let found = check(&r, &expect);
        assert!(
            found.iter().any(|v| v.invariant == "same-as-without-faults"
                && v.detail.contains("stale_tick")),
            "{found:?}"
        );
    }

    /// Four agents, two per process: agent 1 killed at 1 s (its process, agents 0 and 1,
    /// dies and comes back 0.5 s later), agent 2 hung at 1.5 s for 3 s, past a 1 s lease
    /// (agents 2 and 3 die after the lease and rejoin after the cont).
    const SHARED_PLAN: &str =
        "kill agent 1 at 1 s, restart after 0.5 s; stop agent 2 at 1.5 s, cont after 3 s";

    /// The run of `SHARED_PLAN`, its event log first changed by `edit`; everything else
    /// (seqs, `events.csv`, deaths and rejoins of the checkpoint and the summary) follows
    /// from the log, as in a real run.
    fn shared_record(edit: impl FnOnce(&mut Vec<WorldEvent>)) -> Record {
        let mut r = record();
        let fault = |id, what: &str, agents: Vec<u32>, wall_ms| EventKind::Fault {
            id,
            what: what.into(),
            agents,
            wall_ms,
        };
        let joined = |agent, pid, rejoin| EventKind::Joined { agent, pid, rejoin };
        let mut log = r.world_log[..2].to_vec();
        log.extend([
            event(0, 0, 1001, joined(0, 100, false)),
            event(0, 0, 1001, joined(1, 100, false)),
            event(0, 0, 1002, joined(2, 101, false)),
            event(0, 0, 1002, joined(3, 101, false)),
            event(0, 0, 1003, EventKind::Started { agents: 4 }),
            r.world_log[5].clone(),
            event(
                0,
                20,
                10_030,
                fault(
                    1,
                    "kill agent 1 (its process, agents 0..2) at t = 1.00 s",
                    vec![0, 1],
                    10_000,
                ),
            ),
            event(0, 20, 10_004, EventKind::Died { agent: 0 }),
            event(0, 20, 10_005, EventKind::Died { agent: 1 }),
            event(
                0,
                20,
                10_540,
                fault(2, "restart agents 0..2", vec![0, 1], 10_520),
            ),
            event(0, 20, 10_560, joined(0, 102, true)),
            event(0, 20, 10_561, joined(1, 102, true)),
            event(
                0,
                30,
                12_010,
                fault(
                    3,
                    "stop agent 2 (its process, agents 2..4) at t = 1.50 s",
                    vec![2, 3],
                    12_000,
                ),
            ),
            event(0, 30, 12_900, EventKind::Died { agent: 2 }),
            event(0, 30, 12_901, EventKind::Died { agent: 3 }),
            event(
                0,
                30,
                15_010,
                fault(4, "cont agents 2..4", vec![2, 3], 15_000),
            ),
            event(0, 30, 15_100, joined(2, 101, true)),
            event(0, 30, 15_101, joined(3, 101, true)),
            event(0, 40, 30_000, EventKind::Finished),
        ]);
        edit(&mut log);
        for (seq, e) in log.iter_mut().enumerate() {
            e.seq = seq as u64;
        }
        let deaths: Vec<Death> = log
            .iter()
            .filter_map(|e| match e.kind {
                EventKind::Died { agent } => Some(Death {
                    agent,
                    t_s: e.t_s,
                    tick: e.tick,
                }),
                _ => None,
            })
            .collect();
        let rejoins = log
            .iter()
            .filter(|e| matches!(e.kind, EventKind::Joined { rejoin: true, .. }))
            .count() as u64;
        r.events = log
            .iter()
            .map(|e| EventLine::from(&EventRow::new(e)))
            .collect();
        r.world_log = log;
        r.world.robots = vec![
            robot(0, 102, Some(PatchId::One)),
            robot(1, 102, None),
            robot(2, 101, None),
            robot(3, 101, None),
        ];
        r.world.deaths = deaths.clone();
        r.world.counters.rejoins = rejoins;
        r.summary.agents = 4;
        r.summary.agents_alive = 4;
        for rows in r.trajectory_rows.values_mut() {
            *rows = 4;
        }
        r.summary.agent_pids = vec![Some(102), Some(102), Some(101), Some(101)];
        r.summary.deaths = deaths
            .iter()
            .map(|d| DeathSummary {
                agent: d.agent,
                t_s: d.t_s,
            })
            .collect();
        r.summary.rejoins = rejoins;
        r
    }

    /// Every violation of `r` under `plan` with two agents per process and a 1 s lease.
    fn shared_violations(r: &Record, plan: &str) -> Vec<Violation> {
        let faults = chaos::parse(plan).expect("plan");
        check(
            r,
            &Expect {
                faults: &faults,
                lease_ms: 1000,
                agents_per_process: 2,
                without_faults: None,
            },
        )
    }

    /// Whether `found` holds a violation of `invariant` whose detail contains `text`.
    fn names(found: &[Violation], invariant: &str, text: &str) -> bool {
        found
            .iter()
            .any(|v| v.invariant == invariant && v.detail.contains(text))
    }

    #[test]
    fn every_agent_of_a_killed_or_hung_process_dying_and_rejoining_breaks_nothing() {
        assert_eq!(
            shared_violations(&shared_record(|_| {}), SHARED_PLAN),
            vec![]
        );
        // `kill 2 agents` that drew agents of both processes hit them both, once each.
        let r = shared_record(|log| {
            log.truncate(7);
            let both = EventKind::Fault {
                id: 1,
                what: "kill 2 agents (their processes, agents 0..2, 2..4) at t = 1.00 s".into(),
                agents: vec![0, 1, 2, 3],
                wall_ms: 10_000,
            };
            log.push(event(0, 20, 10_030, both));
            log.extend((0..4).map(|agent| event(0, 20, 10_004, EventKind::Died { agent })));
            log.push(event(0, 40, 30_000, EventKind::Finished));
        });
        assert_eq!(shared_violations(&r, "kill 2 agents at 1 s"), vec![]);
    }

    #[test]
    fn one_agent_of_a_killed_process_that_does_not_die_is_named() {
        // Agent 0 shared agent 1's process, yet neither died nor rejoined.
        let r = shared_record(|log| {
            log.retain(|e| {
                !matches!(
                    e.kind,
                    EventKind::Died { agent: 0 }
                        | EventKind::Joined {
                            agent: 0,
                            rejoin: true,
                            ..
                        }
                )
            })
        });
        let found = shared_violations(&r, SHARED_PLAN);
        assert!(!found.is_empty());
        assert!(
            found
                .iter()
                .all(|v| v.invariant == "consequences-on-record"),
            "{found:?}"
        );
        assert!(
            names(
                &found,
                "consequences-on-record",
                "`kill agent 1 at 1 s, restart after 0.5 s`: agent 0 of its process (agents \
                 0..2) did not die"
            ),
            "{found:?}"
        );
        assert!(
            names(
                &found,
                "consequences-on-record",
                "agent 0 of its process (agents 0..2) did not rejoin"
            ),
            "{found:?}"
        );
    }

    #[test]
    fn one_agent_of_a_hung_process_that_outlives_the_lease_is_named() {
        let r =
            shared_record(|log| log.retain(|e| !matches!(e.kind, EventKind::Died { agent: 2 })));
        let found = shared_violations(&r, SHARED_PLAN);
        assert!(
            names(
                &found,
                "consequences-on-record",
                "agent 2 of its process (agents 2..4) hung past its lease (1000 ms) was not \
                 declared dead"
            ),
            "{found:?}"
        );
    }

    #[test]
    fn deaths_at_the_wrong_time_for_their_fault_or_apart_from_their_process_are_flagged() {
        // Agent 1 dies a second after the kill (a lease's death, not a kill's), 1 s after
        // agent 0; agents 2 and 3 die 0.1 s into the hang (a kill's death, not a lease's).
        let r = shared_record(|log| {
            for e in log.iter_mut() {
                match e.kind {
                    EventKind::Died { agent: 1 } => e.wall_ms = 11_000,
                    EventKind::Died { agent: 2 | 3 } => e.wall_ms = 12_100,
                    _ => {}
                }
            }
        });
        let found = shared_violations(&r, SHARED_PLAN);
        for text in [
            "agent 1 of its process (agents 0..2) died 1000 ms after the kill, later than half \
             its lease (500 ms)",
            "the agents of its process (agents 0..2) died 996 ms apart",
            "agent 2 of its process (agents 2..4) died 100 ms after the stop, sooner than half \
             its lease (500 ms)",
            "agent 3 of its process (agents 2..4) died 100 ms after the stop",
        ] {
            assert!(
                names(&found, "consequences-on-record", text),
                "{text}: {found:?}"
            );
        }
        // A hang shorter than half the lease kills nobody.
        let r = shared_record(|log| {
            for e in log.iter_mut() {
                if let EventKind::Fault { id: 4, wall_ms, .. } = &mut e.kind {
                    *wall_ms = 12_300;
                }
                if let EventKind::Died { agent: 2 | 3 } = e.kind {
                    e.wall_ms = 12_200;
                }
            }
        });
        let found = shared_violations(
            &r,
            "kill agent 1 at 1 s, restart after 0.5 s; stop agent 2 at 1.5 s, cont after 0.3 s",
        );
        assert!(
            names(
                &found,
                "consequences-on-record",
                "agent 2 of its process (agents 2..4) died (seq"
            ),
            "{found:?}"
        );
    }

    #[test]
    fn a_fault_or_recovery_that_names_part_of_a_process_is_flagged() {
        // The kill's report names agent 1 alone, the restart brings back agent 0 alone.
        let r = shared_record(|log| {
            for e in log.iter_mut() {
                if let EventKind::Fault { id, agents, .. } = &mut e.kind {
                    match id {
                        1 => *agents = vec![1],
                        2 => *agents = vec![0],
                        _ => {}
                    }
                }
            }
        });
        let found = shared_violations(&r, SHARED_PLAN);
        assert!(
            names(&found, "faults-on-record", "hit agents [1]"),
            "{found:?}"
        );
        assert!(
            names(&found, "recoveries-on-record", "no `restart agents 0..2`"),
            "{found:?}"
        );
        // The run of shared processes is not one of a process per agent.
        let faults = chaos::parse(SHARED_PLAN).expect("plan");
        let found = check(
            &shared_record(|_| {}),
            &Expect {
                faults: &faults,
                lease_ms: 1000,
                agents_per_process: 1,
                without_faults: None,
            },
        );
        assert!(
            names(
                &found,
                "faults-on-record",
                "reports `kill agent 1 (its process"
            ),
            "{found:?}"
        );
    }

    #[test]
    fn agents_make_whole_processes_only_all_of_each_once_in_order() {
        let hosts = crate::config::split_ids(5, 2);
        assert_eq!(whole_processes(&hosts, &[0, 1, 4]), Some(vec![0..2, 4..5]));
        assert_eq!(whole_processes(&hosts, &[]), Some(vec![]));
        for agents in [
            &[1][..],
            &[0],
            &[0, 1, 0, 1],
            &[2, 3, 0, 1],
            &[0, 1, 3],
            &[7],
        ] {
            assert_eq!(whole_processes(&hosts, agents), None, "{agents:?}");
        }
    }

    #[test]
    fn events_csv_reads_back_as_written() {
        let rows = record().events;
        assert_eq!(tables::parse::<EventLine>(&tables::render(&rows)), Ok(rows));
    }
}
