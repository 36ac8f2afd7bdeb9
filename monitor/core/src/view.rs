//! What a view of the run draws, one frame at a time: the arena and its patches, the
//! trash on the ground, every robot with its opinion, the allocation, and the latest
//! deaths, rejoins and faults. A live frame comes from the aggregate (`Aggregator::frame`);
//! a replayed one from a finished run's files (`Replay`), so the web page is the same for
//! both. Pure: serving the frames is the shell's.
//!
//! A frame of tick k shows the world's state of tick k, what tick k starts from, as
//! `timeseries.csv` and the world's counters do: an event of tick k (a placement at its
//! beginning, a pickup at its end, both stamped `t_s` = k dt in `trash.csv`) shows from
//! the frame of tick k + 1 on. The initial trash, placed before tick 0, is on the ground
//! from the first frame (`trash_at`).

use std::collections::BTreeMap;

use nodswarm_protocol::{ArenaGeometry, EventKind, PatchId, Telemetry, WorldEvent, WorldState};
use serde::Serialize;

use crate::ledger::Piece;
use crate::series::{Allocation, Sample};
use crate::tables::{EventRow, TrajectoryRow};

/// How many of the latest notices a frame carries.
pub const NOTICES: usize = 20;

/// The events a view lists as they happen (pickups and trash placements are drawn, not
/// listed).
pub const NOTICE_EVENTS: [&str; 7] = [
    "died",
    "rejoined",
    "fault",
    "resumed",
    "signal",
    "finished",
    "interrupted",
];

/// Whether a view lists an event of this kind (the kinds of `NOTICE_EVENTS`).
pub fn is_notice(kind: &EventKind) -> bool {
    matches!(
        kind,
        EventKind::Died { .. }
            | EventKind::Joined { rejoin: true, .. }
            | EventKind::Fault { .. }
            | EventKind::Resumed { .. }
            | EventKind::Signal { .. }
            | EventKind::Finished
            | EventKind::Interrupted
    )
}

/// Where a piece of trash is in the state at `t_s` (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrashAt {
    /// Not placed yet.
    Unplaced,
    OnGround,
    Collected,
}

/// Where `piece` is in the state at `t_s`; `initial`: it is part of the trash placed before
/// tick 0. The times compared are the same product tick x dt on both sides, exact through
/// the tables' shortest round-trip decimals.
pub fn trash_at(piece: &Piece, initial: bool, t_s: f64) -> TrashAt {
    if !(initial || piece.placed_t_s < t_s) {
        return TrashAt::Unplaced;
    }
    match piece.picked {
        Some((picked_t_s, _)) if picked_t_s < t_s => TrashAt::Collected,
        _ => TrashAt::OnGround,
    }
}

/// One robot as drawn.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RobotView {
    pub id: u32,
    pub x: f64,
    pub y: f64,
    /// The opinion from the agent's latest telemetry (none before the first).
    pub z: Option<f64>,
    pub b: Option<f64>,
    pub q: Option<f64>,
    /// 1 or 2, 0 between the patches.
    pub patch: u8,
    /// Patch switches so far.
    pub switches: u64,
    pub alive: bool,
}

/// One event as listed.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Notice {
    pub seq: u64,
    pub t_s: f64,
    pub event: &'static str,
    pub agent: Option<u32>,
    pub detail: String,
}

impl Notice {
    pub(crate) fn of(e: &EventRow) -> Self {
        Notice {
            seq: e.seq,
            t_s: e.t_s,
            event: e.event,
            agent: e.agent,
            detail: e.detail.clone(),
        }
    }
}

/// Trash accounting of one patch as drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct PatchView {
    pub collected: u64,
    pub remaining: u64,
}

/// Everything a view draws at one tick.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Frame {
    pub tick: u64,
    pub t_s: f64,
    pub ticks_total: u64,
    pub finished: bool,
    pub arena: ArenaGeometry,
    pub robots: Vec<RobotView>,
    /// Pieces on the ground, `[x, y]`.
    pub trash: Vec<[f64; 2]>,
    pub patches: [PatchView; 2],
    pub allocation: Allocation,
    pub alive: u32,
    /// The latest `NOTICES` listed events, oldest first.
    pub notices: Vec<Notice>,
}

