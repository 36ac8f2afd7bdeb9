//! The run's report: plots (arena snapshots with robots, trash and trajectories; z, x and
//! b against time for chosen robots; agents per patch against time) and `report.md`, made
//! from the run's typed tables: straight from the aggregator in `sim`, read back from the
//! files after `run`, so that both report the same way. It computes nothing the tables
//! and the summary do not hold, except the declustering figures (`declustering`).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};
use nodswarm_monitor_core::aggregate::{Allocation, Piece, Sample};
use nodswarm_monitor_core::{Summary, Tables, TrajectoryRow};
use nodswarm_world_core::Scenario;
use plotters::coord::Shift;
use plotters::prelude::*;

use crate::declustering::{
    run_stats, RunStats, MAX_NEIGHBOURS, NEIGHBOUR_RADIUS_M, SLOWED_WINDOW_S,
};
use crate::plots::{legend, plot_err, save_both, thinned, MAX_LINE_POINTS};

/// The most pieces an arena snapshot draws (evenly, one in k, the caption says k): more
/// dots than that fill the patches' pixels and only make the SVG huge.
const MAX_ARENA_PIECES: usize = 20_000;
/// The most trajectory points an arena snapshot draws, shared by the robots (at least
/// two per robot: where it started and where it is).
const MAX_ARENA_PATH_POINTS: usize = 100_000;

/// Each robot's trajectory rows, by robot id.
type ByRobot<'a> = BTreeMap<usize, Vec<&'a TrajectoryRow>>;

const PALETTE: [RGBColor; 8] = [
    RGBColor(214, 39, 40),
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];

fn color(id: usize) -> RGBColor {
    PALETTE[id % PALETTE.len()]
}

/// Writes the plots and `report.md` into `out`, from the files a run (whose monitor was
/// another process) left there.
pub fn write(out: &Path, scenario: &Scenario, summary: &Summary) -> Result<()> {
    let tables = nodswarm_monitor_files::read_tables(out)?;
    write_from_tables(out, scenario, summary, &tables)
}

/// Writes the plots and `report.md` into `out`, from the run's tables.
pub fn write_from_tables(
    out: &Path,
    scenario: &Scenario,
    summary: &Summary,
    tables: &Tables,
) -> Result<()> {
    let traj = by_robot(&tables.trajectories);
    let images = draw_plots(out, scenario, summary, tables, &traj)?;
    let md = markdown(scenario, summary, tables, &images);
    std::fs::write(out.join("report.md"), md).context("writing report.md")?;
    Ok(())
}

fn by_robot(rows: &[TrajectoryRow]) -> ByRobot<'_> {
    let mut traj = ByRobot::new();
    for r in rows {
        traj.entry(r.agent as usize).or_default().push(r);
    }
    traj
}

/// The arena snapshots' times: the scenario's, or start, middle and end. Times after the
/// end (a run stopped early) are skipped, and each time is drawn once.
fn snapshot_times(scenario: &Scenario, summary: &Summary) -> Vec<f64> {
    let end = summary.sim_time_s;
    let mut times: Vec<f64> = if scenario.report.snapshot_times_s.is_empty() {
        vec![0.0, end / 2.0, end]
    } else {
        scenario
            .report
            .snapshot_times_s
            .iter()
            .copied()
            .filter(|t| *t <= end + 1e-9)
            .collect()
    };
    let mut seen = std::collections::BTreeSet::new();
    times.retain(|t| seen.insert(time_label(*t)));
    times
}

/// A snapshot's time as its file name and title show it: to the millisecond, without
/// trailing zeros (`3`, `2.2`, `0.125`), so that two times a report draws apart never
/// share a file.
fn time_label(t_s: f64) -> String {
    let ms = format!("{t_s:.3}");
    ms.trim_end_matches('0').trim_end_matches('.').to_owned()
}

/// The robots whose z, x and b are plotted: the scenario's, or the first three.
fn followed_robots(scenario: &Scenario, robots: usize) -> Vec<usize> {
    if scenario.report.robots.is_empty() {
        (0..robots.min(3)).collect()
    } else {
        scenario.report.robots.iter().map(|r| *r as usize).collect()
    }
}

