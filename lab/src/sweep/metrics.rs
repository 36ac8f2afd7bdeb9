//! The figures of one run that a sweep compares, from what the run leaves in its folder:
//! `summary.json`, `trajectories.csv` (every robot at every recorded tick, with its
//! position, patch and opinion) and `trash.csv` (every piece, where and when it was placed
//! and when it was picked). The same function measures a run of the one-process reference
//! and a run of the distributed swarm, so that the two can be compared figure by figure.
//! Pure arithmetic: no files, no clock.
//!
//! Definitions (also in `docs/experiments.md`):
//! - The *allocation* at a recorded tick is where the n live robots are: w1 in patch 1,
//!   w2 in patch 2, w0 between the patches (in neither). The *resource-proportional ideal*
//!   is where the trash still lying in the world is: r1 of its r pieces in patch 1, r2 in
//!   patch 2, none between. The *allocation error* is the total variation distance between
//!   the two distributions over {patch 1, patch 2, between},
//!   1/2 (|w1 / n - r1 / r| + |w2 / n - r2 / r| + w0 / n): 0 when the swarm is split as
//!   the trash is, 1 when every robot is where no trash is. With no robot between it is
//!   |w1 / n - r1 / r|. Ticks with no trash left or no live robot are skipped.
//! - The *opinion allocation error* is the same distance with the robots counted by
//!   opinion instead: |n1 / n - r1 / r|, n1 of the n live robots with an opinion favouring
//!   patch 1 (z > 0).
//! - The *reach region* of a patch (`reach_regions`) is where a robot working in it picks
//!   pieces: the patch rectangle shrunk by `arrive_radius_m` on every side. A robot's
//!   waypoints are drawn uniformly in the rectangle and redrawn once it is within
//!   `arrive_radius_m` of them, so its centre rarely comes closer than that to the edges;
//!   it picks within `pickup_radius_m` p of its centre. A piece at a distance d from an
//!   edge is then reached by no centre for d < a - p, by all that reach the interior for
//!   d > a + p, and half as often at d = a: the region's edge. Every policy draws its
//!   waypoints in the rectangle (NOD's x is rho tanh(k z), and tanh(k |z|) is above 0.99
//!   at 98 % of the recorded ticks of a NOD robot in a patch of the default scenario), so
//!   one region per patch, from the scenario alone, scores every policy in the same world.
//!   (In the default scenario, 12 seeds of 600 s, the pieces left at the end lie within
//!   a = 5 cm of the outer and the y edges.)
//! - The *intake regret* at a recorded tick is R = 1 - sum_i w_i rho_i / (n max_i rho_i),
//!   rho_i the density of the pieces lying in patch i's reach region (pieces per square
//!   metre of it): the share of the intake the swarm forgoes against all its robots working
//!   the densest reach region, robots between the patches forgoing theirs. Ticks with no
//!   piece in reach in either patch, or no live robot, are skipped.
//! - *Re-allocation time* after an instant t0 (a trash event, a kill): the time from t0 to
//!   the first recorded tick from which the allocation error stays within the tolerance
//!   max(0.1, 1 / n) for `SETTLE_S`; none if it never does with `SETTLE_S` of the run
//!   left to show it.
//! - An event's *intake within W s*: of the pieces a trash event added, the share picked
//!   within W s of the event, pooled over the events whose W s end within the run.
//! - *First arrival* after the first trash event: the time from it to the first recorded
//!   tick at which a live robot is in the event's patch that was not in it at its previous
//!   recorded tick.
//! - *Wasted travel*: the distance a robot covers between recorded ticks at both of which
//!   it is in neither patch, summed and averaged over the robots. *Pieces per metre*: the
//!   pieces collected over the distance all robots covered between their recorded ticks.

use nodswarm_monitor_core::ledger::Piece;
use nodswarm_monitor_core::{Summary, TrajectoryRow};
use nodswarm_protocol::PatchId;
use nodswarm_world_core::Scenario;

use crate::declustering;

/// How long the allocation error must stay within tolerance to count as re-allocated.
pub const SETTLE_S: f64 = 10.0;
/// The allocation error a re-allocated swarm may keep, at least (one robot of ten).
pub const SETTLE_TOLERANCE: f64 = 0.1;
/// The window after a trash event over which the intake regret is averaged.
pub const EVENT_REGRET_WINDOW_S: f64 = 30.0;
/// How close a piece's placement time must be to an event's for the piece to be the
/// event's (both are the same tick's time; this only absorbs the text round trip).
const SAME_INSTANT_S: f64 = 1e-6;

/// A rectangle of the arena, [x_min_m, x_max_m] x [y_min_m, y_max_m] (edges included).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rect {
    /// Left edge.
    pub x_min_m: f64,
    /// Right edge.
    pub x_max_m: f64,
    /// Bottom edge.
    pub y_min_m: f64,
    /// Top edge.
    pub y_max_m: f64,
}

impl Rect {
    /// Whether (x, y) lies in the rectangle, edges included.
    pub fn contains(&self, x: f64, y: f64) -> bool {
        (self.x_min_m..=self.x_max_m).contains(&x) && (self.y_min_m..=self.y_max_m).contains(&y)
    }

    /// Its area in square metres (0 for an empty one).
    pub fn area_m2(&self) -> f64 {
        (self.x_max_m - self.x_min_m).max(0.0) * (self.y_max_m - self.y_min_m).max(0.0)
    }
}

/// A trash event as the figures read it: when its pieces appeared and in which patch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrashEventAt {
    /// The simulated time of the tick at which the world placed the pieces (the event's
    /// `t_s` rounded up to a tick), which is their `placed_t_s` in `trash.csv`.
    pub t_s: f64,
    /// The patch that gained the pieces.
    pub patch: PatchId,
}

/// What a run's figures depend on besides its files: the trash events and the kill that
/// re-allocation is measured from, whether the run avoided collisions (for the
/// declustering figures), and the patches' reach regions (for the intake regret).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Moments {
    /// The trash events, in time order.
    pub trash_events: Vec<TrashEventAt>,
    /// When agents were killed.
    pub kill_s: Option<f64>,
    /// Whether collision avoidance was on.
    pub safety: bool,
    /// The reach region of patch 1 and of patch 2 (`reach_regions`); without them there
    /// is no intake regret.
    pub reach: Option<[Rect; 2]>,
}

/// The trash events of `scenario` as the figures read them (`TrashEventAt`), in time
/// order; an event naming no patch (which a validated scenario has not) is left out.
pub fn trash_events(scenario: &Scenario) -> Vec<TrashEventAt> {
    let mut events: Vec<TrashEventAt> = scenario
        .trash
        .events
        .iter()
        .filter_map(|e| {
            PatchId::from_number(e.patch).map(|patch| TrashEventAt {
                t_s: scenario.tick_at(e.t_s) as f64 * scenario.dt_s,
                patch,
            })
        })
        .collect();
    events.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
    events
}

