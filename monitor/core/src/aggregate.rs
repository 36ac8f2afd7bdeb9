//! The aggregator: everything the monitor knows, composed of the time series (`series`),
//! the trajectory store (`trajectory`), the trash ledger (`ledger`), the event feed
//! (`feed`), what the confirmed log says (`tally`) and the gap tracker (`gaps`), plus the
//! newest world state and telemetry, from which it computes the allocation, the live
//! statistics and the summary (`summary`). Everything in `Summary` comes from the world's
//! authoritative snapshot, so two runs with the same scenario and seed give the same
//! summary however the processes were scheduled; the telemetry only adds the agents'
//! opinions to the time series and the live statistics.
//!
//! Every input is checked first (`vetting`): what no real world or agent sends is dropped
//! and counted by kind (`dropped` in the summary), and a state that says the run is over
//! is held until the world's log confirms the end. No clock, no I/O: what it renders is
//! text (`tables`).

use std::collections::BTreeMap;

use nodswarm_protocol::{
    DropKind, EventKind, EventLogChunk, PatchId, Telemetry, WorldEvent, WorldState,
};
use serde::{Deserialize, Serialize};

pub use crate::gaps::{Gap, GapKind, Recovered};
pub use crate::ledger::Piece;
pub use crate::series::{Allocation, Sample};
use crate::summary::{DeathSummary, PatchSummary, RowGrid, Stats, Summary, WallClock};

use crate::feed::{Change, EventFeed};
use crate::gaps::GapTracker;
use crate::ledger::TrashLedger;
use crate::opinions::OpinionHistory;
use crate::series::TimeSeries;
use crate::tables::{AgentRow, EventRow, StreamedRows};
use crate::tally::LogTally;
use crate::trajectory::{Trajectories, SETTLE_TICKS};
use crate::vetting::{self, RunFacts};
use crate::view::{self, Frame};

/// The kinds of input the monitor drops, in the order of `summary.json`'s `dropped`
/// (after the world's).
pub const MONITOR_DROPS: [DropKind; 8] = [
    DropKind::MalformedState,
    DropKind::MalformedEvent,
    DropKind::MalformedTelemetry,
    DropKind::StaleState,
    DropKind::InconsistentState,
    DropKind::ForgedEvent,
    DropKind::ImplausibleTelemetry,
    DropKind::LateStateAfterStall,
];

/// States that claim the end, held until the log confirms it: a forger sending many
/// pushes out only the oldest, and the world publishes its final state again at the end.
const HELD_MAX: usize = 4;

/// What became of one input.
#[must_use]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Taken (or a harmless repeat of something taken).
    Taken,
    /// A state claiming the end, kept until the world's log confirms it: the caller
    /// should ask the log.
    Held,
    /// Dropped and counted under this kind.
    Dropped(DropKind),
}

/// What one chunk of the world's log did.
#[must_use]
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct LogFill {
    /// Whether everything the log held when the chunk was cut is now confirmed.
    pub complete: bool,
    /// What the chunk showed to be forged (counted already).
    pub dropped: Vec<DropKind>,
}

/// Everything the monitor knows; it serializes whole, so that a restarted monitor continues
/// from its last snapshot.
#[derive(Debug, Default, Clone, Serialize, Deserialize)]
pub struct Aggregator {
    state: Option<WorldState>,
    /// Each agent's newest telemetry.
    telemetry: BTreeMap<u32, Telemetry>,
    series: TimeSeries,
    trajectories: Trajectories,
    ledger: TrashLedger,
    feed: EventFeed,
    gaps: GapTracker,
    /// What the confirmed log says.
    #[serde(default)]
    tally: LogTally,
    /// The run followed, from the first state taken.
    #[serde(default)]
    facts: Option<RunFacts>,
    /// States claiming the end, oldest first, until the log confirms it.
    #[serde(default)]
    held: Vec<WorldState>,
    /// Inputs dropped, by `DropKind::summary_key`.
    #[serde(default)]
    dropped: BTreeMap<String, u64>,
    /// The agents' recent opinions by tick, for the samples of states taken before the
    /// telemetry of the ticks before them.
    #[serde(default)]
    opinions: OpinionHistory,
    /// Ticks below this have their rows on disk already, written by an earlier monitor
    /// whose snapshot was lost (`adopt_rows`).
    #[serde(default)]
    rows_from_tick: u64,
}

/// The verdict on one event from the drops it caused.
fn verdict(dropped: Vec<DropKind>) -> Verdict {
    dropped
        .first()
        .map_or(Verdict::Taken, |&k| Verdict::Dropped(k))
}

impl Aggregator {
    /// Samples the time series every `sample_every_s` of simulated time and the
    /// trajectories every `trajectory_every_ticks` ticks.
    pub fn new(sample_every_s: f64, trajectory_every_ticks: u64) -> Self {
        Self {
            series: TimeSeries::new(sample_every_s),
            trajectories: Trajectories::new(trajectory_every_ticks),
            ..Self::default()
        }
    }

    pub fn state(&self) -> Option<&WorldState> {
        self.state.as_ref()
    }

    /// Whether the run's end is taken: a final state the log confirmed.
    pub fn is_finished(&self) -> bool {
        self.state.as_ref().is_some_and(|s| s.finished)
    }

    /// Whether the run ended interrupted and the aggregate has all of it: the log
    /// confirmed the world's `Interrupted` event, and the state taken is at its tick.
    pub fn is_interrupted(&self) -> bool {
        self.tally
            .interrupted_at()
            .is_some_and(|tick| self.state.as_ref().is_some_and(|s| s.tick == tick))
    }

    /// A state that passes the checks (`vetting`) replaces the older one; an older one
    /// (reordered, or forged) or an inconsistent one is dropped. One that claims the end
    /// is held until the log confirms it, then checked against the complete log. Samples
    /// are taken on the simulated-time grid, so the series does not depend on how often
    /// snapshots arrive.
    pub fn on_state(&mut self, state: WorldState) -> Verdict {
        if state.finished && !self.tally.finished_at(state.tick) {
            return self.hold(state);
        }
        let bounds = self.tally.bounds(state.tick);
        let checked = if state.finished {
            vetting::check_final(&state, self.facts.as_ref(), &bounds)
        } else {
            vetting::check_state(&state, self.facts.as_ref(), self.state.as_ref(), &bounds)
        };
        match checked {
            Ok(()) => {
                self.take_state(state);
                Verdict::Taken
            }
            // The bus's copy of a state taken from the ring after this monitor's stall.
            Err(DropKind::StaleState) if self.gaps.was_recovered(state.tick) => {
                self.trajectories.note_live(state.tick);
                self.drop_input(DropKind::LateStateAfterStall)
            }
            Err(kind) => self.drop_input(kind),
        }
    }

