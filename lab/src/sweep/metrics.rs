//! The figures of one run that a sweep compares, from what the run leaves in its folder:
//! `summary.json`, `trajectories.csv` (every robot at every recorded tick, with its
//! opinion when it published one) and `trash.csv` (every piece, when it was placed and
//! picked). The same function measures a run of the one-process reference and a run of the
//! distributed swarm, so that the two can be compared figure by figure. Pure arithmetic:
//! no files, no clock.
//!
//! Definitions (also in `docs/experiments.md`):
//! - The *allocation* at a recorded tick is n1 / n, the share of the live robots whose
//!   opinion favours patch 1 (z > 0), among the n live robots with an opinion; the
//!   *resource-proportional ideal* is r1 / r, the share of the trash still lying in the
//!   world that lies in patch 1. The *allocation error* is |n1 / n - r1 / r|: the total
//!   variation distance between the two distributions over the patches, 0 when the swarm
//!   is split as the trash is, 1 when every robot is where no trash is. Ticks with no trash
//!   left or no live robot are skipped.
//! - *Re-allocation time* after an instant t0 (a trash event, a kill): the time from t0 to
//!   the first recorded tick from which the allocation error stays within the tolerance
//!   max(0.1, 1 / n) for `SETTLE_S`; none if it never does with `SETTLE_S` of the run
//!   left to show it.
//! - *Wasted travel*: the distance a robot covers between recorded ticks at both of which
//!   it is in neither patch, summed and averaged over the robots.

use nodswarm_monitor_core::ledger::Piece;
use nodswarm_monitor_core::{Summary, TrajectoryRow};
use nodswarm_protocol::PatchId;

use crate::declustering;

/// How long the allocation error must stay within tolerance to count as re-allocated.
pub const SETTLE_S: f64 = 10.0;
/// The allocation error a re-allocated swarm may keep, at least (one robot of ten).
pub const SETTLE_TOLERANCE: f64 = 0.1;

/// What a run's figures depend on besides its files: the instants re-allocation is
/// measured from, and whether the run avoided collisions (for the declustering figures).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Moments {
    /// The first trash event's time.
    pub trash_event_s: Option<f64>,
    /// When agents were killed.
    pub kill_s: Option<f64>,
    pub safety: bool,
}

/// The figures of one run. Rates are per minute of simulated time.
#[derive(Debug, Clone, PartialEq)]
pub struct RunMetrics {
    pub robots: u32,
    pub collected: u64,
    /// Collected over all the trash the run had (initial and added).
    pub collected_share: f64,
    pub collection_per_min: f64,
    /// Mean allocation error over the recorded ticks.
    pub allocation_error: f64,
    /// Allocation error averaged over the last quarter of the run.
    pub allocation_error_end: f64,
    /// Entries into the other patch (the world's count), per robot per minute.
    pub patch_switches_per_robot_min: f64,
    /// Sign changes of z between consecutive recorded opinions, per robot per minute.
    pub opinion_switches_per_robot_min: f64,
    pub wasted_travel_m: f64,
    /// Mean over the robots whose opinion changed sign of the first time it did; none if
    /// no robot's did.
    pub first_switch_s: Option<f64>,
    /// The share of the robots whose opinion changed sign at least once.
    pub switched_share: f64,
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
pub const COLUMNS: [&str; 16] = [
    "robots",
    "collected",
    "collected_share",
    "collection_per_min",
    "allocation_error",
    "allocation_error_end",
    "patch_switches_per_robot_min",
    "opinion_switches_per_robot_min",
    "wasted_travel_m",
    "first_switch_s",
    "switched_share",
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
        vec![
            self.robots.to_string(),
            self.collected.to_string(),
            self.collected_share.to_string(),
            self.collection_per_min.to_string(),
            opt(self
                .allocation_error
                .is_finite()
                .then_some(self.allocation_error)),
            opt(self
                .allocation_error_end
                .is_finite()
                .then_some(self.allocation_error_end)),
            self.patch_switches_per_robot_min.to_string(),
            self.opinion_switches_per_robot_min.to_string(),
            self.wasted_travel_m.to_string(),
            opt(self.first_switch_s),
            self.switched_share.to_string(),
            opt(self.realloc_after_event_s),
            opt(self.realloc_after_kill_s),
            opt(self.dispersal_s),
            opt(self.held_back_vs_switch),
            self.robot_minutes.to_string(),
        ]
    }
}