/// The reach region of patch 1 and of patch 2 in `scenario` (see the module's
/// definitions): the patch rectangle shrunk by `arrive_radius_m` on every side, the line
/// at which a working robot picks a piece half as often as in the patch's interior.
pub fn reach_regions(scenario: &Scenario) -> [Rect; 2] {
    let g = scenario.patches;
    let margin = scenario.model.arrive_radius_m;
    let (near, far) = (g.inner_x_m + margin, g.outer_x_m - margin);
    let y = g.half_height_m - margin;
    PatchId::ALL.map(|patch| {
        let (a, b) = (patch.sign() * near, patch.sign() * far);
        Rect {
            x_min_m: a.min(b),
            x_max_m: a.max(b),
            y_min_m: -y,
            y_max_m: y,
        }
    })
}

/// The figures of one run. Rates are per minute of simulated time.
#[derive(Debug, Clone, PartialEq)]
pub struct RunMetrics {
    pub robots: u32,
    pub collected: u64,
    /// Collected over all the trash the run had (initial and added).
    pub collected_share: f64,
    pub collection_per_min: f64,
    /// Mean allocation error (robots counted by position) over the recorded ticks; NaN if
    /// no tick had one.
    pub allocation_error: f64,
    /// Allocation error averaged over the last quarter of the run.
    pub allocation_error_end: f64,
    /// The same two with the robots counted by the sign of their opinion.
    pub allocation_error_opinion: f64,
    pub allocation_error_opinion_end: f64,
    /// Mean share of the live robots between the patches over the recorded ticks.
    pub between_share: Option<f64>,
    /// Mean intake regret over the recorded ticks that have one.
    pub intake_regret: Option<f64>,
    /// Mean intake regret over `EVENT_REGRET_WINDOW_S` after each trash event, averaged
    /// over the events whose window fits in the run.
    pub intake_regret_after_event: Option<f64>,
    /// Of the pieces the trash events added, the share picked within 30 s and 60 s of
    /// their event.
    pub event_collected_30s: Option<f64>,
    pub event_collected_60s: Option<f64>,
    /// From the first trash event to the first robot arriving in its patch.
    pub event_first_arrival_s: Option<f64>,
    /// Entries into the other patch (the world's count), per robot per minute.
    pub patch_switches_per_robot_min: f64,
    /// Sign changes of z between consecutive recorded opinions, per robot per minute.
    pub opinion_switches_per_robot_min: f64,
    /// Mean over the robots whose opinion changed sign of the first time it did; none if
    /// no robot's did.
    pub first_switch_s: Option<f64>,
    /// The share of the robots whose opinion changed sign at least once.
    pub switched_share: f64,
    /// Distance covered between the patches, per robot.
    pub wasted_travel_m: f64,
    /// Pieces collected per metre all the robots covered; none if they covered none.
    pub pieces_per_m: Option<f64>,
    pub realloc_after_event_s: Option<f64>,
    pub realloc_after_kill_s: Option<f64>,
    /// With collision avoidance: when the start cluster dispersed, and the rank
    /// correlation between being held back and switching late.
    pub dispersal_s: Option<f64>,
    pub held_back_vs_switch: Option<f64>,
    /// Robots times minutes of the run: what the per-robot rates are divided by.
    pub robot_minutes: f64,
}

/// The figures' columns in `runs.csv`, in the order of `RunMetrics::cells`.
pub const COLUMNS: [&str; 25] = [
    "robots",
    "collected",
    "collected_share",
    "collection_per_min",
    "allocation_error",
    "allocation_error_end",
    "allocation_error_opinion",
    "allocation_error_opinion_end",
    "between_share",
    "intake_regret",
    "intake_regret_after_event",
    "event_collected_30s",
    "event_collected_60s",
    "event_first_arrival_s",
    "patch_switches_per_robot_min",
    "opinion_switches_per_robot_min",
    "first_switch_s",
    "switched_share",
    "wasted_travel_m",
    "pieces_per_m",
    "realloc_after_event_s",
    "realloc_after_kill_s",
    "dispersal_s",
    "held_back_vs_switch",
    "robot_minutes",
];

impl RunMetrics {
    /// The figures as table cells (an absent one is empty), in `COLUMNS` order.
    pub fn cells(&self) -> Vec<String> {
        let opt = |v: Option<f64>| v.map_or(String::new(), |v| v.to_string());
        let finite = |v: f64| opt(v.is_finite().then_some(v));
        vec![
            self.robots.to_string(),
            self.collected.to_string(),
            self.collected_share.to_string(),
            self.collection_per_min.to_string(),
            finite(self.allocation_error),
            finite(self.allocation_error_end),
            finite(self.allocation_error_opinion),
            finite(self.allocation_error_opinion_end),
            opt(self.between_share),
            opt(self.intake_regret),
            opt(self.intake_regret_after_event),
            opt(self.event_collected_30s),
            opt(self.event_collected_60s),
            opt(self.event_first_arrival_s),
            self.patch_switches_per_robot_min.to_string(),
            self.opinion_switches_per_robot_min.to_string(),
            opt(self.first_switch_s),
            self.switched_share.to_string(),
            self.wasted_travel_m.to_string(),
            opt(self.pieces_per_m),
            opt(self.realloc_after_event_s),
            opt(self.realloc_after_kill_s),
            opt(self.dispersal_s),
            opt(self.held_back_vs_switch),
            self.robot_minutes.to_string(),
        ]
    }
}

/// One recorded tick: its figures, where defined.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Frame {
    t_s: f64,
    /// The allocation error, robots counted by position.
    error: Option<f64>,
    /// The allocation error, robots counted by opinion.
    error_opinion: Option<f64>,
    /// The share of the live robots between the patches.
    between: Option<f64>,
    /// The intake regret.
    regret: Option<f64>,
    /// The allocation error a settled swarm may keep here.
    tolerance: f64,
}

/// The mean of `xs`, none if it is empty.
fn mean(xs: impl IntoIterator<Item = f64>) -> Option<f64> {
    let (sum, n) = xs
        .into_iter()
        .fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    (n > 0).then(|| sum / n as f64)
}

/// The allocation figures: the mean position and opinion errors over the run and over
/// its last quarter (from `end_from_s`), NaN where no tick has one, and the mean share
/// between the patches.
struct Allocation {
    error: f64,
    error_end: f64,
    opinion: f64,
    opinion_end: f64,
    between: Option<f64>,
}