    /// A state the world's ring of recent states answered with, for a tick this monitor
    /// missed: checked and taken as a live one (a final state never comes so), but it
    /// leaves an open `down` gap open (the agents' telemetry of its tick was not seen).
    pub fn on_recovered_state(&mut self, state: WorldState) -> Verdict {
        if state.finished || self.state.as_ref().is_some_and(|n| state.tick <= n.tick) {
            return Verdict::Taken;
        }
        let bounds = self.tally.bounds(state.tick);
        match vetting::check_state(&state, self.facts.as_ref(), self.state.as_ref(), &bounds) {
            Ok(()) => {
                self.gaps.recovered(state.tick);
                self.take(state, false);
                Verdict::Taken
            }
            Err(kind) => self.drop_input(kind),
        }
    }

    /// Whether the world's ring should be asked for the ticks before `s`'s: `s` is past
    /// the tick needed next, and of the run followed (as far as the first state taken
    /// fixed it).
    pub fn wants_ring_before(&self, s: &WorldState) -> bool {
        s.tick > self.next_tick()
            && s.tick <= s.ticks_total
            && self.facts.as_ref().is_none_or(|f| f.fit(s))
    }

    /// Whether the confirmed log holds the `Finished` event at `tick`.
    pub fn end_confirmed_at(&self, tick: u64) -> bool {
        self.tally.finished_at(tick)
    }

    /// The tick the monitor needs next: the one after its newest state (before any, the
    /// first whose rows are not on disk).
    pub fn next_tick(&self) -> u64 {
        self.state
            .as_ref()
            .map_or(self.rows_from_tick, |s| s.tick + 1)
    }

    /// A fresh aggregate of a monitor that resumes without a usable snapshot, over the
    /// files an earlier monitor streamed: their rows stay, the new ones start after the
    /// last sample (`last_sample`, tick and time) and the last trajectory tick, and what
    /// happens from the older of the two until the next live state is a `down` gap.
    pub fn adopt_rows(
        &mut self,
        last_sample: Option<(u64, f64)>,
        last_trajectory: Option<(u64, f64)>,
    ) {
        if let Some((tick, t_s)) = last_sample {
            self.series.resume_after(tick, t_s);
        }
        if let Some((tick, _)) = last_trajectory {
            self.trajectories.resume_after(tick);
        }
        let older = match (last_sample, last_trajectory) {
            (Some(a), Some(b)) => Some(if a.0 <= b.0 { a } else { b }),
            (a, b) => a.or(b),
        };
        if let Some((tick, t_s)) = older {
            self.rows_from_tick = tick + 1;
            self.gaps.open(t_s);
        }
    }

    /// Keeps a state claiming an end the log has not confirmed, if it is of the run,
    /// consistent in itself and within what the log confirmed so far (not against the
    /// states before it: forged ones may have come first).
    fn hold(&mut self, state: WorldState) -> Verdict {
        let bounds = self.tally.bounds(state.tick);
        if let Err(kind) = vetting::check_final(&state, self.facts.as_ref(), &bounds) {
            return self.drop_input(kind);
        }
        if !self.held.contains(&state) {
            if self.held.len() >= HELD_MAX {
                self.held.remove(0);
            }
            self.held.push(state);
        }
        Verdict::Held
    }

    /// Once the log confirms the end: the newest held state that fits the complete log is
    /// taken, those that do not are dropped.
    fn resolve_held(&mut self, dropped: &mut Vec<DropKind>) {
        if self.held.is_empty() || !self.tally.is_finished() {
            return;
        }
        let mut chosen = None;
        for state in std::mem::take(&mut self.held).into_iter().rev() {
            let fits = self.tally.finished_at(state.tick)
                && vetting::check_final(
                    &state,
                    self.facts.as_ref(),
                    &self.tally.bounds(state.tick),
                )
                .is_ok();
            if !fits {
                dropped.push(DropKind::InconsistentState);
                self.count_drop(DropKind::InconsistentState);
            } else if chosen.is_none() {
                chosen = Some(state);
            }
        }
        if let Some(state) = chosen {
            self.take_state(state);
        }
    }

    /// Takes a checked live state: it closes an open `down` gap.
    fn take_state(&mut self, state: WorldState) {
        self.gaps.close(state.t_s);
        // A state right after ticks from the ring came by a query or ahead of the bus's
        // backlog: the telemetry of the ticks before it may still be queued behind that
        // backlog, so it does not settle them (the bus's own copies will).
        let live = state.tick == 0 || !self.gaps.was_recovered(state.tick - 1);
        self.take(state, live);
    }

    /// Takes a checked state; the first one fixes the run followed. A state past ticks
    /// whose rows no state brought records them as a `lost` gap.
    fn take(&mut self, state: WorldState, live: bool) {
        if self.facts.is_none() {
            self.facts = Some(RunFacts::of(&state));
        }
        let first_missing = self.next_tick();
        if state.tick > first_missing {
            let last_missing_t_s = (state.tick - 1) as f64 * state.dt_s;
            let rows_missing = self.series.is_due_by(last_missing_t_s)
                || self
                    .trajectories
                    .is_due_within(first_missing, state.tick - 1);
            if rows_missing {
                self.gaps.lost(first_missing as f64 * state.dt_s, state.t_s);
            }
        }
        let due = self.series.is_due(&state);
        self.trajectories.on_state(&state, live);
        self.state = Some(state);
        if due {
            let allocation = self.allocation();
            if let Some(s) = &self.state {
                // Live, the newest opinions are those before this tick; otherwise the
                // telemetry of the ticks before it is still to come.
                if live {
                    self.series.record(s, allocation);
                } else {
                    self.series.record_unsettled(s, allocation);
                }
            }
        }
        let floor = self.series.oldest_unsettled().unwrap_or(self.next_tick());
        self.opinions.forget_before(floor);
    }