/// Draws every plot; returns (title, file stem) of each, in the report's order.
fn draw_plots(
    out: &Path,
    scenario: &Scenario,
    summary: &Summary,
    tables: &Tables,
    traj: &ByRobot<'_>,
) -> Result<Vec<(String, String)>> {
    let robots = followed_robots(scenario, traj.len());
    let mut images = Vec::new();
    for t in snapshot_times(scenario, summary) {
        let stem = format!("arena-t{}", time_label(t));
        save_both!(out, &stem, (960, 620), |root| draw_arena(
            &root,
            scenario,
            traj,
            &tables.trash,
            t
        ))?;
        images.push((format!("Arena at t = {} s", time_label(t)), stem));
    }
    save_both!(out, "opinions", (960, 820), |root| draw_opinions(
        &root, traj, &robots
    ))?;
    images.push(("z, x and b against time".to_owned(), "opinions".to_owned()));
    save_both!(out, "allocation", (960, 480), |root| draw_allocation(
        &root,
        &tables.timeseries
    ))?;
    images.push((
        "Agents per patch against time".to_owned(),
        "allocation".to_owned(),
    ));
    Ok(images)
}

/// `report.md`: the run, the trash per patch, the counts, safety, declustering (with
/// the filter on), then the plots.
fn markdown(
    scenario: &Scenario,
    summary: &Summary,
    tables: &Tables,
    images: &[(String, String)],
) -> String {
    let mut md = String::new();
    let _ = writeln!(md, "# nodswarm run: {}\n", scenario.name);
    let _ = writeln!(
        md,
        "Seed {}, {} robots, {:.1} s simulated in {} ticks of {} s ({}).\n",
        scenario.seed,
        summary.agents,
        summary.sim_time_s,
        summary.ticks,
        scenario.dt_s,
        run_end(summary)
    );
    write_patches(&mut md, summary);
    let _ = writeln!(
        md,
        "\nPatch switches: {}. Deaths: {}. Missed commands: {}.\n",
        summary.switches_total,
        summary.deaths.len(),
        summary.missed_commands
    );
    let _ = writeln!(
        md,
        "Safety: collision avoidance {}; closest pair {}; {} ticks with a pair closer than {} m; {} infeasible filter solves.\n",
        if scenario.safety.enabled { "on" } else { "off" },
        summary
            .min_pair_distance_m
            .map_or("never within range".to_owned(), |d| format!("{d:.4} m")),
        summary.safety_violations,
        scenario.safety.safety_radius_m,
        summary.infeasible_solves
    );
    if scenario.safety.enabled {
        if let Some(s) = run_stats(&tables.trajectories) {
            write_declustering(&mut md, &s);
        }
    }
    for (title, stem) in images {
        let _ = writeln!(md, "## {title}\n\n![{title}]({stem}.png)\n");
    }
    let _ = writeln!(
        md,
        "Files: `summary.json`, `timeseries.csv`, `trajectories.csv`, `agents.csv`, `trash.csv`, `events.csv`; every plot also as SVG."
    );
    md
}

/// How the run ended, in words: finished, interrupted at its tick, or not finished.
pub fn run_end(summary: &Summary) -> String {
    match (summary.finished, summary.interrupted_at_tick) {
        (true, _) => "finished".to_owned(),
        (false, Some(tick)) => format!("NOT finished: interrupted at tick {tick}"),
        (false, None) => "NOT finished".to_owned(),
    }
}

fn write_patches(md: &mut String, summary: &Summary) {
    let _ = writeln!(
        md,
        "| patch | agents at end | initial | added | collected | remaining |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|");
    for p in &summary.patches {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} |",
            p.id, p.agents_at_end, p.initial, p.added, p.collected, p.remaining
        );
    }
}