/// The allocation figures of `frames`, the last quarter from `end_from_s`.
fn allocation(frames: &[Frame], end_from_s: f64) -> Allocation {
    let over = |late: bool, of: fn(&Frame) -> Option<f64>| {
        mean(
            frames
                .iter()
                .filter(|f| !late || f.t_s >= end_from_s)
                .filter_map(of),
        )
        .unwrap_or(f64::NAN)
    };
    Allocation {
        error: over(false, |f| f.error),
        error_end: over(true, |f| f.error),
        opinion: over(false, |f| f.error_opinion),
        opinion_end: over(true, |f| f.error_opinion),
        between: mean(frames.iter().filter_map(|f| f.between)),
    }
}

/// The figures of a run from its summary, its trajectory rows (in file order: by tick,
/// then by robot) and its pieces.
pub fn measure(
    summary: &Summary,
    trajectories: &[TrajectoryRow],
    trash: &[Piece],
    moments: Moments,
) -> RunMetrics {
    let robots = summary.agents.max(1);
    let end_s = summary.sim_time_s;
    let minutes = end_s / 60.0;
    let per_min = |count: f64| if minutes > 0.0 { count / minutes } else { 0.0 };
    let per_robot_min = |count: f64| per_min(count) / f64::from(robots);
    let all_trash = summary.trash_initial_total + summary.trash_added_total;
    let collected = summary.trash_collected_total;
    let frames = frames(trajectories, trash, moments.reach.as_ref());
    let alloc = allocation(&frames, 0.75 * end_s);
    let firsts = first_switches(trajectories);
    let (dispersal_s, held_back_vs_switch) = if moments.safety {
        declustering::run_stats(trajectories).map_or((None, None), |s| {
            (s.dispersal_s, s.spearman_held_back_vs_switch)
        })
    } else {
        (None, None)
    };
    let events = &moments.trash_events;
    let first_event = events.first();
    let travelled = travel(trajectories);
    RunMetrics {
        robots: summary.agents,
        collected,
        collected_share: if all_trash > 0 {
            collected as f64 / all_trash as f64
        } else {
            0.0
        },
        collection_per_min: per_min(collected as f64),
        allocation_error: alloc.error,
        allocation_error_end: alloc.error_end,
        allocation_error_opinion: alloc.opinion,
        allocation_error_opinion_end: alloc.opinion_end,
        between_share: alloc.between,
        intake_regret: mean(frames.iter().filter_map(|f| f.regret)),
        intake_regret_after_event: regret_after_events(&frames, events, end_s),
        event_collected_30s: event_collected_within(trash, events, 30.0, end_s),
        event_collected_60s: event_collected_within(trash, events, 60.0, end_s),
        event_first_arrival_s: first_event.and_then(|e| first_arrival(trajectories, e)),
        patch_switches_per_robot_min: per_robot_min(summary.switches_total as f64),
        opinion_switches_per_robot_min: per_robot_min(opinion_switches(trajectories) as f64),
        first_switch_s: mean(firsts.iter().copied()),
        switched_share: firsts.len() as f64 / f64::from(robots),
        wasted_travel_m: travelled.between_m / f64::from(robots),
        pieces_per_m: (travelled.total_m > 0.0).then(|| collected as f64 / travelled.total_m),
        realloc_after_event_s: first_event.and_then(|e| settle_time(&frames, e.t_s, end_s)),
        realloc_after_kill_s: moments
            .kill_s
            .and_then(|t0| settle_time(&frames, t0, end_s)),
        dispersal_s,
        held_back_vs_switch,
        robot_minutes: f64::from(robots) * minutes,
    }
}
/// A run folder's trajectory rows in the order `measure` reads them (by tick, then by
/// robot), checked to be the run's: at least one row, none twice (the same tick and
/// robot), and as many pieces in `trash.csv` as the summary says the run placed. Rows
/// in another order are put in order; a duplicate or a missing table is refused, since
/// it would change the figures without a word. The reason, naming the file, if not.
pub fn run_tables(
    summary: &Summary,
    mut trajectories: Vec<TrajectoryRow>,
    trash: &[Piece],
) -> Result<Vec<TrajectoryRow>, String> {
    if trajectories.is_empty() {
        return Err("trajectories.csv has no row: the run recorded no robot".into());
    }
    trajectories.sort_by_key(|r| (r.tick, r.agent));
    if let Some(w) = trajectories
        .windows(2)
        .find(|w| (w[0].tick, w[0].agent) == (w[1].tick, w[1].agent))
    {
        return Err(format!(
            "trajectories.csv holds robot {} at tick {} more than once",
            w[0].agent, w[0].tick
        ));
    }
    let placed = summary.trash_initial_total + summary.trash_added_total;
    if trash.len() as u64 != placed {
        return Err(format!(
            "trash.csv lists {} pieces, and summary.json says the run placed {placed}",
            trash.len()
        ));
    }
    Ok(trajectories)
}

/// The recorded ticks with their figures; `reach` gives the intake regret.
fn frames(
    trajectories: &[TrajectoryRow],
    trash: &[Piece],
    reach: Option<&[Rect; 2]>,
) -> Vec<Frame> {
    let in_reach: Vec<bool> = trash
        .iter()
        .map(|p| reach.is_some_and(|r| r[p.patch.index()].contains(p.x, p.y)))
        .collect();
    let areas = reach.map(|r| r.map(|rect| rect.area_m2()));
    let mut frames = Vec::new();
    let mut rows = trajectories;
    while let Some(first) = rows.first() {
        let n = rows.iter().take_while(|r| r.tick == first.tick).count();
        let (tick, rest) = rows.split_at(n);
        rows = rest;
        let t_s = first.t_s;
        let mut lying = [0usize; 2];
        let mut reachable = [0usize; 2];
        for (p, reached) in trash.iter().zip(&in_reach) {
            if lies_at(p, t_s) {
                lying[p.patch.index()] += 1;
                reachable[p.patch.index()] += usize::from(*reached);
            }
        }
        let robots = Census::of(tick);
        frames.push(Frame {
            t_s,
            error: robots.position_error(lying),
            error_opinion: robots.opinion_error(lying),
            between: (robots.live > 0).then(|| robots.between() as f64 / robots.live as f64),
            regret: areas.and_then(|a| robots.regret(reachable, a)),
            tolerance: SETTLE_TOLERANCE.max(1.0 / robots.live.max(1) as f64),
        });
    }
    frames
}