    /// Telemetry of a robot of the run, with finite numbers, is taken; other telemetry
    /// (before any state, too) is dropped.
    pub fn on_telemetry(&mut self, t: Telemetry) -> Verdict {
        if let Err(kind) = vetting::check_telemetry(&t, self.facts.as_ref()) {
            return self.drop_input(kind);
        }
        self.trajectories.on_telemetry(&t);
        if t.tick <= self.next_tick().saturating_add(SETTLE_TICKS) {
            self.opinions.on_telemetry(&t);
        }
        let newer = self
            .telemetry
            .get(&t.agent)
            .is_none_or(|old| old.tick <= t.tick);
        if newer {
            self.telemetry.insert(t.agent, t);
        }
        Verdict::Taken
    }

    /// Counts one dropped input of `kind` (the shell's undecodable ones included).
    pub fn count_drop(&mut self, kind: DropKind) {
        *self
            .dropped
            .entry(kind.summary_key().to_owned())
            .or_insert(0) += 1;
    }

    /// How many inputs of `kind` this aggregate dropped.
    pub fn drops(&self, kind: DropKind) -> u64 {
        self.dropped.get(kind.summary_key()).copied().unwrap_or(0)
    }

    fn drop_input(&mut self, kind: DropKind) -> Verdict {
        self.count_drop(kind);
        Verdict::Dropped(kind)
    }

    /// The seq of the next event this aggregate needs.
    pub fn next_event_seq(&self) -> u64 {
        self.feed.next_seq()
    }

    /// The seq from which the world's log should be fetched (`on_log_chunk`): the first
    /// event the log has not confirmed.
    pub fn log_wanted_from(&self) -> u64 {
        self.feed.wanted_from()
    }

    /// Whether an event past a hole is waiting, or a taken one was contradicted: the
    /// caller should fetch the log and hand it over.
    pub fn missing_events(&self) -> bool {
        self.feed.has_hole()
    }

    /// The run's wall-clock figures from the world's own log: from its `started` event to
    /// its `finished` event (both stamped by the world, so a restarted monitor, which saw
    /// only the end, gets the whole run's time), once both are confirmed.
    pub fn world_wall_clock(&self) -> Option<WallClock> {
        let confirmed = usize::try_from(self.feed.verified()).unwrap_or(usize::MAX);
        let events = self
            .feed
            .events()
            .get(..confirmed)
            .unwrap_or(self.feed.events());
        let started = events
            .iter()
            .find(|e| matches!(e.kind, EventKind::Started { .. }))?;
        let finished = events
            .iter()
            .rev()
            .find(|e| matches!(e.kind, EventKind::Finished))?;
        let elapsed_s = finished.wall_ms.checked_sub(started.wall_ms)? as f64 / 1000.0;
        let ticks = finished.tick.saturating_sub(started.tick) as f64;
        Some(WallClock {
            elapsed_s,
            ticks_per_s: if elapsed_s > 0.0 {
                ticks / elapsed_s
            } else {
                0.0
            },
        })
    }

    /// A restarted monitor: what happens until the next state is a gap.
    pub fn mark_resumed(&mut self) {
        self.gaps.open(self.state.as_ref().map_or(0.0, |s| s.t_s));
    }

    /// Takes a published event in any order: an event seen before is ignored, one that
    /// contradicts what the feed holds or lies far beyond the log is dropped as forged,
    /// one past a hole waits until the hole is filled (`missing_events`), the rest are
    /// taken in seq order, to be confirmed by the log.
    pub fn on_event(&mut self, e: WorldEvent) -> Verdict {
        let change = self.feed.offer(e);
        verdict(self.follow(change))
    }

    /// Takes one event from the world's own log (`sim` hands every event so): the
    /// authority, which confirms or corrects what was published.
    pub fn on_logged_event(&mut self, e: WorldEvent) -> Verdict {
        let change = self.feed.offer_logged(e);
        verdict(self.follow(change))
    }

    /// Takes a chunk of the world's log, asked from `log_wanted_from`.
    pub fn on_log_chunk(&mut self, chunk: EventLogChunk) -> LogFill {
        self.feed.note_log_len(chunk.log_len);
        let got = chunk.events.len();
        let mut dropped = Vec::new();
        for e in chunk.events {
            let change = self.feed.offer_logged(e);
            dropped.extend(self.follow(change));
        }
        LogFill {
            complete: got == 0 || self.feed.verified() >= chunk.log_len,
            dropped,
        }
    }

    /// Brings the ledger and the tally up to what the feed took and confirmed, counts
    /// the forgeries, and takes a held final state once the end is confirmed.
    fn follow(&mut self, change: Change) -> Vec<DropKind> {
        if change.corrected {
            self.ledger = TrashLedger::default();
            for e in self.feed.events() {
                self.ledger.on_event(e);
            }
        } else {
            for e in self
                .feed
                .events()
                .get(change.taken_from..)
                .unwrap_or_default()
            {
                self.ledger.on_event(e);
            }
        }
        let from = usize::try_from(change.verified_from).unwrap_or(usize::MAX);
        let to = usize::try_from(self.feed.verified()).unwrap_or(usize::MAX);
        for e in self.feed.events().iter().take(to).skip(from) {
            self.tally.on_event(e);
        }
        let mut dropped = vec![DropKind::ForgedEvent; change.forged as usize];
        for _ in 0..change.forged {
            self.count_drop(DropKind::ForgedEvent);
        }
        if to > from {
            self.resolve_held(&mut dropped);
        }
        dropped
    }

    pub fn allocation(&self) -> Allocation {
        let mut a = Allocation::default();
        if let Some(s) = &self.state {
            for r in &s.robots {
                match r.patch {
                    Some(PatchId::One) => a.patch1 += 1,
                    Some(PatchId::Two) => a.patch2 += 1,
                    None => a.between += 1,
                }
            }
        }
        for t in self.telemetry.values() {
            if t.z > 0.0 {
                a.z_positive += 1;
            } else if t.z < 0.0 {
                a.z_negative += 1;
            }
        }
        a
    }

    /// Every piece of trash seen placed, with when and by whom it was picked up.
    pub fn pieces(&self) -> &[Piece] {
        self.ledger.pieces()
    }

    pub fn stats(&self, ticks_per_s: f64) -> Option<Stats> {
        let s = self.state.as_ref()?;
        let collected = [s.patches[0].collected, s.patches[1].collected];
        Some(Stats {
            tick: s.tick,
            ticks_total: s.ticks_total,
            t_s: s.t_s,
            finished: s.finished,
            agents: s.robots.len() as u32,
            agents_alive: s.robots.iter().filter(|r| r.alive).count() as u32,
            allocation: self.allocation(),
            switches_total: s.robots.iter().map(|r| r.switches).sum(),
            switches_per_agent: s.robots.iter().map(|r| r.switches).collect(),
            collected,
            remaining: [s.patches[0].remaining, s.patches[1].remaining],
            collection_rate_per_s: if s.t_s > 0.0 {
                (collected[0] + collected[1]) as f64 / s.t_s
            } else {
                0.0
            },
            ticks_per_s,
            deaths: s.deaths.len() as u32,
            missed_commands: s.counters.missed_commands,
        })
    }