/// The run's Fig. 1 figures; `experiment declustering` gives them over many seeds.
fn write_declustering(md: &mut String, s: &RunStats) {
    let _ = writeln!(
        md,
        "Declustering: the cluster {} (no robot with more than {MAX_NEIGHBOURS} others within {NEIGHBOUR_RADIUS_M} m). \
         The robot held back most by the filter in the first {SLOWED_WINDOW_S} s is robot {} ({:.3} m held back); it {}, and {} of the other {} robots switched later or never.\n",
        s.dispersal_s
            .map_or("never dispersed".to_owned(), |t| format!("dispersed at {t:.1} s")),
        s.most_slowed,
        s.most_slowed_held_back_m,
        s.first_switch_s[s.most_slowed]
            .map_or("never switched opinion".to_owned(), |t| format!("switched opinion at {t:.1} s")),
        s.switched_later,
        s.first_switch_s.len() - 1,
    );
}

fn draw_arena<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    s: &Scenario,
    traj: &ByRobot<'_>,
    pieces: &[Piece],
    t: f64,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let (w, h) = (s.arena.half_width_m, s.arena.half_height_m);
    let lying: Vec<&Piece> = pieces
        .iter()
        .filter(|p| p.placed_t_s <= t + 1e-9 && p.picked.is_none_or(|(pt, _)| pt > t + 1e-9))
        .collect();
    let every = lying.len().div_ceil(MAX_ARENA_PIECES).max(1);
    let caption = if every > 1 {
        format!("t = {t:.1} s (one piece in {every} drawn)")
    } else {
        format!("t = {t:.1} s")
    };
    let mut chart = ChartBuilder::on(root)
        .caption(caption, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(35)
        .y_label_area_size(45)
        .build_cartesian_2d(-w..w, -h..h)
        .map_err(plot_err)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .draw()
        .map_err(plot_err)?;
    let g = s.patches;
    for sign in [1.0, -1.0] {
        let (a, b) = (sign * g.inner_x_m, sign * g.outer_x_m);
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(a.min(b), -g.half_height_m), (a.max(b), g.half_height_m)],
                BLACK.stroke_width(2),
            )))
            .map_err(plot_err)?;
    }
    chart
        .draw_series(
            lying
                .iter()
                .step_by(every)
                .map(|p| Circle::new((p.x, p.y), 2, BLACK.filled())),
        )
        .map_err(plot_err)?;
    let per_robot = MAX_ARENA_PATH_POINTS / traj.len().max(1);
    for (&id, points) in traj {
        let c = color(id);
        let path: Vec<(f64, f64)> = points
            .iter()
            .filter(|p| p.t_s <= t + 1e-9)
            .map(|p| (p.x, p.y))
            .collect();
        let path = thinned(&path, per_robot);
        chart
            .draw_series(LineSeries::new(
                path.iter().copied(),
                c.mix(0.5).stroke_width(1),
            ))
            .map_err(plot_err)?;
        if let Some(&last) = path.last() {
            chart
                .draw_series(std::iter::once(Circle::new(last, 6, c.filled())))
                .map_err(plot_err)?;
        }
    }
    Ok(())
}

fn draw_opinions<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    traj: &ByRobot<'_>,
    robots: &[usize],
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let panels = root.split_evenly((3, 1));
    let t_end = traj
        .values()
        .filter_map(|v| v.last())
        .map(|p| p.t_s)
        .fold(0.0f64, f64::max)
        .max(1e-9);
    type Getter = fn(&TrajectoryRow) -> Option<f64>;
    let quantities: [(&str, Getter); 3] = [
        ("z", |p| p.opinion.map(|o| o.z)),
        ("x (m)", |p| Some(p.x)),
        ("b", |p| p.opinion.map(|o| o.b)),
    ];
    for (panel, (name, get)) in panels.iter().zip(quantities) {
        let values: Vec<f64> = robots
            .iter()
            .filter_map(|r| traj.get(r))
            .flatten()
            .filter_map(|p| get(p))
            .collect();
        let lo = values.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let (lo, hi) = if lo.is_finite() && hi > lo {
            let pad = 0.05 * (hi - lo);
            (lo - pad, hi + pad)
        } else {
            (-1.0, 1.0)
        };
        let mut chart = ChartBuilder::on(panel)
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(55)
            .build_cartesian_2d(0.0..t_end, lo..hi)
            .map_err(plot_err)?;
        chart
            .configure_mesh()
            .x_desc("t (s)")
            .y_desc(name)
            .draw()
            .map_err(plot_err)?;
        for &r in robots {
            let Some(points) = traj.get(&r) else { continue };
            let c = color(r);
            let line: Vec<(f64, f64)> = points
                .iter()
                .filter_map(|p| get(p).map(|v| (p.t_s, v)))
                .collect();
            chart
                .draw_series(LineSeries::new(
                    thinned(&line, MAX_LINE_POINTS),
                    c.stroke_width(2),
                ))
                .map_err(plot_err)?
                .label(format!("robot {r}"))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                });
        }
        legend(&mut chart)?;
    }
    Ok(())
}