/// One recorded tick: the allocation error there, if defined.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Frame {
    t_s: f64,
    error: Option<f64>,
    tolerance: f64,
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
    let minutes = summary.sim_time_s / 60.0;
    let per_robot_min = |count: f64| {
        if minutes > 0.0 {
            count / f64::from(robots) / minutes
        } else {
            0.0
        }
    };
    let all_trash = summary.trash_initial_total + summary.trash_added_total;
    let frames = frames(trajectories, trash);
    let errors: Vec<(f64, f64)> = frames
        .iter()
        .filter_map(|f| f.error.map(|e| (f.t_s, e)))
        .collect();
    let mean = |xs: &[(f64, f64)]| {
        if xs.is_empty() {
            f64::NAN
        } else {
            xs.iter().map(|x| x.1).sum::<f64>() / xs.len() as f64
        }
    };
    let firsts = first_switches(trajectories);
    let end_from = 0.75 * summary.sim_time_s;
    let late: Vec<_> = errors.iter().copied().filter(|e| e.0 >= end_from).collect();
    let (dispersal_s, held_back_vs_switch) = if moments.safety {
        declustering::run_stats(trajectories).map_or((None, None), |s| {
            (s.dispersal_s, s.spearman_held_back_vs_switch)
        })
    } else {
        (None, None)
    };
    RunMetrics {
        robots: summary.agents,
        collected: summary.trash_collected_total,
        collected_share: if all_trash > 0 {
            summary.trash_collected_total as f64 / all_trash as f64
        } else {
            0.0
        },
        collection_per_min: if minutes > 0.0 {
            summary.trash_collected_total as f64 / minutes
        } else {
            0.0
        },
        allocation_error: mean(&errors),
        allocation_error_end: mean(&late),
        patch_switches_per_robot_min: per_robot_min(summary.switches_total as f64),
        opinion_switches_per_robot_min: per_robot_min(opinion_switches(trajectories) as f64),
        wasted_travel_m: wasted_travel(trajectories) / f64::from(robots),
        first_switch_s: (!firsts.is_empty())
            .then(|| firsts.iter().sum::<f64>() / firsts.len() as f64),
        switched_share: firsts.len() as f64 / f64::from(robots),
        realloc_after_event_s: moments
            .trash_event_s
            .and_then(|t0| settle_time(&frames, t0, summary.sim_time_s)),
        realloc_after_kill_s: moments
            .kill_s
            .and_then(|t0| settle_time(&frames, t0, summary.sim_time_s)),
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

/// The recorded ticks with their allocation errors.
fn frames(trajectories: &[TrajectoryRow], trash: &[Piece]) -> Vec<Frame> {
    let mut frames = Vec::new();
    let mut rows = trajectories;
    while let Some(first) = rows.first() {
        let n = rows.iter().take_while(|r| r.tick == first.tick).count();
        let (tick, rest) = rows.split_at(n);
        rows = rest;
        let opinions: Vec<f64> = tick
            .iter()
            .filter(|r| r.alive)
            .filter_map(|r| r.opinion.map(|o| o.z))
            .collect();
        let live = opinions.len();
        let t_s = first.t_s;
        let lying = |patch| {
            trash
                .iter()
                .filter(|p| p.patch == patch && lies_at(p, t_s))
                .count()
        };
        let (r1, r2) = (lying(PatchId::One), lying(PatchId::Two));
        let error = (live > 0 && r1 + r2 > 0).then(|| {
            let n1 = opinions.iter().filter(|z| **z > 0.0).count();
            (n1 as f64 / live as f64 - r1 as f64 / (r1 + r2) as f64).abs()
        });
        frames.push(Frame {
            t_s,
            error,
            tolerance: SETTLE_TOLERANCE.max(1.0 / live.max(1) as f64),
        });
    }
    frames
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

/// Distance covered between consecutive recorded ticks at both of which the robot was
/// in neither patch, over all robots.
fn wasted_travel(trajectories: &[TrajectoryRow]) -> f64 {
    let mut last: std::collections::HashMap<u32, &TrajectoryRow> = std::collections::HashMap::new();
    let mut total = 0.0;
    for r in trajectories {
        if let Some(prev) = last.insert(r.agent, r) {
            if prev.patch.is_none() && r.patch.is_none() {
                total += (r.x - prev.x).hypot(r.y - prev.y);
            }
        }
    }
    total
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
        let f = frames(&rows, &trash);
        let errors: Vec<_> = f.iter().map(|f| f.error.expect("defined")).collect();
        assert_eq!(errors, [0.25, 0.25, 0.25, 0.0]);
        let m = measure(&summary(4, 4.0), &rows, &trash, Moments::default());
        assert_eq!(m.allocation_error, 0.75 / 4.0);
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
        let errors: Vec<_> = frames(&rows, &trash).iter().map(|f| f.error).collect();
        assert_eq!(errors, [Some(1.0), Some(0.5), None]);
    }

    #[test]
    fn re_allocation_is_the_start_of_the_first_window_that_stays_within_tolerance() {
        let frame = |t_s: f64, e: f64| Frame {
            t_s,
            error: Some(e),
            tolerance: 0.1,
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
        assert_eq!(wasted_travel(&rows), 0.5);
        // Its opinion changed sign once on the way (z follows x here), at t = 4.
        assert_eq!(opinion_switches(&rows), 1);
        assert_eq!(first_switches(&rows), [4.0]);
    }
}