    pub fn summary(&self, wall: WallClock) -> Option<Summary> {
        let s = self.state.as_ref()?;
        let c = s.counters;
        let world = DropKind::WORLD.into_iter().map(|k| (k, c.drops(k)));
        let monitor = MONITOR_DROPS.into_iter().map(|k| (k, self.drops(k)));
        let dropped = world
            .chain(monitor)
            .map(|(k, n)| (k.summary_key().to_owned(), n))
            .collect();
        Some(Summary {
            finished: s.finished,
            interrupted_at_tick: self.tally.interrupted_at(),
            sim_time_s: s.t_s,
            ticks: s.tick,
            agents: s.robots.len() as u32,
            agents_alive: s.robots.iter().filter(|r| r.alive).count() as u32,
            agent_pids: s.robots.iter().map(|r| r.pid).collect(),
            switches_total: s.robots.iter().map(|r| r.switches).sum(),
            trash_initial_total: s.patches.iter().map(|p| p.initial).sum(),
            trash_added_total: s.patches.iter().map(|p| p.added).sum(),
            trash_collected_total: s.patches.iter().map(|p| p.collected).sum(),
            trash_remaining_total: s.patches.iter().map(|p| p.remaining).sum(),
            patches: PatchId::ALL
                .iter()
                .map(|&p| {
                    let t = s.patches[p.index()];
                    PatchSummary {
                        id: p.number(),
                        agents_at_end: s.robots.iter().filter(|r| r.patch == Some(p)).count()
                            as u32,
                        initial: t.initial,
                        added: t.added,
                        collected: t.collected,
                        remaining: t.remaining,
                    }
                })
                .collect(),
            deaths: s
                .deaths
                .iter()
                .map(|d| DeathSummary {
                    agent: d.agent,
                    t_s: d.t_s,
                })
                .collect(),
            missed_commands: c.missed_commands,
            rejoins: c.rejoins,
            observations_lost_total: s.robots.iter().map(|r| r.observations_lost).sum(),
            commands_lost_total: s.robots.iter().map(|r| r.commands_lost).sum(),
            min_pair_distance_m: s.safety.min_pair_distance_m,
            safety_violations: s.safety.violation_ticks,
            infeasible_solves: s.safety.infeasible_solves,
            dropped,
            monitor_gaps: self.gaps.gaps().to_vec(),
            monitor_recovered: self.gaps.recovered_spans().to_vec(),
            row_grid: Some(RowGrid {
                sample_every_s: self.series.every_s(),
                trajectory_every_ticks: self.trajectories.every_ticks(),
            }),
            arena: s.arena,
            wall,
        })
    }

    /// The final rows of `timeseries.csv` and `trajectories.csv` not handed out before,
    /// to be appended to the files: every sample taken, and the trajectory rows of the
    /// settled ticks (`trajectory::SETTLE_TICKS`). The aggregate forgets them, so what it
    /// holds does not grow with the length of the run.
    pub fn drain_rows(&mut self) -> StreamedRows {
        let dt_s = self.dt_s();
        StreamedRows {
            timeseries: self
                .series
                .drain(self.trajectories.settled_below(), &self.opinions),
            trajectories: self.trajectories.drain(dt_s),
        }
    }

    /// Every row not handed out yet, settled or not: at the end of the run, or when this
    /// monitor stops. Telemetry that comes later is not joined any more.
    pub fn drain_all_rows(&mut self) -> StreamedRows {
        // An interrupted run's series ends at the tick it stands at, as a finished run's
        // ends at its last tick.
        if self.is_interrupted() {
            let allocation = self.allocation();
            if let Some(s) = &self.state {
                self.series.record(s, allocation);
            }
        }
        let dt_s = self.dt_s();
        StreamedRows {
            timeseries: self.series.drain_all(&self.opinions),
            trajectories: self.trajectories.drain_all(dt_s),
        }
    }

    /// How many rows of the streamed tables the aggregate holds, not yet handed out.
    pub fn held_rows(&self) -> usize {
        self.series.held() + self.trajectories.held_rows()
    }

    fn dt_s(&self) -> f64 {
        self.state.as_ref().map_or(0.0, |s| s.dt_s)
    }

    /// The rows of `agents.csv`: every robot of the newest state.
    pub fn agent_rows(&self) -> Vec<AgentRow> {
        let Some(s) = &self.state else {
            return Vec::new();
        };
        s.robots
            .iter()
            .map(|r| {
                let tel = self.telemetry.get(&r.id);
                AgentRow {
                    agent: r.id,
                    pid: r.pid,
                    alive: r.alive,
                    switches: r.switches,
                    opinion_switches: tel.map(|t| t.opinion_switches),
                    collected: r.collected,
                    distance_m: r.distance_m,
                    held_back_m: r.held_back_m,
                    time_in_patch_s: r.time_in_patch_s,
                    final_z: tel.map(|t| t.z),
                    observations_lost: r.observations_lost,
                    commands_lost: r.commands_lost,
                }
            })
            .collect()
    }

    /// What a live view draws now (none before the first state).
    pub fn frame(&self) -> Option<Frame> {
        let s = self.state.as_ref()?;
        Some(view::live_frame(
            s,
            &self.telemetry,
            self.ledger.pieces(),
            self.feed.events(),
            self.allocation(),
        ))
    }