fn draw_allocation<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    series: &[Sample],
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let t_end = series
        .iter()
        .map(|r| r.t_s)
        .fold(0.0f64, f64::max)
        .max(1e-9);
    let n_max = series
        .iter()
        .map(|r| f64::from(r.allocation.patch1).max(f64::from(r.allocation.patch2)))
        .fold(1.0f64, f64::max);
    let mut chart = ChartBuilder::on(root)
        .caption("agents per patch", ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(35)
        .y_label_area_size(45)
        .build_cartesian_2d(0.0..t_end, 0.0..n_max * 1.1)
        .map_err(plot_err)?;
    chart
        .configure_mesh()
        .x_desc("t (s)")
        .y_desc("agents")
        .draw()
        .map_err(plot_err)?;
    type Count = fn(&Allocation) -> u32;
    let lines: [(Count, &str, RGBColor); 3] = [
        (|a| a.patch1, "patch 1", color(0)),
        (|a| a.patch2, "patch 2", color(1)),
        (|a| a.between, "between", RGBColor(120, 120, 120)),
    ];
    for (count, label, c) in lines {
        let line: Vec<(f64, f64)> = series
            .iter()
            .map(|r| (r.t_s, f64::from(count(&r.allocation))))
            .collect();
        chart
            .draw_series(LineSeries::new(
                thinned(&line, MAX_LINE_POINTS),
                c.stroke_width(2),
            ))
            .map_err(plot_err)?
            .label(label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    legend(&mut chart)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 100 000 pieces lying in the patches: each arena snapshot draws at most
    /// `MAX_ARENA_PIECES` of them, evenly, and says so.
    #[test]
    fn an_arena_snapshot_draws_a_bounded_share_of_many_pieces_and_says_which() {
        let mut s = Scenario::default_scenario();
        s.duration_s = 1.0;
        s.trash.initial = [60_000, 40_000];
        s.trash.events.clear();
        s.validate().expect("valid");
        let (agg, wall, rows) = crate::sim::simulate(&s, 1.0, 5).expect("runs");
        let summary = agg.summary(wall).expect("a summary");
        let tables = Tables {
            timeseries: rows.timeseries,
            trajectories: rows.trajectories,
            trash: agg.pieces().to_vec(),
        };
        assert_eq!(tables.trash.len(), 100_000);
        let dir = tempfile::tempdir().expect("tempdir");
        write_from_tables(dir.path(), &s, &summary, &tables).expect("writes");
        let svg = std::fs::read_to_string(dir.path().join("arena-t0.svg")).expect("svg");
        let circles = svg.matches("<circle").count();
        // The drawn pieces, and one dot per robot.
        let robots = s.robots.count as usize;
        assert!(circles <= MAX_ARENA_PIECES + robots, "{circles} circles");
        // Fewer than 100 000 lie at t = 0 (the first tick's pickups are gone), more
        // than 80 000: one in 5 is drawn.
        assert!(
            circles >= MAX_ARENA_PIECES * 4 / 5,
            "{circles} circles: too few drawn"
        );
        assert!(svg.contains("one piece in 5 drawn"), "no word of the share");
    }
}
