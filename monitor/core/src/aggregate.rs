//! The aggregator: everything the monitor knows, composed of the time series (`series`),
//! the trajectory store (`trajectory`), the trash ledger (`ledger`), the event feed
//! (`feed`) and the gap tracker (`gaps`), plus the newest world state and telemetry, from
//! which it computes the allocation, the live statistics and the summary. Everything in
//! `Summary` comes from the world's authoritative snapshot, so two runs with the same
//! scenario and seed give the same summary however the processes were scheduled; the
//! telemetry only adds the agents' opinions to the time series and the live statistics.
//! No clock, no I/O: what it renders is text (`tables`).

use std::collections::BTreeMap;

use nodswarm_protocol::{DropKind, PatchId, Telemetry, WorldEvent, WorldState};
use serde::{Deserialize, Serialize};

pub use crate::gaps::Gap;
pub use crate::ledger::Piece;
pub use crate::series::{Allocation, Sample};

use crate::feed::EventFeed;
use crate::gaps::GapTracker;
use crate::ledger::TrashLedger;
use crate::series::TimeSeries;
use crate::tables::{AgentRow, EventRow, Tables, TrajectoryRow};
use crate::trajectory::Trajectories;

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
    /// Closest two robots came over the run (among pairs within the neighbour range).
    pub min_pair_distance_m: Option<f64>,
    /// Ticks after which some pair was closer than the safety radius.
    pub safety_violations: u64,
    /// Robot-steps whose safety QP was infeasible.
    pub infeasible_solves: u64,
    /// Inputs the world dropped, by kind.
    pub dropped: BTreeMap<String, u64>,
    /// Simulated-time spans the monitor missed because it was down (restarted with
    /// `--resume`): the time series has no rows and the trajectories no telemetry there;
    /// every total above comes from the world's cumulative counters and is complete.
    pub monitor_gaps: Vec<Gap>,
    pub wall: WallClock,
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

    /// A newer snapshot replaces the older one; an older one (reordered) is ignored.
    /// Samples are taken on the simulated-time grid, so the series does not depend on
    /// how often snapshots arrive.
    pub fn on_state(&mut self, state: WorldState) {
        if self.state.as_ref().is_some_and(|s| s.tick > state.tick) {
            return;
        }
        self.gaps.close(state.t_s);
        let due = self.series.is_due(&state);
        self.trajectories.on_state(&state);
        self.state = Some(state);
        if due {
            let allocation = self.allocation();
            if let Some(s) = &self.state {
                self.series.record(s, allocation);
            }
        }
    }

    pub fn on_telemetry(&mut self, t: Telemetry) {
        self.trajectories.on_telemetry(&t);
        let newer = self
            .telemetry
            .get(&t.agent)
            .is_none_or(|old| old.tick <= t.tick);
        if newer {
            self.telemetry.insert(t.agent, t);
        }
    }

    /// The seq of the next event this aggregate needs.
    pub fn next_event_seq(&self) -> u64 {
        self.feed.next_seq()
    }

    /// Whether an event past a hole is waiting: the caller should fetch the missing ones
    /// from the world's log and hand them over.
    pub fn missing_events(&self) -> bool {
        self.feed.has_hole()
    }

    /// A restarted monitor: what happens until the next state is a gap.
    pub fn mark_resumed(&mut self) {
        self.gaps.open(self.state.as_ref().map_or(0.0, |s| s.t_s));
    }

    /// Takes an event in any order: an event seen before is ignored, one past a hole waits
    /// until the hole is filled (`missing_events`), the rest are taken in seq order.
    pub fn on_event(&mut self, e: WorldEvent) {
        for e in self.feed.offer(e) {
            self.ledger.on_event(e);
        }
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

    pub fn samples(&self) -> &[Sample] {
        self.series.samples()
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
        let dropped = DropKind::WORLD
            .into_iter()
            .map(|k| (k.summary_key().to_owned(), c.drops(k)))
            .collect();
        Some(Summary {
            finished: s.finished,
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
            min_pair_distance_m: s.safety.min_pair_distance_m,
            safety_violations: s.safety.violation_ticks,
            infeasible_solves: s.safety.infeasible_solves,
            dropped,
            monitor_gaps: self.gaps.gaps().to_vec(),
            wall,
        })
    }

    /// The rows of `trajectories.csv`: the recorded ticks, by tick then agent.
    pub fn trajectory_rows(&self) -> Vec<TrajectoryRow> {
        let dt_s = self.state.as_ref().map_or(0.0, |s| s.dt_s);
        self.trajectories.rows(dt_s)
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
                }
            })
            .collect()
    }

    /// The rows of `events.csv`: every event taken, in seq order.
    pub fn event_rows(&self) -> Vec<EventRow> {
        self.feed.events().iter().map(EventRow::new).collect()
    }

    /// The tables the report draws.
    pub fn tables(&self) -> Tables {
        Tables {
            timeseries: self.samples().to_vec(),
            trajectories: self.trajectory_rows(),
            trash: self.pieces().to_vec(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector2;
    use nodswarm_protocol::{PatchTrash, RobotSnapshot, WorldCounters};

    fn state(tick: u64, patches: [Option<PatchId>; 3]) -> WorldState {
        WorldState {
            tick,
            t_s: tick as f64 * 0.5,
            ticks_total: 10,
            dt_s: 0.5,
            finished: tick == 10,
            patches: [
                PatchTrash {
                    initial: 5,
                    added: 0,
                    collected: tick.min(5),
                    remaining: 5 - tick.min(5),
                },
                PatchTrash {
                    initial: 5,
                    added: 2,
                    collected: 0,
                    remaining: 7,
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
                    collected: 0,
                    distance_m: 0.0,
                    held_back_m: 0.0,
                    switches: u64::from(i == 2),
                    time_in_patch_s: [0.0; 2],
                })
                .collect(),
            deaths: Vec::new(),
            counters: WorldCounters::default(),
            safety: Default::default(),
        }
    }

    #[test]
    fn samples_follow_simulated_time_not_arrival() {
        let mut a = Aggregator::new(1.0, 1);
        let p = [Some(PatchId::One), Some(PatchId::Two), None];
        for tick in [0, 1, 2, 3, 5, 4, 6, 10] {
            a.on_state(state(tick, p));
        }
        let ticks: Vec<u64> = a.samples().iter().map(|s| s.tick).collect();
        // Every 1 s = 2 ticks; tick 4 arrived late and was ignored; tick 10 is the end.
        assert_eq!(ticks, vec![0, 2, 5, 6, 10]);
        let last = &a.samples()[4];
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
        a.on_state(state(10, [Some(PatchId::One), Some(PatchId::One), None]));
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
        use nodswarm_protocol::EventKind;
        let mut a = Aggregator::new(1.0, 2);
        let event = |seq, t_s, kind| WorldEvent {
            seq,
            tick: 0,
            t_s,
            wall_ms: 0,
            kind,
        };
        let pieces = vec![Vector2::new(0.7, 0.1), Vector2::new(0.8, -0.3)];
        a.on_event(event(
            0,
            0.0,
            EventKind::TrashPlaced {
                patch: PatchId::One,
                initial: true,
                pieces: pieces.clone(),
            },
        ));
        a.on_event(event(
            1,
            1.5,
            EventKind::Pickup {
                agent: 2,
                patch: PatchId::One,
                pieces: pieces[1..].to_vec(),
            },
        ));
        let p = [Some(PatchId::One), None, Some(PatchId::Two)];
        for tick in 0..=10 {
            a.on_state(state(tick, p));
            a.on_telemetry(Telemetry {
                agent: 1,
                tick,
                t_s: tick as f64 * 0.5,
                z: 0.3 - tick as f64 / 7.0,
                b: 0.1,
                u: 1.3,
                q: 1.0 / 3.0,
                s: -1.0,
                target: None,
                waypoint: Vector2::zeros(),
                position: Vector2::zeros(),
                opinion_switches: 0,
            });
        }
        let t = a.tables();
        assert_eq!(t.trash.len(), 2);
        assert_eq!(t.trash[1].picked, Some((1.5, 2)));
        assert!(t.trajectories.iter().any(|r| r.opinion.is_some()));
        assert_eq!(parse(&render(&t.timeseries)), Ok(t.timeseries.clone()));
        assert_eq!(parse(&render(&t.trajectories)), Ok(t.trajectories.clone()));
        assert_eq!(parse(&render(&t.trash)), Ok(t.trash.clone()));
    }

    #[test]
    fn opinions_count_by_the_newest_telemetry_of_each_agent() {
        let mut a = Aggregator::new(1.0, 1);
        let t = |agent, tick, z| Telemetry {
            agent,
            tick,
            t_s: 0.0,
            z,
            b: 0.0,
            u: 1.3,
            q: 1.0,
            s: 1.0,
            target: PatchId::favoured_by(z),
            waypoint: Vector2::zeros(),
            position: Vector2::zeros(),
            opinion_switches: 0,
        };
        a.on_telemetry(t(0, 5, 1.0));
        a.on_telemetry(t(0, 4, -1.0)); // older: ignored
        a.on_telemetry(t(1, 5, -0.2));
        let al = a.allocation();
        assert_eq!((al.z_positive, al.z_negative), (1, 1));
    }
}