/// Where the live robots of one recorded tick are, and what their opinions favour.
struct Census {
    /// Live robots.
    live: usize,
    /// Live robots in patch 1 and in patch 2, by position.
    in_patch: [usize; 2],
    /// Live robots with an opinion, and those of them with z > 0.
    with_opinion: usize,
    favouring_one: usize,
}

impl Census {
    fn of(tick: &[TrajectoryRow]) -> Self {
        let mut c = Census {
            live: 0,
            in_patch: [0; 2],
            with_opinion: 0,
            favouring_one: 0,
        };
        for r in tick.iter().filter(|r| r.alive) {
            c.live += 1;
            if let Some(p) = r.patch {
                c.in_patch[p.index()] += 1;
            }
            if let Some(o) = r.opinion {
                c.with_opinion += 1;
                c.favouring_one += usize::from(o.z > 0.0);
            }
        }
        c
    }

    /// Live robots between the patches.
    fn between(&self) -> usize {
        self.live - self.in_patch[0] - self.in_patch[1]
    }

    /// 1/2 (|w1 / n - r1 / r| + |w2 / n - r2 / r| + w0 / n) for `lying` = [r1, r2].
    fn position_error(&self, lying: [usize; 2]) -> Option<f64> {
        let r = lying[0] + lying[1];
        (self.live > 0 && r > 0).then(|| {
            let n = self.live as f64;
            let gap = |i: usize| (self.in_patch[i] as f64 / n - lying[i] as f64 / r as f64).abs();
            0.5 * (gap(0) + gap(1) + self.between() as f64 / n)
        })
    }

    /// |n1 / n - r1 / r| over the live robots with an opinion.
    fn opinion_error(&self, lying: [usize; 2]) -> Option<f64> {
        let r = lying[0] + lying[1];
        (self.with_opinion > 0 && r > 0).then(|| {
            (self.favouring_one as f64 / self.with_opinion as f64 - lying[0] as f64 / r as f64)
                .abs()
        })
    }

    /// 1 - sum_i w_i rho_i / (n max_i rho_i), rho_i = `reachable`[i] / `areas_m2`[i];
    /// none with no live robot or no piece in reach.
    fn regret(&self, reachable: [usize; 2], areas_m2: [f64; 2]) -> Option<f64> {
        let density = |i: usize| {
            if areas_m2[i] > 0.0 {
                reachable[i] as f64 / areas_m2[i]
            } else {
                0.0
            }
        };
        let rho = [density(0), density(1)];
        let best = rho[0].max(rho[1]);
        (self.live > 0 && best > 0.0).then(|| {
            let intake = self.in_patch[0] as f64 * rho[0] + self.in_patch[1] as f64 * rho[1];
            1.0 - intake / (self.live as f64 * best)
        })
    }
}

/// Whether piece `p` lies in the world at the recorded tick of time `t_s` (the state
/// after the step that ended then: placed by then, not yet picked). A piece picked at
/// `t_s` is gone from the state recorded at `t_s`.
fn lies_at(p: &Piece, t_s: f64) -> bool {
    p.placed_t_s <= t_s && p.picked.is_none_or(|(picked, _)| picked > t_s)
}

/// From `t0`, how long until the allocation error stays within tolerance for `SETTLE_S`,
/// a window that must end by `end_s`.
fn settle_time(frames: &[Frame], t0: f64, end_s: f64) -> Option<f64> {
    let after: Vec<&Frame> = frames.iter().filter(|f| f.t_s >= t0).collect();
    for (i, start) in after.iter().enumerate() {
        let holds = after[i..]
            .iter()
            .take_while(|f| f.t_s < start.t_s + SETTLE_S)
            .all(|f| f.error.is_none_or(|e| e <= f.tolerance));
        let window_fits = start.t_s + SETTLE_S <= end_s + 1e-9;
        if holds && window_fits && start.error.is_some() {
            return Some(start.t_s - t0);
        }
    }
    None
}

/// Sign changes of each robot's z between its consecutive recorded opinions.
fn opinion_switches(trajectories: &[TrajectoryRow]) -> u64 {
    let mut last: std::collections::HashMap<u32, f64> = std::collections::HashMap::new();
    let mut switches = 0;
    for r in trajectories {
        if let Some(o) = r.opinion {
            if let Some(z) = last.insert(r.agent, o.z) {
                if z * o.z < 0.0 {
                    switches += 1;
                }
            }
        }
    }
    switches
}

/// Each robot's first sign change of z between consecutive recorded opinions: the time of
/// the later of the two, for the robots that had one.
fn first_switches(trajectories: &[TrajectoryRow]) -> Vec<f64> {
    let mut last: std::collections::HashMap<u32, f64> = std::collections::HashMap::new();
    let mut first: std::collections::BTreeMap<u32, f64> = std::collections::BTreeMap::new();
    for r in trajectories {
        if let Some(o) = r.opinion {
            if let Some(z) = last.insert(r.agent, o.z) {
                if z * o.z < 0.0 {
                    first.entry(r.agent).or_insert(r.t_s);
                }
            }
        }
    }
    first.into_values().collect()
}

/// The mean intake regret over [t_e, t_e + `EVENT_REGRET_WINDOW_S`] after each event
/// whose window ends by `end_s` and holds a tick with a regret, averaged over the events.
fn regret_after_events(frames: &[Frame], events: &[TrashEventAt], end_s: f64) -> Option<f64> {
    mean(
        events
            .iter()
            .filter(|e| e.t_s + EVENT_REGRET_WINDOW_S <= end_s + 1e-9)
            .filter_map(|e| {
                mean(
                    frames
                        .iter()
                        .filter(|f| f.t_s >= e.t_s && f.t_s <= e.t_s + EVENT_REGRET_WINDOW_S)
                        .filter_map(|f| f.regret),
                )
            }),
    )
}

/// Of the pieces the events added (placed after t = 0 at an event's time, in its patch),
/// the share picked within `window_s` of their placement, pooled over the events whose
/// window ends by `end_s`; none if no such event added a piece.
fn event_collected_within(
    trash: &[Piece],
    events: &[TrashEventAt],
    window_s: f64,
    end_s: f64,
) -> Option<f64> {
    let fitting: Vec<&TrashEventAt> = events
        .iter()
        .filter(|e| e.t_s > 0.0 && e.t_s + window_s <= end_s + 1e-9)
        .collect();
    let added: Vec<&Piece> = trash
        .iter()
        .filter(|p| {
            p.placed_t_s > 0.0
                && fitting
                    .iter()
                    .any(|e| e.patch == p.patch && (p.placed_t_s - e.t_s).abs() <= SAME_INSTANT_S)
        })
        .collect();
    let soon = added
        .iter()
        .filter(|p| {
            p.picked
                .is_some_and(|(t, _)| t - p.placed_t_s <= window_s + 1e-9)
        })
        .count();
    (!added.is_empty()).then(|| soon as f64 / added.len() as f64)
}

