//! Aggregation of allocation statistics. Everything in `Summary` comes from the world's
//! authoritative snapshot, so two runs with the same scenario and seed give the same
//! summary however the processes were scheduled; the telemetry only adds the agents'
//! opinions to the time series and the live statistics.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use nodswarm_protocol::{DropKind, EventKind, PatchId, Telemetry, WorldEvent, WorldState};
use serde::{Deserialize, Serialize};

/// Agents per patch, by position and by sign of z.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Allocation {
    pub patch1: u32,
    pub patch2: u32,
    pub between: u32,
    pub z_positive: u32,
    pub z_negative: u32,
}

/// One row of `timeseries.csv`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    pub t_s: f64,
    pub tick: u64,
    pub allocation: Allocation,
    pub collected: u64,
    pub remaining: u64,
    pub switches: u64,
    pub alive: u32,
}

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

/// A span of simulated time the monitor did not see.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Gap {
    pub from_t_s: f64,
    pub to_t_s: f64,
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
    telemetry: BTreeMap<u32, Telemetry>,
    samples: Vec<Sample>,
    sample_every_s: f64,
    next_sample_t_s: f64,
    events: Vec<WorldEvent>,
    /// Trajectories: every `trajectory_every_ticks`-th tick, the world's positions and the
    /// agents' telemetry of that tick, joined by tick when written.
    trajectory_every_ticks: u64,
    positions: BTreeMap<u64, Vec<Pose>>,
    opinions: BTreeMap<(u64, u32), Telemetry>,
    /// Every piece of trash, followed from the world's placement and pickup events.
    pieces: Vec<Piece>,
    /// Unpicked pieces by exact position (the world reports the same bits it placed).
    lying: std::collections::HashMap<(u64, u64), Vec<usize>>,
    /// The seq of the next event expected: events arrive in order, duplicates are dropped.
    next_event_seq: u64,
    gaps: Vec<Gap>,
    /// Set by a resume: the gap ends at the next state.
    gap_open_from_t_s: Option<f64>,
}

/// One piece of trash over the run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Piece {
    pub x: f64,
    pub y: f64,
    pub patch: PatchId,
    pub placed_t_s: f64,
    pub picked: Option<(f64, u32)>,
}

/// Where a robot was at a recorded tick.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct Pose {
    x: f64,
    y: f64,
    patch: Option<PatchId>,
    alive: bool,
    held_back_m: f64,
}

/// One row of `trajectories.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct TrajectoryRow {
    pub tick: u64,
    pub t_s: f64,
    pub agent: u32,
    pub x: f64,
    pub y: f64,
    pub patch: Option<PatchId>,
    pub alive: bool,
    /// Distance the safety filter has taken away from this robot so far.
    pub held_back_m: f64,
    /// The agent's telemetry of the same tick, when it published one.
    pub telemetry: Option<Telemetry>,
}

impl Aggregator {
    /// Samples the time series every `sample_every_s` of simulated time and the
    /// trajectories every `trajectory_every_ticks` ticks.
    pub fn new(sample_every_s: f64, trajectory_every_ticks: u64) -> Self {
        assert!(sample_every_s > 0.0, "sample interval must be positive");
        assert!(
            trajectory_every_ticks > 0,
            "trajectory interval must be positive"
        );
        Self {
            sample_every_s,
            trajectory_every_ticks,
            ..Self::default()
        }
    }

    pub fn state(&self) -> Option<&WorldState> {
        self.state.as_ref()
    }

    pub fn events(&self) -> &[WorldEvent] {
        &self.events
    }

    /// A newer snapshot replaces the older one; an older one (reordered) is ignored.
    /// Samples are taken on the simulated-time grid, so the series does not depend on
    /// how often snapshots arrive.
    pub fn on_state(&mut self, state: WorldState) {
        if self.state.as_ref().is_some_and(|s| s.tick > state.tick) {
            return;
        }
        if let Some(from_t_s) = self.gap_open_from_t_s.take() {
            self.gaps.push(Gap {
                from_t_s,
                to_t_s: state.t_s,
            });
        }
        let due = state.t_s + 1e-9 >= self.next_sample_t_s || state.finished;
        if state.tick % self.trajectory_every_ticks == 0 || state.finished {
            self.positions.insert(
                state.tick,
                state
                    .robots
                    .iter()
                    .map(|r| Pose {
                        x: r.position.x,
                        y: r.position.y,
                        patch: r.patch,
                        alive: r.alive,
                        held_back_m: r.held_back_m,
                    })
                    .collect(),
            );
        }
        self.state = Some(state);
        if due {
            let sample = self.sample();
            if let Some(s) = sample {
                if self.samples.last().is_none_or(|last| last.tick != s.tick) {
                    self.samples.push(s);
                }
            }
            let t = self.state.as_ref().map_or(0.0, |s| s.t_s);
            while self.next_sample_t_s <= t + 1e-9 {
                self.next_sample_t_s += self.sample_every_s;
            }
        }
    }