/// The frame of a live aggregate: the newest state `s`, each agent's newest telemetry,
/// the trash the event feed placed and picked (`pieces`), the feed's events and the
/// allocation now.
pub fn live_frame(
    s: &WorldState,
    telemetry: &BTreeMap<u32, Telemetry>,
    pieces: &[Piece],
    events: &[WorldEvent],
    allocation: Allocation,
) -> Frame {
    let robots: Vec<RobotView> = s
        .robots
        .iter()
        .map(|r| {
            let tel = telemetry.get(&r.id);
            RobotView {
                id: r.id,
                x: r.position.x,
                y: r.position.y,
                z: tel.map(|t| t.z),
                b: tel.map(|t| t.b),
                q: tel.map(|t| t.q),
                patch: patch_number(r.patch),
                switches: r.switches,
                alive: r.alive,
            }
        })
        .collect();
    // The trash of the state's tick, like its counts: the ledger follows events, which
    // can be ticks ahead of the newest state (`trash_at`).
    let initial: u64 = s.patches.iter().map(|p| p.initial).sum();
    let trash = pieces
        .iter()
        .enumerate()
        .filter(|(i, p)| trash_at(p, (*i as u64) < initial, s.t_s) == TrashAt::OnGround)
        .map(|(_, p)| [p.x, p.y])
        .collect();
    // Only the tail is looked at: the listed kinds among the latest events.
    let mut notices: Vec<Notice> = events
        .iter()
        .rev()
        .filter(|e| is_notice(&e.kind))
        .take(NOTICES)
        .map(|e| Notice::of(&EventRow::new(e)))
        .collect();
    notices.reverse();
    Frame {
        tick: s.tick,
        t_s: s.t_s,
        ticks_total: s.ticks_total,
        finished: s.finished,
        arena: s.arena,
        alive: robots.iter().filter(|r| r.alive).count() as u32,
        robots,
        trash,
        patches: [0, 1].map(|i| PatchView {
            collected: s.patches[i].collected,
            remaining: s.patches[i].remaining,
        }),
        allocation,
        notices,
    }
}

/// One point of the allocation plot.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct HistoryPoint {
    pub t_s: f64,
    pub allocation: Allocation,
    pub alive: u32,
}

impl HistoryPoint {
    pub fn of(frame: &Frame) -> Self {
        HistoryPoint {
            t_s: frame.t_s,
            allocation: frame.allocation,
            alive: frame.alive,
        }
    }
}

impl From<&Sample> for HistoryPoint {
    fn from(s: &Sample) -> Self {
        HistoryPoint {
            t_s: s.t_s,
            allocation: s.allocation,
            alive: s.alive,
        }
    }
}

/// The allocation plot's points, at most `cap`: when full, every other point is dropped,
/// so a long run keeps an even sampling of its whole length in bounded memory.
#[derive(Debug, Clone, Default)]
pub struct History {
    points: Vec<HistoryPoint>,
    cap: usize,
    /// Only every `stride`-th offered point is kept.
    stride: usize,
    offered: usize,
}

impl History {
    pub fn new(cap: usize) -> Self {
        History {
            points: Vec::new(),
            cap: cap.max(2),
            stride: 1,
            offered: 0,
        }
    }

    pub fn push(&mut self, p: HistoryPoint) {
        if self.points.last().is_some_and(|l| l.t_s >= p.t_s) {
            return; // the same tick again, or an older state
        }
        // Points kept are those offered at multiples of `stride`; halving keeps the
        // multiples of twice that, so the spacing stays even.
        let n = self.offered;
        self.offered += 1;
        if n % self.stride != 0 {
            return;
        }
        self.points.push(p);
        if self.points.len() >= self.cap {
            let mut i = 0;
            self.points.retain(|_| {
                i += 1;
                i % 2 == 1
            });
            self.stride *= 2;
        }
    }

    pub fn points(&self) -> &[HistoryPoint] {
        &self.points
    }
}

pub(crate) fn patch_number(p: Option<PatchId>) -> u8 {
    p.map_or(0, PatchId::number)
}

/// The latest listed events among `events` (in seq order) up to `t_s`.
fn notices<'a>(events: impl DoubleEndedIterator<Item = &'a EventRow>) -> Vec<Notice> {
    let mut latest: Vec<Notice> = events
        .rev()
        .filter(|e| NOTICE_EVENTS.contains(&e.event))
        .take(NOTICES)
        .map(Notice::of)
        .collect();
    latest.reverse();
    latest
}