/// From `event` to the first recorded tick (at or after it) at which a live robot is in
/// the event's patch that was not in it at its previous recorded tick.
fn first_arrival(trajectories: &[TrajectoryRow], event: &TrashEventAt) -> Option<f64> {
    let target = Some(event.patch);
    let mut last: std::collections::HashMap<u32, Option<PatchId>> =
        std::collections::HashMap::new();
    for r in trajectories {
        let before = last.insert(r.agent, r.patch);
        let arrived = before.is_some_and(|p| p != target) && r.patch == target && r.alive;
        if arrived && r.t_s >= event.t_s {
            return Some(r.t_s - event.t_s);
        }
    }
    None
}

/// The distance the robots covered between their consecutive recorded positions: in all,
/// and between recorded ticks at both of which the robot was in neither patch.
struct Travel {
    total_m: f64,
    between_m: f64,
}

fn travel(trajectories: &[TrajectoryRow]) -> Travel {
    let mut last: std::collections::HashMap<u32, &TrajectoryRow> = std::collections::HashMap::new();
    let mut t = Travel {
        total_m: 0.0,
        between_m: 0.0,
    };
    for r in trajectories {
        if let Some(prev) = last.insert(r.agent, r) {
            let step = (r.x - prev.x).hypot(r.y - prev.y);
            t.total_m += step;
            if prev.patch.is_none() && r.patch.is_none() {
                t.between_m += step;
            }
        }
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;
    use nodswarm_monitor_core::tables::Opinion;

    fn row(tick: u64, agent: u32, x: f64, z: f64) -> TrajectoryRow {
        let patch = if (0.5..=1.0).contains(&x) {
            Some(PatchId::One)
        } else if (-1.0..=-0.5).contains(&x) {
            Some(PatchId::Two)
        } else {
            None
        };
        TrajectoryRow {
            t_s: tick as f64,
            tick,
            agent,
            x,
            y: 0.0,
            patch,
            alive: true,
            held_back_m: 0.0,
            opinion: Some(Opinion {
                z,
                b: 0.0,
                u: 1.3,
                q: 1.0,
                s: 1.0,
            }),
        }
    }

    fn piece(patch: PatchId, placed_t_s: f64, picked_t_s: Option<f64>) -> Piece {
        Piece {
            x: 0.0,
            y: 0.0,
            patch,
            placed_t_s,
            picked: picked_t_s.map(|t| (t, 0)),
        }
    }

    fn summary(agents: u32, sim_time_s: f64) -> Summary {
        let mut s: Summary = serde_json::from_value(serde_json::json!({
            "finished": true, "sim_time_s": sim_time_s, "ticks": 0, "agents": agents,
            "agents_alive": agents, "agent_pids": [], "switches_total": 0,
            "trash_initial_total": 0, "trash_added_total": 0, "trash_collected_total": 0,
            "trash_remaining_total": 0, "patches": [], "deaths": [], "missed_commands": 0,
            "rejoins": 0, "min_pair_distance_m": null, "safety_violations": 0,
            "infeasible_solves": 0, "dropped": {}, "monitor_gaps": [],
            "arena": {"half_width_m": 1.6, "half_height_m": 1.0, "patches":
                {"inner_x_m": 0.5, "outer_x_m": 1.0, "half_height_m": 0.6}},
            "wall": {"elapsed_s": 1.0, "ticks_per_s": 1.0}
        }))
        .expect("a summary");
        s.agents = agents;
        s
    }

    #[test]
    fn the_allocation_error_is_the_distance_between_opinion_shares_and_trash_shares() {
        // Four robots, three favouring patch 1; trash 1 : 1 until t = 2, when the patch-2
        // piece is picked: error |3/4 - 1/2| = 1/4, then |3/4 - 1| = 1/4, then (robot 3
        // turned) |1 - 1| = 0.
        let mut rows = Vec::new();
        for tick in 0..4 {
            for agent in 0..4 {
                let z = if agent < 3 || tick == 3 { 1.0 } else { -1.0 };
                rows.push(row(tick, agent, 0.75 * z, z));
            }
        }
        let trash = [
            piece(PatchId::One, 0.0, None),
            piece(PatchId::Two, 0.0, Some(2.0)),
        ];
        // Every robot is in the patch its opinion favours, so the count by position and
        // the count by opinion agree.
        let f = frames(&rows, &trash, None);
        let errors: Vec<_> = f.iter().map(|f| f.error.expect("defined")).collect();
        assert_eq!(errors, [0.25, 0.25, 0.25, 0.0]);
        let by_opinion: Vec<_> = f
            .iter()
            .map(|f| f.error_opinion.expect("defined"))
            .collect();
        assert_eq!(by_opinion, errors);
        let m = measure(&summary(4, 4.0), &rows, &trash, Moments::default());
        assert_eq!(m.allocation_error, 0.75 / 4.0);
        assert_eq!(m.allocation_error_opinion, 0.75 / 4.0);
        assert_eq!(m.between_share, Some(0.0));
        // Without reach regions there is no intake regret.
        assert_eq!(m.intake_regret, None);
        // One sign change, by robot 3, over 4 robots and 4 s.
        assert_eq!(m.opinion_switches_per_robot_min, 1.0 / 4.0 / (4.0 / 60.0));
        // Robot 3 jumped from patch 2 to patch 1, never recorded between them: no waste.
        assert_eq!(m.wasted_travel_m, 0.0);
    }

    #[test]
    fn a_run_s_tables_are_read_in_order_and_a_duplicate_or_a_missing_table_is_refused() {
        let mut rows = Vec::new();
        for tick in 0..4 {
            for agent in 0..3 {
                let z = if (tick + u64::from(agent)) % 3 == 0 {
                    1.0
                } else {
                    -1.0
                };
                rows.push(row(tick, agent, 0.75 * z, z));
            }
        }
        let trash = [
            piece(PatchId::One, 0.0, None),
            piece(PatchId::Two, 0.0, Some(2.0)),
        ];
        let mut s = summary(3, 4.0);
        s.trash_initial_total = 2;
        let ordered = run_tables(&s, rows.clone(), &trash).expect("the run's tables");
        assert_eq!(ordered, rows);
        let figures = measure(&s, &ordered, &trash, Moments::default());
        // Shuffled rows give the same figures.
        let mut shuffled = rows.clone();
        shuffled.reverse();
        shuffled.swap(1, 7);
        let again = run_tables(&s, shuffled, &trash).expect("the run's tables");
        assert_eq!(measure(&s, &again, &trash, Moments::default()), figures);
        // A row twice is refused, whatever it would do to the figures.
        let mut doubled = rows.clone();
        doubled.push(rows[4].clone());
        assert_eq!(
            run_tables(&s, doubled, &trash),
            Err("trajectories.csv holds robot 1 at tick 1 more than once".into())
        );
        // Header-only tables.
        assert_eq!(
            run_tables(&s, Vec::new(), &trash),
            Err("trajectories.csv has no row: the run recorded no robot".into())
        );
        assert_eq!(
            run_tables(&s, rows, &[]),
            Err("trash.csv lists 0 pieces, and summary.json says the run placed 2".into())
        );
    }

    #[test]
    fn a_piece_placed_later_counts_from_its_placement_and_no_trash_is_no_sample() {
        let rows: Vec<_> = (0..3).map(|t| row(t, 0, 0.75, 1.0)).collect();
        // Patch 1 empty until t = 1, patch 2 has the only piece until then: error 1, then
        // |1 - 1/2| = 1/2; at t = 2 all trash is gone: no sample.
        let trash = [
            piece(PatchId::Two, 0.0, Some(2.0)),
            piece(PatchId::One, 1.0, Some(2.0)),
        ];
        let errors: Vec<_> = frames(&rows, &trash, None)
            .iter()
            .map(|f| f.error)
            .collect();
        assert_eq!(errors, [Some(1.0), Some(0.5), None]);
    }

    #[test]
    fn re_allocation_is_the_start_of_the_first_window_that_stays_within_tolerance() {
        let frame = |t_s: f64, e: f64| Frame {
            t_s,
            error: Some(e),
            tolerance: 0.1,
            ..blank(t_s)
        };
        // The error falls within 0.1 at t = 3 but leaves it at t = 5, falls again at
        // t = 6 and stays for 10 s: re-allocated 6 - 2 = 4 s after t0 = 2.
        let mut frames: Vec<Frame> = [0.5, 0.5, 0.5, 0.05, 0.05, 0.3]
            .iter()
            .enumerate()
            .map(|(t, e)| frame(t as f64, *e))
            .collect();
        frames.extend((6..30).map(|t| frame(f64::from(t), 0.0)));
        assert_eq!(settle_time(&frames, 2.0, 30.0), Some(4.0));
        // A run that never comes within tolerance never re-allocates.
        let never: Vec<Frame> = (0..30).map(|t| frame(f64::from(t), 0.5)).collect();
        assert_eq!(settle_time(&never, 2.0, 30.0), None);
        // Within tolerance from t0 to the end, but too little run left to show it stays.
        let short: Vec<Frame> = (0..5).map(|t| frame(f64::from(t), 0.0)).collect();
        assert_eq!(settle_time(&short, 1.0, 4.0), None);
        assert_eq!(settle_time(&frames, 2.0, 15.0), None);
        assert_eq!(settle_time(&frames, 2.0, 16.0), Some(4.0));
    }

    #[test]
    fn wasted_travel_is_the_distance_covered_between_the_patches() {
        // Robot 0 crosses from patch 1 to patch 2: x = 0.75, 0.5 (the edge, in patch 1),
        // 0.375, 0.125, -0.125, -0.5 (in patch 2), -0.75. Between the patches at both ends
        // only from 0.375 to 0.125 and from 0.125 to -0.125: 0.5 m.
        let xs = [0.75, 0.5, 0.375, 0.125, -0.125, -0.5, -0.75];
        let rows: Vec<_> = xs
            .iter()
            .enumerate()
            .map(|(t, x)| row(t as u64, 0, *x, *x))
            .collect();
        assert_eq!(travel(&rows).between_m, 0.5);
        // Its opinion changed sign once on the way (z follows x here), at t = 4.
        assert_eq!(opinion_switches(&rows), 1);
        assert_eq!(first_switches(&rows), [4.0]);
    }

    /// A frame with nothing defined at `t_s`.
    fn blank(t_s: f64) -> Frame {
        Frame {
            t_s,
            error: None,
            error_opinion: None,
            between: None,
            regret: None,
            tolerance: SETTLE_TOLERANCE,
        }
    }

    fn close(actual: f64, expected: f64) -> bool {
        (actual - expected).abs() < 1e-12
    }

    fn placed_at(x: f64, y: f64, patch: PatchId, placed_t_s: f64, picked: Option<f64>) -> Piece {
        Piece {
            x,
            y,
            ..piece(patch, placed_t_s, picked)
        }
    }

    #[test]
    fn robots_between_the_patches_count_against_the_allocation_and_opinions_keep_their_own_count() {
        // Tick 0: robot 0 in patch 1 (z > 0), robot 1 in patch 2 (z < 0), robots 2 and 3
        // between (x = 0) heading for patch 1 (z > 0), robot 4 dead in patch 1. Trash 1 : 1.
        // By position: w = (1, 1, between 2) of n = 4:
        //   1/2 (|1/4 - 1/2| + |1/4 - 1/2| + 2/4) = 1/2 (1/4 + 1/4 + 1/2) = 1/2.
        // By opinion: 3 of 4 favour patch 1: |3/4 - 1/2| = 1/4.
        // Tick 1: robots 2 and 3 are in patch 1: by position |3/4 - 1/2| = 1/4, no robot
        // between; by opinion still 1/4.
        let mut rows = Vec::new();
        for tick in 0..2 {
            let x_between = if tick == 0 { 0.0 } else { 0.75 };
            for (agent, x, z) in [
                (0, 0.75, 1.0),
                (1, -0.75, -1.0),
                (2, x_between, 1.0),
                (3, x_between, 1.0),
                (4, 0.75, 1.0),
            ] {
                let mut r = row(tick, agent, x, z);
                r.alive = agent != 4;
                rows.push(r);
            }
        }
        let trash = [
            piece(PatchId::One, 0.0, None),
            piece(PatchId::Two, 0.0, None),
        ];
        let f = frames(&rows, &trash, None);
        assert_eq!(
            f.iter().map(|f| f.error).collect::<Vec<_>>(),
            [Some(0.5), Some(0.25)]
        );
        assert_eq!(
            f.iter().map(|f| f.error_opinion).collect::<Vec<_>>(),
            [Some(0.25), Some(0.25)]
        );
        // A 1 s run: the last quarter is from 0.75 s, tick 1 alone.
        let m = measure(&summary(5, 1.0), &rows, &trash, Moments::default());
        assert_eq!(m.allocation_error, 0.375);
        assert_eq!(m.allocation_error_end, 0.25);
        assert_eq!(m.allocation_error_opinion, 0.25);
        assert_eq!(m.allocation_error_opinion_end, 0.25);
        // Half the live robots between at tick 0, none at tick 1.
        assert_eq!(m.between_share, Some(0.25));
    }

    #[test]
    fn the_intake_regret_counts_only_the_pieces_in_reach() {
        // Reach regions of 0.3 m x 1 m = 0.3 m2 each. Patch 1: 3 pieces in reach, density
        // 10 per m2. Patch 2: 1 piece in reach (density 10/3) and 2 outside the region
        // (at its outer edge x = -0.95, and at y = 0.55), which must not count.
        // Robots: 2 in patch 1, 1 in patch 2, 1 between; n = 4.
        // R = 1 - (2 * 10 + 1 * 10/3) / (4 * 10) = 1 - (70/3) / 40 = 1 - 7/12 = 5/12.
        // (Counting the 2 out of reach, patch 2 would be as dense as patch 1: R = 1/4.)
        let reach = [
            Rect {
                x_min_m: 0.6,
                x_max_m: 0.9,
                y_min_m: -0.5,
                y_max_m: 0.5,
            },
            Rect {
                x_min_m: -0.9,
                x_max_m: -0.6,
                y_min_m: -0.5,
                y_max_m: 0.5,
            },
        ];
        let mut rows = Vec::new();
        for tick in 0..2 {
            for (agent, x) in [(0, 0.75), (1, 0.75), (2, -0.75), (3, 0.0)] {
                rows.push(row(tick, agent, x, x));
            }
        }
        // The pieces in reach are all picked at t = 1: at tick 1 only the two out of
        // reach lie, and the tick has no regret.
        let trash = [
            placed_at(0.7, 0.0, PatchId::One, 0.0, Some(1.0)),
            placed_at(0.8, 0.2, PatchId::One, 0.0, Some(1.0)),
            placed_at(0.6, -0.5, PatchId::One, 0.0, Some(1.0)),
            placed_at(-0.7, 0.1, PatchId::Two, 0.0, Some(1.0)),
            placed_at(-0.95, 0.0, PatchId::Two, 0.0, None),
            placed_at(-0.7, 0.55, PatchId::Two, 0.0, None),
        ];
        let regrets: Vec<_> = frames(&rows, &trash, Some(&reach))
            .iter()
            .map(|f| f.regret)
            .collect();
        assert_eq!(regrets.len(), 2);
        assert!(
            close(regrets[0].expect("a regret at tick 0"), 5.0 / 12.0),
            "{regrets:?}"
        );
        assert_eq!(regrets[1], None);
        let moments = Moments {
            reach: Some(reach),
            ..Moments::default()
        };
        let m = measure(&summary(4, 2.0), &rows, &trash, moments);
        assert!(close(m.intake_regret.expect("a regret"), 5.0 / 12.0));
    }

    #[test]
    fn the_reach_region_is_the_patch_less_the_margin_a_robot_keeps_from_its_edges() {
        // The default scenario: patches [0.5, 1] x [-0.6, 0.6] and their mirror image,
        // arrive radius 0.05 m: [0.55, 0.95] x [-0.55, 0.55], 0.4 x 1.1 = 0.44 m2 each.
        let mut scenario = Scenario::default_scenario();
        let [one, two] = reach_regions(&scenario);
        assert!(close(one.x_min_m, 0.55) && close(one.x_max_m, 0.95));
        assert!(close(one.y_min_m, -0.55) && close(one.y_max_m, 0.55));
        assert!(close(two.x_min_m, -0.95) && close(two.x_max_m, -0.55));
        assert_eq!((two.y_min_m, two.y_max_m), (one.y_min_m, one.y_max_m));
        assert!(close(one.area_m2(), 0.44) && close(two.area_m2(), 0.44));
        // A piece 4 cm from the outer edge is out of reach, one 6 cm from it is in.
        assert!(!one.contains(0.96, 0.0) && one.contains(0.94, 0.0));
        assert!(!two.contains(-0.96, 0.0) && two.contains(-0.94, 0.0));
        assert!(!one.contains(0.75, 0.56));
        // The pickup radius does not move the line: it only widens the band around it in
        // which pieces are picked some of the time.
        scenario.trash.pickup_radius_m = 0.2;
        assert_eq!(reach_regions(&scenario), [one, two]);
        // Arrive radius 0.15 m: [0.65, 0.85] x [-0.45, 0.45], 0.18 m2.
        scenario.model.arrive_radius_m = 0.15;
        let [one, _] = reach_regions(&scenario);
        assert!(close(one.x_min_m, 0.65) && close(one.x_max_m, 0.85));
        assert!(close(one.area_m2(), 0.18));
    }

    #[test]
    fn a_trash_event_s_pieces_appear_at_the_tick_its_time_falls_in() {
        // The default scenario's event: 30 pieces in patch 2 at 60 s, tick 1200 of 0.05 s.
        let mut scenario = Scenario::default_scenario();
        assert_eq!(
            trash_events(&scenario),
            [TrashEventAt {
                t_s: 1200.0 * 0.05,
                patch: PatchId::Two
            }]
        );
        // An event at 30.02 s is placed at the next tick, 601 * 0.05 = 30.05 s; events
        // come in time order.
        scenario.trash.events[0].t_s = 30.02;
        scenario.trash.events.insert(
            0,
            nodswarm_world_core::scenario::TrashEvent {
                t_s: 50.0,
                patch: 1,
                count: 3,
            },
        );
        let events = trash_events(&scenario);
        assert_eq!(
            events.iter().map(|e| (e.t_s, e.patch)).collect::<Vec<_>>(),
            [(601.0 * 0.05, PatchId::Two), (1000.0 * 0.05, PatchId::One)]
        );
    }

    #[test]
    fn the_intake_regret_after_events_averages_each_event_s_window() {
        // One frame a second over 100 s. Regret 1 from 20 s to 34 s (15 frames), 0 from
        // 35 s to 39 s (5 frames), none from 40 s to 49 s, 0 from 50 s on.
        let frames: Vec<Frame> = (0..=100)
            .map(|t| {
                let regret = match t {
                    20..=34 => Some(1.0),
                    40..=49 => None,
                    _ => Some(0.0),
                };
                Frame {
                    regret,
                    ..blank(f64::from(t))
                }
            })
            .collect();
        let at = |t_s| TrashEventAt {
            t_s,
            patch: PatchId::Two,
        };
        // The event at 20 s: 21 frames with a regret in [20, 50], 15 of them 1: 15/21 = 5/7.
        // The event at 80 s: its window ends at 110 s, after the run: left out.
        let one = regret_after_events(&frames, &[at(20.0), at(80.0)], 100.0);
        assert!(close(one.expect("a regret"), 5.0 / 7.0), "{one:?}");
        // With an event at 60 s too (all 0 over [60, 90]): (5/7 + 0) / 2 = 5/14.
        let two = regret_after_events(&frames, &[at(20.0), at(60.0)], 100.0);
        assert!(close(two.expect("a regret"), 5.0 / 14.0), "{two:?}");
        assert_eq!(regret_after_events(&frames, &[at(80.0)], 100.0), None);
        assert_eq!(regret_after_events(&frames, &[], 100.0), None);
    }

    #[test]
    fn the_event_intake_is_the_share_of_an_event_s_pieces_picked_within_the_window() {
        let events = [
            TrashEventAt {
                t_s: 20.0,
                patch: PatchId::Two,
            },
            TrashEventAt {
                t_s: 50.0,
                patch: PatchId::One,
            },
            TrashEventAt {
                t_s: 80.0,
                patch: PatchId::Two,
            },
        ];
        let trash = [
            // An initial piece is no event's.
            piece(PatchId::One, 0.0, Some(5.0)),
            // The 20 s event's 4: picked 10 s, 29 s and 50 s after it, and never.
            piece(PatchId::Two, 20.0, Some(30.0)),
            piece(PatchId::Two, 20.0, Some(49.0)),
            piece(PatchId::Two, 20.0, Some(70.0)),
            piece(PatchId::Two, 20.0, None),
            // The 50 s event's 2: picked 35 s after it, and never. Its 60 s window ends at
            // 110 s, after the run's 100 s.
            piece(PatchId::One, 50.0, Some(85.0)),
            piece(PatchId::One, 50.0, None),
            // The 80 s event's: neither window fits.
            piece(PatchId::Two, 80.0, Some(81.0)),
        ];
        // Within 30 s: 2 of the first event's 4, 0 of the second's 2: 2/6 = 1/3.
        let s30 = event_collected_within(&trash, &events, 30.0, 100.0);
        assert!(close(s30.expect("a share"), 1.0 / 3.0), "{s30:?}");
        // Within 60 s: the first event's alone, 3 of 4.
        assert_eq!(
            event_collected_within(&trash, &events, 60.0, 100.0),
            Some(0.75)
        );
        let moments = Moments {
            trash_events: events.to_vec(),
            ..Moments::default()
        };
        let rows = [row(0, 0, 0.75, 1.0), row(100, 0, 0.75, 1.0)];
        let m = measure(&summary(1, 100.0), &rows, &trash, moments);
        assert_eq!(m.event_collected_60s, Some(0.75));
        assert!(close(m.event_collected_30s.expect("a share"), 1.0 / 3.0));
        // A run with no event, or too short for any window: none.
        assert_eq!(event_collected_within(&trash, &[], 30.0, 100.0), None);
        assert_eq!(event_collected_within(&trash, &events, 30.0, 40.0), None);
    }

    #[test]
    fn the_first_arrival_is_the_first_robot_entering_the_event_s_patch_after_it() {
        // x by tick (t = tick s):   0      1      2      3      4
        // robot 0 (patch 2 always) -0.75  -0.75  -0.75  -0.75  -0.75
        // robot 1                   0     -0.75   0      0     -0.75
        // robot 2                   0.75   0.75   0     -0.75  -0.75
        let xs = [
            [-0.75, -0.75, -0.75, -0.75, -0.75],
            [0.0, -0.75, 0.0, 0.0, -0.75],
            [0.75, 0.75, 0.0, -0.75, -0.75],
        ];
        let mut rows = Vec::new();
        for tick in 0..5 {
            for (agent, x) in xs.iter().enumerate() {
                rows.push(row(tick, agent as u32, x[tick as usize], 1.0));
            }
        }
        let event = |t_s, patch| TrashEventAt { t_s, patch };
        // After an event in patch 2 at 2 s: robot 2 arrives at 3 s (robot 1's arrival at
        // 1 s was before it).
        assert_eq!(first_arrival(&rows, &event(2.0, PatchId::Two)), Some(1.0));
        assert_eq!(first_arrival(&rows, &event(0.5, PatchId::Two)), Some(0.5));
        assert_eq!(first_arrival(&rows, &event(4.5, PatchId::Two)), None);
        // Robot 2 starts in patch 1, which is no arrival; nobody enters it later.
        assert_eq!(first_arrival(&rows, &event(0.0, PatchId::One)), None);
        // A dead robot does not arrive: robot 2 dead from 3 s leaves robot 1 at 4 s.
        for r in rows.iter_mut().filter(|r| r.agent == 2 && r.tick >= 3) {
            r.alive = false;
        }
        assert_eq!(first_arrival(&rows, &event(2.0, PatchId::Two)), Some(2.0));
        // measure takes the first event.
        let moments = Moments {
            trash_events: vec![event(2.0, PatchId::Two), event(3.5, PatchId::One)],
            ..Moments::default()
        };
        let m = measure(&summary(3, 4.0), &rows, &[], moments);
        assert_eq!(m.event_first_arrival_s, Some(2.0));
    }

    #[test]
    fn pieces_per_metre_are_the_pieces_collected_over_all_the_distance_travelled() {
        // Robot 0 goes 0.75 -> -0.75 in steps (1.5 m), robot 1 from 0.75 to 1.0 (0.25 m)
        // and stands: 1.75 m in all; 7 pieces collected: 4 per metre.
        let xs0 = [0.75, 0.5, 0.375, 0.125, -0.125, -0.5, -0.75];
        let xs1 = [0.75, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0];
        let mut rows = Vec::new();
        for t in 0..xs0.len() {
            rows.push(row(t as u64, 0, xs0[t], 1.0));
            rows.push(row(t as u64, 1, xs1[t], 1.0));
        }
        let mut s = summary(2, 6.0);
        s.trash_collected_total = 7;
        let m = measure(&s, &rows, &[], Moments::default());
        assert_eq!(m.pieces_per_m, Some(4.0));
        // Wasted travel: robot 0's 0.5 m between the patches, over the 2 robots.
        assert_eq!(m.wasted_travel_m, 0.25);
        // Robots that never move give no figure.
        let still: Vec<_> = (0..3).map(|t| row(t, 0, 0.75, 1.0)).collect();
        let m = measure(&s, &still, &[], Moments::default());
        assert_eq!(m.pieces_per_m, None);
    }

    #[test]
    fn the_cells_follow_the_columns() {
        let rows = [row(0, 0, 0.75, 1.0)];
        let m = measure(&summary(1, 1.0), &rows, &[], Moments::default());
        assert_eq!(m.cells().len(), COLUMNS.len());
    }
}