    pub fn on_telemetry(&mut self, t: Telemetry) {
        if t.tick % self.trajectory_every_ticks == 0 {
            self.opinions.insert((t.tick, t.agent), t.clone());
        }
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
        self.next_event_seq
    }

    /// A restarted monitor: what happens until the next state is a gap.
    pub fn mark_resumed(&mut self) {
        self.gap_open_from_t_s = Some(self.state.as_ref().map_or(0.0, |s| s.t_s));
    }

    /// Takes the next event in seq order; an event seen before is ignored. The caller
    /// fetches missing events from the world's log before handing over a later one.
    pub fn on_event(&mut self, e: WorldEvent) {
        if e.seq < self.next_event_seq {
            return;
        }
        self.next_event_seq = e.seq + 1;
        match &e.kind {
            EventKind::TrashPlaced { patch, pieces, .. } => {
                for p in pieces {
                    self.lying
                        .entry((p.x.to_bits(), p.y.to_bits()))
                        .or_default()
                        .push(self.pieces.len());
                    self.pieces.push(Piece {
                        x: p.x,
                        y: p.y,
                        patch: *patch,
                        placed_t_s: e.t_s,
                        picked: None,
                    });
                }
            }
            EventKind::Pickup { agent, pieces, .. } => {
                for p in pieces {
                    let key = (p.x.to_bits(), p.y.to_bits());
                    if let Some(i) = self.lying.get_mut(&key).and_then(|v| v.pop()) {
                        self.pieces[i].picked = Some((e.t_s, *agent));
                    }
                }
            }
            _ => {}
        }
        self.events.push(e);
    }

    /// Every piece of trash seen placed, with when and by whom it was picked up.
    pub fn pieces(&self) -> &[Piece] {
        &self.pieces
    }

    pub fn trash_csv(&self) -> String {
        let mut out = String::from("x,y,patch,placed_t_s,picked_t_s,picked_by\n");
        for p in &self.pieces {
            let (t, by) = p.picked.map_or((String::new(), String::new()), |(t, a)| {
                (t.to_string(), a.to_string())
            });
            let _ = writeln!(
                out,
                "{},{},{},{},{t},{by}",
                p.x,
                p.y,
                p.patch.number(),
                p.placed_t_s
            );
        }
        out
    }