/// A finished run's files, to be drawn at any of its trajectory ticks.
#[derive(Debug, Clone)]
pub struct Replay {
    arena: ArenaGeometry,
    ticks_total: u64,
    /// The trajectory rows of each drawn tick, in tick order.
    ticks: Vec<(u64, Vec<TrajectoryRow>)>,
    /// Each robot's patch switches up to each drawn tick, counted from the rows.
    switches: Vec<Vec<u64>>,
    pieces: Vec<Piece>,
    /// The first this many pieces are the initial trash.
    initial_pieces: usize,
    events: Vec<EventRow>,
    history: Vec<HistoryPoint>,
}

/// A run's files that cannot be replayed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ReplayError {
    #[error("trajectories.csv has no row")]
    Empty,
    #[error("trajectories.csv: tick {tick} has {got} robots, tick {first} has {want}")]
    Ragged {
        tick: u64,
        got: usize,
        first: u64,
        want: usize,
    },
}

impl Replay {
    /// The run drawn from its rows; `ticks_total` is the run's length and `initial_pieces`
    /// its initial trash (`summary.json`'s `ticks`, `trash_initial_total`), the first rows
    /// of `trash.csv`, which lists pieces in the order they were placed.
    pub fn new(
        arena: ArenaGeometry,
        ticks_total: u64,
        trajectories: Vec<TrajectoryRow>,
        pieces: Vec<Piece>,
        initial_pieces: usize,
        events: Vec<EventRow>,
        series: &[Sample],
    ) -> Result<Self, ReplayError> {
        let mut by_tick: BTreeMap<u64, Vec<TrajectoryRow>> = BTreeMap::new();
        for r in trajectories {
            by_tick.entry(r.tick).or_default().push(r);
        }
        let ticks: Vec<(u64, Vec<TrajectoryRow>)> = by_tick
            .into_iter()
            .map(|(t, mut rows)| {
                rows.sort_by_key(|r| r.agent);
                (t, rows)
            })
            .collect();
        let (first, want) = match ticks.first() {
            Some((t, rows)) => (*t, rows.len()),
            None => return Err(ReplayError::Empty),
        };
        if let Some((tick, rows)) = ticks.iter().find(|(_, rows)| rows.len() != want) {
            return Err(ReplayError::Ragged {
                tick: *tick,
                got: rows.len(),
                first,
                want,
            });
        }
        // A patch switch is entering the patch other than the one visited last.
        let mut last_visited: Vec<Option<PatchId>> = vec![None; want];
        let mut count = vec![0u64; want];
        let mut switches = Vec::with_capacity(ticks.len());
        for (_, rows) in &ticks {
            for (i, r) in rows.iter().enumerate() {
                if let Some(p) = r.patch {
                    if last_visited[i].is_some_and(|l| l != p) {
                        count[i] += 1;
                    }
                    last_visited[i] = Some(p);
                }
            }
            switches.push(count.clone());
        }
        Ok(Replay {
            arena,
            ticks_total,
            ticks,
            switches,
            pieces,
            initial_pieces,
            events,
            history: series.iter().map(HistoryPoint::from).collect(),
        })
    }

    /// How many frames there are (one per trajectory tick).
    pub fn len(&self) -> usize {
        self.ticks.len()
    }

    pub fn is_empty(&self) -> bool {
        self.ticks.is_empty()
    }

    /// The simulated time of each frame.
    pub fn times(&self) -> Vec<f64> {
        self.ticks.iter().map(|(_, rows)| rows[0].t_s).collect()
    }

    pub fn history(&self) -> &[HistoryPoint] {
        &self.history
    }