    /// The rows of `events.csv`: every event taken, in seq order.
    pub fn event_rows(&self) -> Vec<EventRow> {
        self.feed.events().iter().map(EventRow::new).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector2;
    use nodswarm_protocol::{
        ArenaGeometry, EventKind, PatchGeometry, PatchTrash, RobotSnapshot, WorldCounters,
    };

    const TICKS: u64 = 10;
    const RUN: u64 = 77;

    fn at(seq: u64, tick: u64, kind: EventKind) -> WorldEvent {
        WorldEvent {
            seq,
            tick,
            t_s: tick as f64 * 0.5,
            wall_ms: 1000 + seq,
            kind,
        }
    }

    fn pieces(x: f64, n: usize) -> Vec<Vector2<f64>> {
        (0..n).map(|i| Vector2::new(x, i as f64 * 0.1)).collect()
    }

    /// The log of a small real run of three robots and ten ticks: five pieces in each
    /// patch, robot 0 picks one up in patch 1 at each of ticks 0 to 4, two pieces are
    /// placed in patch 2 at the start of tick 6, where the world is killed and resumes.
    fn log() -> Vec<WorldEvent> {
        let mut log = vec![
            at(
                0,
                0,
                EventKind::TrashPlaced {
                    patch: PatchId::One,
                    initial: true,
                    pieces: pieces(0.7, 5),
                },
            ),
            at(
                1,
                0,
                EventKind::TrashPlaced {
                    patch: PatchId::Two,
                    initial: true,
                    pieces: pieces(-0.7, 5),
                },
            ),
            at(2, 0, EventKind::Started { agents: 3 }),
        ];
        for k in 0..5 {
            log.push(at(
                3 + k,
                k,
                EventKind::Pickup {
                    agent: 0,
                    patch: PatchId::One,
                    pieces: vec![Vector2::new(0.7, k as f64 * 0.1)],
                },
            ));
        }
        log.push(at(
            8,
            6,
            EventKind::TrashPlaced {
                patch: PatchId::Two,
                initial: false,
                pieces: pieces(-0.8, 2),
            },
        ));
        log.push(at(9, 6, EventKind::Resumed { ticks: 6 }));
        log.push(at(10, TICKS, EventKind::Finished));
        log
    }

    /// The events published before the state of `tick`.
    fn published_before(tick: u64) -> Vec<WorldEvent> {
        log()
            .into_iter()
            .filter(|e| e.tick < tick || e.seq < 3)
            .collect()
    }

    /// The log as the world answers a query from `from`, cut at `len` events.
    fn chunk(from: u64, len: u64) -> EventLogChunk {
        EventLogChunk {
            events: log()
                .into_iter()
                .filter(|e| e.seq >= from && e.seq < len)
                .collect(),
            log_len: len,
        }
    }

    fn state_at(tick: u64, patches: [Option<PatchId>; 3]) -> WorldState {
        let picked = tick.min(5);
        let added = if tick > 6 { 2 } else { 0 };
        WorldState {
            tick,
            t_s: tick as f64 * 0.5,
            ticks_total: TICKS,
            dt_s: 0.5,
            finished: tick == TICKS,
            arena: ArenaGeometry {
                half_width_m: 1.5,
                half_height_m: 1.0,
                patches: PatchGeometry {
                    inner_x_m: 0.5,
                    outer_x_m: 1.0,
                    half_height_m: 0.75,
                },
            },
            patches: [
                PatchTrash {
                    initial: 5,
                    added: 0,
                    collected: picked,
                    remaining: 5 - picked,
                },
                PatchTrash {
                    initial: 5,
                    added,
                    collected: 0,
                    remaining: 5 + added,
                },
            ],
            robots: patches
                .iter()
                .enumerate()
                .map(|(i, p)| RobotSnapshot {
                    id: i as u32,
                    position: Vector2::zeros(),
                    velocity: Vector2::zeros(),
                    alive: true,
                    pid: Some(100 + i as u32),
                    patch: *p,
                    collected: if i == 0 { picked } else { 0 },
                    distance_m: 0.0,
                    held_back_m: 0.0,
                    switches: u64::from(i == 2),
                    time_in_patch_s: [0.0; 2],
                    observations_lost: 0,
                    commands_lost: 0,
                })
                .collect(),
            deaths: Vec::new(),
            counters: WorldCounters::default(),
            safety: Default::default(),
            run_id: RUN,
        }
    }

    fn state(tick: u64) -> WorldState {
        state_at(tick, [Some(PatchId::One), Some(PatchId::Two), None])
    }

    fn telemetry(agent: u32, tick: u64, z: f64) -> Telemetry {
        Telemetry {
            agent,
            tick,
            t_s: tick as f64 * 0.5,
            z,
            b: 0.1,
            u: 1.3,
            q: 1.0 / 3.0,
            s: -1.0,
            target: PatchId::favoured_by(z),
            waypoint: Vector2::zeros(),
            position: Vector2::zeros(),
            opinion_switches: 0,
        }
    }

    /// Publishes what a real world publishes up to and including the state of `tick`:
    /// the events not published yet, then the state.
    fn publish_until(a: &mut Aggregator, tick: u64) -> Verdict {
        for e in published_before(tick) {
            assert_eq!(a.on_event(e), Verdict::Taken);
        }
        a.on_state(state(tick))
    }

    fn no_drops(a: &Aggregator) -> bool {
        MONITOR_DROPS.iter().all(|&k| a.drops(k) == 0)
    }

    /// The world stopped by a signal at tick 3 (t = 1.5 s, between two samples of the
    /// 1 s grid): once the log confirms its `Interrupted` event the aggregate has the run,
    /// which ends there, not finished, with a last sample at tick 3. A world resumed from
    /// that state folder goes on, and the run is no longer taken as interrupted.
    #[test]
    fn an_interrupted_run_ends_at_the_tick_of_its_confirmed_interruption() {
        let mut a = Aggregator::new(1.0, 1);
        for tick in 0..=3 {
            assert_eq!(publish_until(&mut a, tick), Verdict::Taken, "tick {tick}");
        }
        let mut log: Vec<WorldEvent> = published_before(3);
        let stop = at(log.len() as u64, 3, EventKind::Interrupted);
        log.push(stop.clone());
        let answer = |a: &Aggregator, log: &[WorldEvent]| EventLogChunk {
            events: log[a.log_wanted_from() as usize..].to_vec(),
            log_len: log.len() as u64,
        };
        assert_eq!(a.on_event(stop), Verdict::Taken);
        assert!(
            !a.is_interrupted(),
            "a published interruption is not the log's"
        );
        let fill = a.on_log_chunk(answer(&a, &log));
        assert!(fill.complete && fill.dropped.is_empty(), "{fill:?}");
        assert!(a.is_interrupted() && !a.is_finished());
        let s = a.summary(WallClock::default()).expect("has state");
        assert_eq!(
            (s.finished, s.interrupted_at_tick, s.ticks),
            (false, Some(3), 3)
        );
        let rows = a.drain_all_rows();
        let ticks: Vec<u64> = rows.timeseries.iter().map(|r| r.tick).collect();
        assert_eq!(ticks, [0, 2, 3], "the series ends at the stop");
        assert!(no_drops(&a));
        let resumed = at(log.len() as u64, 3, EventKind::Resumed { ticks: 3 });
        log.push(resumed.clone());
        assert_eq!(a.on_event(resumed), Verdict::Taken);
        let fill = a.on_log_chunk(answer(&a, &log));
        assert!(fill.complete && fill.dropped.is_empty(), "{fill:?}");
        assert!(!a.is_interrupted());
        let s = a.summary(WallClock::default()).expect("has state");
        assert_eq!(s.interrupted_at_tick, None);
    }

    #[test]
    fn a_genuine_run_with_a_world_resume_that_repeats_a_tick_is_all_taken() {
        let mut a = Aggregator::new(1.0, 1);
        for tick in 0..=6 {
            assert_eq!(publish_until(&mut a, tick), Verdict::Taken, "tick {tick}");
            assert_eq!(a.on_telemetry(telemetry(1, tick, 0.2)), Verdict::Taken);
        }
        // The world placed tick 6's trash, committed, was killed and resumed: it publishes
        // tick 6 again, now with the two pieces, and its resume.
        assert_eq!(a.on_event(log()[8].clone()), Verdict::Taken);
        let mut again = state(6);
        again.patches[1].added = 2;
        again.patches[1].remaining = 7;
        assert_eq!(a.on_state(again.clone()), Verdict::Taken);
        assert_eq!(a.on_event(log()[9].clone()), Verdict::Taken);
        // The once-a-second look at the log confirms all of it; the repeat still fits.
        let fill = a.on_log_chunk(chunk(a.log_wanted_from(), 10));
        assert_eq!(
            fill,
            LogFill {
                complete: true,
                dropped: vec![]
            }
        );
        assert_eq!(a.on_state(again), Verdict::Taken);
        for tick in 7..TICKS {
            assert_eq!(publish_until(&mut a, tick), Verdict::Taken, "tick {tick}");
        }
        // The final state waits for the log's end, which comes after it.
        assert_eq!(a.on_state(state(TICKS)), Verdict::Held);
        assert!(!a.is_finished());
        assert_eq!(a.on_event(log()[10].clone()), Verdict::Taken);
        assert!(!a.is_finished(), "a published end is not the log's");
        let fill = a.on_log_chunk(chunk(a.log_wanted_from(), 11));
        assert!(fill.complete && fill.dropped.is_empty(), "{fill:?}");
        assert!(a.is_finished());
        assert!(no_drops(&a));
        let s = a.summary(WallClock::default()).expect("has state");
        assert!(s.finished);
        assert_eq!(s.trash_collected_total, 5);
        assert_eq!(s.trash_added_total, 2);
        assert_eq!(s.dropped.get("forged_event"), Some(&0));
        assert_eq!(s.dropped.get("malformed"), Some(&0));
    }

    #[test]
    fn a_forged_finished_state_does_not_end_the_aggregate_and_is_counted() {
        let mut a = Aggregator::new(1.0, 1);
        for tick in 0..=3 {
            assert_eq!(publish_until(&mut a, tick), Verdict::Taken);
        }
        // Claims the end early: not even consistent in itself.
        let mut early = state(3);
        early.finished = true;
        assert_eq!(
            a.on_state(early),
            Verdict::Dropped(DropKind::InconsistentState)
        );
        // Claims the end at the right tick, with invented totals.
        let mut forged = state(TICKS);
        forged.patches[0].collected = 1;
        forged.patches[0].remaining = 4;
        forged.robots[0].collected = 1;
        assert_eq!(a.on_state(forged), Verdict::Held);
        let fill = a.on_log_chunk(chunk(a.log_wanted_from(), 6));
        assert!(fill.complete);
        assert!(!a.is_finished(), "the log has no end yet");
        let s = a.summary(WallClock::default()).expect("has state");
        assert!(!s.finished);
        assert_eq!(s.ticks, 3);
        // The real run goes on, and ends with its own final state.
        for tick in 4..TICKS {
            assert_eq!(publish_until(&mut a, tick), Verdict::Taken, "tick {tick}");
        }
        assert_eq!(a.on_state(state(TICKS)), Verdict::Held);
        let fill = a.on_log_chunk(chunk(a.log_wanted_from(), 11));
        assert_eq!(fill.dropped, vec![DropKind::InconsistentState]);
        assert!(a.is_finished());
        let s = a.summary(WallClock::default()).expect("has state");
        assert_eq!(s.trash_collected_total, 5);
        assert_eq!(s.dropped.get("inconsistent_state"), Some(&2));
    }

    #[test]
    fn a_tick_going_backwards_or_another_run_is_rejected() {
        let mut a = Aggregator::new(1.0, 1);
        for tick in 0..=5 {
            assert_eq!(publish_until(&mut a, tick), Verdict::Taken);
        }
        assert_eq!(a.on_state(state(4)), Verdict::Dropped(DropKind::StaleState));
        let mut other = state(6);
        other.run_id = RUN + 1;
        assert_eq!(
            a.on_state(other),
            Verdict::Dropped(DropKind::InconsistentState)
        );
        assert_eq!(a.state().map(|s| s.tick), Some(5));
        assert_eq!(a.drops(DropKind::StaleState), 1);
    }

    #[test]
    fn a_state_violating_conservation_or_the_log_is_rejected() {
        let mut a = Aggregator::new(1.0, 1);
        for tick in 0..=2 {
            assert_eq!(publish_until(&mut a, tick), Verdict::Taken);
        }
        let inconsistent = |a: &mut Aggregator, s: WorldState| {
            assert_eq!(a.on_state(s), Verdict::Dropped(DropKind::InconsistentState));
        };
        let mut created = state(3);
        created.patches[0].remaining += 1;
        inconsistent(&mut a, created);
        let mut by_robot = state(3);
        by_robot.robots[1].collected = 1;
        inconsistent(&mut a, by_robot);
        let mut fewer = state(3);
        fewer.robots.pop();
        inconsistent(&mut a, fewer);
        let mut late = state(3);
        late.t_s = 99.0;
        inconsistent(&mut a, late);
        // Balanced in itself, but fewer pickups than the log confirms.
        let fill = a.on_log_chunk(chunk(a.log_wanted_from(), 7));
        assert!(fill.complete);
        let mut hidden = state(5);
        hidden.patches[0].collected = 2;
        hidden.patches[0].remaining = 3;
        hidden.robots[0].collected = 2;
        inconsistent(&mut a, hidden);
        // Counters that went back.
        let mut back = state(3);
        back.patches[0].collected = 1;
        back.patches[0].remaining = 4;
        back.robots[0].collected = 1;
        inconsistent(&mut a, back);
        assert_eq!(a.drops(DropKind::InconsistentState), 6);
        assert_eq!(publish_until(&mut a, 3), Verdict::Taken);
    }

    #[test]
    fn a_forged_event_conflicting_with_the_log_is_rejected_and_undone() {
        let mut a = Aggregator::new(1.0, 1);
        let fill = a.on_log_chunk(chunk(0, 3));
        assert!(fill.complete);
        let forged_pickup = |seq| {
            at(
                seq,
                0,
                EventKind::Pickup {
                    agent: 2,
                    patch: PatchId::One,
                    pieces: vec![Vector2::new(0.7, 0.0)],
                },
            )
        };
        // A seq the log has filled, with other content.
        assert_eq!(
            a.on_event(forged_pickup(1)),
            Verdict::Dropped(DropKind::ForgedEvent)
        );
        // A seq far beyond the log.
        assert_eq!(
            a.on_event(forged_pickup(3 + crate::feed::SEQ_WINDOW)),
            Verdict::Dropped(DropKind::ForgedEvent)
        );
        // The next seq, taken before the real one: the log undoes it.
        assert_eq!(a.on_event(forged_pickup(3)), Verdict::Taken);
        assert_eq!(a.pieces()[0].picked, Some((0.0, 2)));
        let fill = a.on_log_chunk(chunk(a.log_wanted_from(), 4));
        assert_eq!(fill.dropped, vec![DropKind::ForgedEvent]);
        assert_eq!(a.pieces()[0].picked, Some((0.0, 0)));
        assert_eq!(a.event_rows().len(), 4);
        assert_eq!(a.drops(DropKind::ForgedEvent), 3);
        // A real publication of a confirmed event is only a repeat.
        assert_eq!(a.on_event(log()[3].clone()), Verdict::Taken);
        assert_eq!(a.drops(DropKind::ForgedEvent), 3);
    }

    #[test]
    fn telemetry_of_an_unknown_robot_or_with_nan_is_rejected() {
        let mut a = Aggregator::new(1.0, 1);
        let implausible = Verdict::Dropped(DropKind::ImplausibleTelemetry);
        assert_eq!(
            a.on_telemetry(telemetry(0, 0, 0.1)),
            implausible,
            "no run yet"
        );
        assert_eq!(publish_until(&mut a, 0), Verdict::Taken);
        assert_eq!(a.on_telemetry(telemetry(3, 0, 0.1)), implausible);
        assert_eq!(a.on_telemetry(telemetry(0, 0, f64::NAN)), implausible);
        let mut far = telemetry(0, 0, 0.1);
        far.position.x = f64::INFINITY;
        assert_eq!(a.on_telemetry(far), implausible);
        assert_eq!(a.on_telemetry(telemetry(0, TICKS + 1, 0.1)), implausible);
        assert_eq!(a.on_telemetry(telemetry(2, 0, 0.1)), Verdict::Taken);
        let s = a.summary(WallClock::default()).expect("has state");
        assert_eq!(s.dropped.get("implausible_telemetry"), Some(&5));
        assert_eq!(a.allocation().z_positive, 1);
    }

    #[test]
    fn samples_follow_simulated_time_not_arrival() {
        let mut a = Aggregator::new(1.0, 1);
        for tick in [0, 1, 2, 3, 5, 4, 6] {
            let _ = publish_until(&mut a, tick);
        }
        assert_eq!(a.on_log_chunk(chunk(0, 11)).dropped, vec![]);
        assert_eq!(a.on_state(state(TICKS)), Verdict::Taken);
        let samples = a.drain_rows().timeseries;
        let ticks: Vec<u64> = samples.iter().map(|s| s.tick).collect();
        // Every 1 s = 2 ticks; tick 4 arrived late and was dropped; tick 10 is the end.
        assert_eq!(ticks, vec![0, 2, 5, 6, 10]);
        assert_eq!(a.drops(DropKind::StaleState), 1);
        let last = &samples[4];
        assert_eq!(
            (
                last.allocation.patch1,
                last.allocation.patch2,
                last.allocation.between
            ),
            (1, 1, 1)
        );
    }

    #[test]
    fn the_summary_totals_balance_and_come_from_the_world() {
        let mut a = Aggregator::new(1.0, 1);
        let _ = a.on_log_chunk(chunk(0, 11));
        let end = state_at(TICKS, [Some(PatchId::One), Some(PatchId::One), None]);
        assert_eq!(a.on_state(end), Verdict::Taken);
        let s = a.summary(WallClock::default()).expect("has state");
        assert_eq!(
            s.trash_initial_total + s.trash_added_total,
            s.trash_collected_total + s.trash_remaining_total
        );
        assert_eq!(s.patches[0].agents_at_end, 2);
        assert_eq!(s.patches[1].agents_at_end, 0);
        assert_eq!(s.switches_total, 1);
        assert_eq!(s.agent_pids, vec![Some(100), Some(101), Some(102)]);
        assert!(s.finished);
    }

    #[test]
    fn the_tables_read_back_from_the_rendered_files_are_the_aggregators() {
        use crate::tables::{parse, render};
        let mut a = Aggregator::new(1.0, 2);
        let p = [Some(PatchId::One), None, Some(PatchId::Two)];
        for tick in 0..TICKS {
            for e in published_before(tick) {
                let _ = a.on_event(e);
            }
            assert_eq!(a.on_state(state_at(tick, p)), Verdict::Taken);
            let mut t = telemetry(1, tick, 0.3 - tick as f64 / 7.0);
            t.target = None;
            assert_eq!(a.on_telemetry(t), Verdict::Taken);
        }
        let _ = a.on_log_chunk(chunk(0, 11));
        assert_eq!(a.on_state(state_at(TICKS, p)), Verdict::Taken);
        let t = a.drain_all_rows();
        let trash = a.pieces();
        assert_eq!(trash.len(), 12);
        assert_eq!(trash[1].picked, Some((0.5, 0)));
        assert!(t.trajectories.iter().any(|r| r.opinion.is_some()));
        assert_eq!(parse(&render(&t.timeseries)), Ok(t.timeseries.clone()));
        assert_eq!(parse(&render(&t.trajectories)), Ok(t.trajectories.clone()));
        assert_eq!(parse(&render(trash)), Ok(trash.to_vec()));
    }

    /// A state of a long run without trash events: three robots holding still.
    fn long_state(tick: u64, ticks_total: u64) -> WorldState {
        let mut s = state(0);
        s.tick = tick;
        s.t_s = tick as f64 * 0.5;
        s.ticks_total = ticks_total;
        s
    }

    #[test]
    fn what_the_aggregate_holds_stays_bounded_over_a_long_run() {
        use crate::trajectory::SETTLE_TICKS;
        const LONG: u64 = 20_000;
        const DRAIN_EVERY: u64 = 7;
        let mut a = Aggregator::new(1.0, 1);
        let (mut rows, mut samples, mut most_held) = (Vec::new(), 0, 0);
        for tick in 0..LONG {
            assert_eq!(a.on_state(long_state(tick, LONG)), Verdict::Taken);
            for agent in 0..3 {
                assert_eq!(a.on_telemetry(telemetry(agent, tick, 0.2)), Verdict::Taken);
            }
            most_held = most_held.max(a.held_rows());
            if tick % DRAIN_EVERY == 0 {
                let drained = a.drain_rows();
                samples += drained.timeseries.len();
                rows.extend(drained.trajectories);
            }
        }
        let drained = a.drain_all_rows();
        samples += drained.timeseries.len();
        rows.extend(drained.trajectories);
        assert_eq!(a.held_rows(), 0);
        // Three poses and three telemetries per held tick, a sample every other tick.
        let bound = 6 * (SETTLE_TICKS + DRAIN_EVERY + 1) as usize + 4;
        assert!(most_held <= bound, "held {most_held} rows, bound {bound}");
        // Every row handed out once, in order, each joined with its tick's telemetry.
        assert_eq!(rows.len() as u64, 3 * LONG);
        assert_eq!(samples as u64, LONG / 2);
        for (i, r) in rows.iter().enumerate() {
            assert_eq!((r.tick, r.agent), (i as u64 / 3, i as u32 % 3));
            assert!(r.opinion.is_some(), "tick {} agent {}", r.tick, r.agent);
        }
    }

    #[test]
    fn telemetry_of_a_tick_handed_out_or_far_ahead_is_not_kept() {
        use crate::trajectory::SETTLE_TICKS;
        let ticks_total = 1000;
        let mut a = Aggregator::new(1.0, 1);
        for tick in 0..=SETTLE_TICKS + 1 {
            assert_eq!(a.on_state(long_state(tick, ticks_total)), Verdict::Taken);
        }
        assert_eq!(a.drain_rows().trajectories.len(), 3);
        // Tick 0 is written: its late telemetry is taken (the newest opinion) but not joined.
        assert_eq!(a.on_telemetry(telemetry(0, 0, 0.5)), Verdict::Taken);
        assert_eq!(a.on_telemetry(telemetry(1, 900, 0.5)), Verdict::Taken);
        assert_eq!(
            a.held_rows(),
            3 * (SETTLE_TICKS as usize + 1) + a.drain_rows().timeseries.len()
        );
    }

    /// A stall: the states of ticks 4 to 8 come from the world's ring, then the live state
    /// of tick 9, all before the agents' telemetry of those ticks, which comes after them
    /// behind the bus's late copies of the states. Each sample of the span counts the
    /// opinions before its tick, as the samples of a run without the stall do, not those
    /// the aggregate held when it took the states.
    #[test]
    fn the_samples_of_ticks_taken_from_the_ring_count_the_opinions_of_their_ticks() {
        let z = |agent: u32, tick: u64| {
            if (tick + u64::from(agent)) % 4 < 2 {
                0.3
            } else {
                -0.3
            }
        };
        let tell = |a: &mut Aggregator, tick: u64| {
            for agent in 0..3 {
                assert_eq!(
                    a.on_telemetry(telemetry(agent, tick, z(agent, tick))),
                    Verdict::Taken
                );
            }
        };
        let (mut live, mut stalled) = (Aggregator::new(1.0, 1), Aggregator::new(1.0, 1));
        for tick in 0..TICKS {
            assert_eq!(
                publish_until(&mut live, tick),
                Verdict::Taken,
                "tick {tick}"
            );
            tell(&mut live, tick);
        }
        for tick in 0..=3 {
            assert_eq!(
                publish_until(&mut stalled, tick),
                Verdict::Taken,
                "tick {tick}"
            );
            tell(&mut stalled, tick);
        }
        for e in published_before(9) {
            let _ = stalled.on_event(e);
        }
        for tick in 4..=8 {
            assert_eq!(stalled.on_recovered_state(state(tick)), Verdict::Taken);
        }
        assert_eq!(stalled.on_state(state(9)), Verdict::Taken);
        for tick in 4..=8 {
            let late = Verdict::Dropped(DropKind::LateStateAfterStall);
            assert_eq!(stalled.on_state(state(tick)), late);
            tell(&mut stalled, tick);
        }
        tell(&mut stalled, 9);
        for a in [&mut live, &mut stalled] {
            assert_eq!(a.on_log_chunk(chunk(0, 11)).dropped, vec![]);
            assert_eq!(a.on_state(state(TICKS)), Verdict::Taken);
        }
        let (want, got) = (live.drain_all_rows(), stalled.drain_all_rows());
        let counts = |rows: &StreamedRows| -> Vec<(u64, u32, u32)> {
            let a = |s: &Sample| (s.tick, s.allocation.z_positive, s.allocation.z_negative);
            rows.timeseries.iter().map(a).collect()
        };
        // The opinions changed during the stall: at tick 6 they are not those of tick 3.
        assert_eq!(counts(&want)[2..4], [(4, 2, 1), (6, 1, 2)]);
        assert_eq!(counts(&got), counts(&want));
        assert_eq!(got.timeseries, want.timeseries);
        assert_eq!(got.trajectories, want.trajectories);
    }

    #[test]
    fn opinions_count_by_the_newest_telemetry_of_each_agent() {
        let mut a = Aggregator::new(1.0, 1);
        assert_eq!(publish_until(&mut a, 0), Verdict::Taken);
        let _ = a.on_telemetry(telemetry(0, 5, 1.0));
        let _ = a.on_telemetry(telemetry(0, 4, -1.0)); // older: ignored
        let _ = a.on_telemetry(telemetry(1, 5, -0.2));
        let al = a.allocation();
        assert_eq!((al.z_positive, al.z_negative), (1, 1));
    }
}