    pub fn events_csv(&self) -> String {
        let mut out = String::from("seq,tick,t_s,wall_ms,event,agent,detail\n");
        for e in &self.events {
            let (name, agent, detail) = match &e.kind {
                EventKind::Joined { agent, pid, rejoin } => (
                    if *rejoin { "rejoined" } else { "joined" },
                    Some(*agent),
                    format!("pid {pid}"),
                ),
                EventKind::Died { agent } => ("died", Some(*agent), String::new()),
                EventKind::Pickup {
                    agent,
                    patch,
                    pieces,
                } => (
                    "pickup",
                    Some(*agent),
                    format!("{} in patch {}", pieces.len(), patch.number()),
                ),
                EventKind::TrashPlaced {
                    patch,
                    initial,
                    pieces,
                } => (
                    if *initial {
                        "trash-initial"
                    } else {
                        "trash-added"
                    },
                    None,
                    format!("{} in patch {}", pieces.len(), patch.number()),
                ),
                EventKind::Signal { agent, u } => ("signal", Some(*agent), format!("u = {u}")),
                EventKind::Started { agents } => ("started", None, format!("{agents} agents")),
                EventKind::Finished => ("finished", None, String::new()),
                EventKind::Fault { what, agents, .. } => (
                    "fault",
                    (agents.len() == 1).then(|| agents[0]),
                    format!(
                        "{}{}",
                        what.replace(',', ";"),
                        if agents.len() > 1 {
                            format!(" (agents {agents:?})").replace(',', "")
                        } else {
                            String::new()
                        }
                    ),
                ),
                EventKind::Resumed { ticks } => (
                    "resumed",
                    None,
                    format!("world restarted after {ticks} ticks"),
                ),
            };
            let agent = agent.map_or(String::new(), |a| a.to_string());
            // A fault's time is when it was done, not when the world heard of it.
            let wall_ms = match &e.kind {
                EventKind::Fault { wall_ms, .. } => *wall_ms,
                _ => e.wall_ms,
            };
            let _ = writeln!(
                out,
                "{},{},{},{wall_ms},{name},{agent},{detail}",
                e.seq, e.tick, e.t_s
            );
        }
        out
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

    fn sample(&self) -> Option<Sample> {
        let s = self.state.as_ref()?;
        Some(Sample {
            t_s: s.t_s,
            tick: s.tick,
            allocation: self.allocation(),
            collected: s.patches.iter().map(|p| p.collected).sum(),
            remaining: s.patches.iter().map(|p| p.remaining).sum(),
            switches: s.robots.iter().map(|r| r.switches).sum(),
            alive: s.robots.iter().filter(|r| r.alive).count() as u32,
        })
    }

    pub fn samples(&self) -> &[Sample] {
        &self.samples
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
            monitor_gaps: self.gaps.clone(),
            wall,
        })
    }

    /// The recorded trajectories, by tick then agent.
    pub fn trajectories(&self) -> Vec<TrajectoryRow> {
        let dt_s = self.state.as_ref().map_or(0.0, |s| s.dt_s);
        let mut rows = Vec::new();
        for (&tick, robots) in &self.positions {
            for (agent, pose) in robots.iter().enumerate() {
                let agent = agent as u32;
                rows.push(TrajectoryRow {
                    tick,
                    t_s: tick as f64 * dt_s,
                    agent,
                    x: pose.x,
                    y: pose.y,
                    patch: pose.patch,
                    alive: pose.alive,
                    held_back_m: pose.held_back_m,
                    telemetry: self.opinions.get(&(tick, agent)).cloned(),
                });
            }
        }
        rows
    }

    pub fn trajectories_csv(&self) -> String {
        let mut out = String::from("t_s,tick,agent,x,y,patch,alive,held_back_m,z,b,u,q,s\n");
        for r in self.trajectories() {
            let patch = r.patch.map_or(String::new(), |p| p.number().to_string());
            let tel = r.telemetry.as_ref().map_or(",,,,".to_owned(), |t| {
                format!("{},{},{},{},{}", t.z, t.b, t.u, t.q, t.s)
            });
            let _ = writeln!(
                out,
                "{},{},{},{},{},{patch},{},{},{tel}",
                r.t_s, r.tick, r.agent, r.x, r.y, r.alive, r.held_back_m
            );
        }
        out
    }

    pub fn timeseries_csv(&self) -> String {
        let mut out = String::from(
            "t_s,tick,agents_patch1,agents_patch2,agents_between,z_positive,z_negative,collected,remaining,switches,alive\n",
        );
        for s in &self.samples {
            let a = s.allocation;
            let _ = writeln!(
                out,
                "{},{},{},{},{},{},{},{},{},{},{}",
                s.t_s,
                s.tick,
                a.patch1,
                a.patch2,
                a.between,
                a.z_positive,
                a.z_negative,
                s.collected,
                s.remaining,
                s.switches,
                s.alive
            );
        }
        out
    }

    pub fn agents_csv(&self) -> String {
        let mut out = String::from(
            "agent,pid,alive,switches,opinion_switches,collected,distance_m,held_back_m,time_patch1_s,time_patch2_s,final_z\n",
        );
        let Some(s) = &self.state else { return out };
        for r in &s.robots {
            let tel = self.telemetry.get(&r.id);
            let _ = writeln!(
                out,
                "{},{},{},{},{},{},{:.6},{:.6},{:.3},{:.3},{}",
                r.id,
                r.pid.map_or(String::new(), |p| p.to_string()),
                r.alive,
                r.switches,
                tel.map_or(String::new(), |t| t.opinion_switches.to_string()),
                r.collected,
                r.distance_m,
                r.held_back_m,
                r.time_in_patch_s[0],
                r.time_in_patch_s[1],
                tel.map_or(String::new(), |t| format!("{:.6}", t.z)),
            );
        }
        out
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