    /// Frame `i` (clamped to the last).
    pub fn frame(&self, i: usize) -> Frame {
        let i = i.min(self.ticks.len() - 1);
        let (tick, rows) = &self.ticks[i];
        let t = rows[0].t_s;
        let mut patches = [PatchView::default(); 2];
        let mut trash = Vec::new();
        for (i, p) in self.pieces.iter().enumerate() {
            let view = &mut patches[p.patch.index()];
            match trash_at(p, i < self.initial_pieces, t) {
                TrashAt::Unplaced => {}
                TrashAt::Collected => view.collected += 1,
                TrashAt::OnGround => {
                    view.remaining += 1;
                    trash.push([p.x, p.y]);
                }
            }
        }
        let mut allocation = Allocation::default();
        let robots: Vec<RobotView> = rows
            .iter()
            .zip(&self.switches[i])
            .map(|(r, &switches)| {
                match r.patch {
                    Some(PatchId::One) => allocation.patch1 += 1,
                    Some(PatchId::Two) => allocation.patch2 += 1,
                    None => allocation.between += 1,
                }
                let z = r.opinion.map(|o| o.z);
                match z {
                    Some(z) if z > 0.0 => allocation.z_positive += 1,
                    Some(z) if z < 0.0 => allocation.z_negative += 1,
                    _ => {}
                }
                RobotView {
                    id: r.agent,
                    x: r.x,
                    y: r.y,
                    z,
                    b: r.opinion.map(|o| o.b),
                    q: r.opinion.map(|o| o.q),
                    patch: patch_number(r.patch),
                    switches,
                    alive: r.alive,
                }
            })
            .collect();
        let upto = self.events.partition_point(|e| e.tick <= *tick);
        Frame {
            tick: *tick,
            t_s: t,
            ticks_total: self.ticks_total,
            finished: *tick >= self.ticks_total,
            arena: self.arena,
            alive: robots.iter().filter(|r| r.alive).count() as u32,
            robots,
            trash,
            patches,
            allocation,
            notices: notices(self.events[..upto].iter()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tables::Opinion;
    use nodswarm_protocol::PatchGeometry;

    fn arena() -> ArenaGeometry {
        ArenaGeometry {
            half_width_m: 2.0,
            half_height_m: 1.0,
            patches: PatchGeometry {
                inner_x_m: 0.5,
                outer_x_m: 1.5,
                half_height_m: 0.8,
            },
        }
    }

    fn row(tick: u64, agent: u32, x: f64, patch: Option<PatchId>, alive: bool) -> TrajectoryRow {
        TrajectoryRow {
            t_s: tick as f64 * 0.1,
            tick,
            agent,
            x,
            y: 0.0,
            patch,
            alive,
            held_back_m: 0.0,
            opinion: Some(Opinion {
                z: x.signum(),
                b: 0.0,
                u: 1.0,
                q: 1.0,
                s: 1.0,
            }),
        }
    }

    fn event(seq: u64, tick: u64, event: &'static str, agent: Option<u32>) -> EventRow {
        EventRow {
            seq,
            tick,
            t_s: tick as f64 * 0.1,
            wall_ms: 0,
            event,
            agent,
            detail: String::new(),
        }
    }

    /// Two robots over three drawn ticks: robot 1 crosses from patch 2 to patch 1 and dies;
    /// one of two pieces in patch 1 is picked in tick 4.
    fn replay() -> Replay {
        let (one, two) = (Some(PatchId::One), Some(PatchId::Two));
        let rows = vec![
            row(0, 0, 1.0, one, true),
            row(0, 1, -1.0, two, true),
            row(5, 0, 1.0, one, true),
            row(5, 1, 0.0, None, true),
            row(10, 1, 1.0, one, false),
            row(10, 0, 1.0, one, true),
        ];
        let pieces = vec![
            Piece {
                x: 1.0,
                y: 0.1,
                patch: PatchId::One,
                placed_t_s: 0.0,
                picked: Some((0.4, 0)),
            },
            Piece {
                x: 1.2,
                y: -0.1,
                patch: PatchId::One,
                placed_t_s: 0.0,
                picked: None,
            },
        ];
        let events = vec![
            event(0, 0, "joined", Some(0)),
            event(1, 5, "pickup", Some(0)),
            event(2, 8, "died", Some(1)),
        ];
        Replay::new(arena(), 10, rows, pieces, 2, events, &[]).expect("replayable")
    }

    #[test]
    fn a_replayed_frame_shows_the_robots_the_trash_and_the_events_of_its_tick() {
        let r = replay();
        assert_eq!(r.len(), 3);
        let f0 = r.frame(0);
        assert_eq!(f0.trash.len(), 2, "both pieces on the ground at the start");
        assert_eq!((f0.allocation.patch1, f0.allocation.patch2), (1, 1));
        assert!(f0.notices.is_empty(), "a join is not listed");
        let f1 = r.frame(1);
        assert_eq!(
            f1.trash,
            vec![[1.2, -0.1]],
            "the piece picked in tick 4 (0.4 s) is gone by tick 5"
        );
        assert_eq!(
            f1.patches[0],
            PatchView {
                collected: 1,
                remaining: 1
            }
        );
        assert_eq!(f1.allocation.between, 1);
        let f2 = r.frame(2);
        assert_eq!(f2.robots[1].id, 1, "robots in id order");
        assert!(!f2.robots[1].alive);
        assert_eq!(f2.alive, 1);
        assert_eq!(
            f2.robots[1].switches, 1,
            "patch 2, between, then patch 1: one switch"
        );
        assert_eq!(f2.robots[0].switches, 0);
        assert_eq!(f2.notices.len(), 1);
        assert_eq!(
            (f2.notices[0].event, f2.notices[0].agent),
            ("died", Some(1))
        );
        assert!(f2.finished);
        assert_eq!(r.frame(99).tick, 10, "past the end: the last frame");
    }

    #[test]
    fn a_frame_shows_the_trash_as_its_tick_starts_like_the_worlds_state() {
        let dt_s = 0.1;
        let piece = |placed_tick: u64, picked_tick: Option<u64>| Piece {
            x: 1.0,
            y: 0.0,
            patch: PatchId::One,
            placed_t_s: placed_tick as f64 * dt_s,
            picked: picked_tick.map(|k| (k as f64 * dt_s, 0)),
        };
        let at = |k: u64| k as f64 * dt_s;
        // Initial trash picked in tick 0: on the ground in the state of tick 0, as
        // timeseries.csv's first row counts it, collected from tick 1 on.
        let first = piece(0, Some(0));
        assert_eq!(trash_at(&first, true, at(0)), TrashAt::OnGround);
        assert_eq!(trash_at(&first, true, at(1)), TrashAt::Collected);
        // Trash added in tick 7 (also a scheduled placement at t = 0): from tick 8 on.
        let added = piece(7, Some(9));
        assert_eq!(trash_at(&added, false, at(7)), TrashAt::Unplaced);
        assert_eq!(trash_at(&added, false, at(8)), TrashAt::OnGround);
        assert_eq!(trash_at(&added, false, at(9)), TrashAt::OnGround);
        assert_eq!(trash_at(&added, false, at(10)), TrashAt::Collected);
        assert_eq!(
            trash_at(&piece(0, None), false, at(0)),
            TrashAt::Unplaced,
            "added at t = 0, after the state of tick 0"
        );
    }

    #[test]
    fn a_table_missing_a_robot_at_some_tick_is_refused() {
        let rows = vec![
            row(0, 0, 1.0, None, true),
            row(0, 1, 1.0, None, true),
            row(5, 0, 1.0, None, true),
        ];
        let e = Replay::new(arena(), 5, rows, vec![], 0, vec![], &[]).expect_err("ragged accepted");
        assert!(
            matches!(
                e,
                ReplayError::Ragged {
                    tick: 5,
                    got: 1,
                    ..
                }
            ),
            "{e}"
        );
        assert_eq!(
            Replay::new(arena(), 5, vec![], vec![], 0, vec![], &[]).expect_err("empty"),
            ReplayError::Empty
        );
    }

    #[test]
    fn the_history_keeps_an_even_sampling_of_a_long_run_in_bounded_memory() {
        let mut h = History::new(8);
        for i in 0..100 {
            h.push(HistoryPoint {
                t_s: f64::from(i),
                allocation: Allocation::default(),
                alive: 1,
            });
            assert!(h.points().len() < 8);
        }
        let t: Vec<f64> = h.points().iter().map(|p| p.t_s).collect();
        assert_eq!(t[0], 0.0, "the start is kept");
        let gaps: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
        assert!(gaps.iter().all(|g| *g == gaps[0]), "even: {t:?}");
        assert!(*t.last().expect("points") >= 80.0, "reaches the end: {t:?}");
        h.push(HistoryPoint {
            t_s: 1.0,
            allocation: Allocation::default(),
            alive: 1,
        });
        assert!(
            h.points().last().expect("points").t_s >= 80.0,
            "an older point is not kept"
        );
    }
}
