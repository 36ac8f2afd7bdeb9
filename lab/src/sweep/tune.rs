//! Tuning (`[tune]` in a sweep spec): which setting of each tuned policy wins on the
//! tuning seeds, chosen from the rows of `runs.csv`, and the report's account of it.
//!
//! The rule: at each tuned case and grid point, each setting tried is scored by the mean
//! of the objective over the tuning seeds; the best mean wins (the lowest or the highest,
//! as `direction` says), a tie going to the setting drawn first. On a seed where a
//! setting's objective is undefined (an empty cell: no re-allocation, no switch), that
//! setting counts as the worst there: it takes the worst value any setting had on that
//! seed. A seed on which no setting has the objective is left out for all of them.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use anyhow::{bail, Context, Result};

use crate::sweep::spec::{Direction, Identity, Planned, TuneIdentity};
use crate::sweep::table::{Manifest, Record};

/// The settings tried at one point, ranked.
#[derive(Debug, Clone, PartialEq)]
pub struct Ranking {
    /// The settings' indices (in the order drawn), best first.
    pub order: Vec<usize>,
    /// Each setting's score: its mean over the seeds counted, an undefined value counted
    /// as the worst on its seed; None if no seed counted.
    pub means: Vec<Option<f64>>,
    /// Each setting's number of seeds with its objective defined.
    pub defined: Vec<usize>,
}

/// Ranks the settings by `scores[setting][seed]` (None: undefined there) by the rule of
/// this module.
pub fn rank(scores: &[Vec<Option<f64>>], direction: Direction) -> Ranking {
    let seeds = scores.iter().map(Vec::len).max().unwrap_or(0);
    let worse = |a: f64, b: f64| match direction {
        Direction::Lower => a.max(b),
        Direction::Higher => a.min(b),
    };
    let worst: Vec<Option<f64>> = (0..seeds)
        .map(|s| {
            scores
                .iter()
                .filter_map(|xs| xs.get(s).copied().flatten())
                .reduce(worse)
        })
        .collect();
    let means: Vec<Option<f64>> = scores
        .iter()
        .map(|xs| {
            let counted: Vec<f64> = worst
                .iter()
                .enumerate()
                .filter_map(|(s, w)| w.map(|w| xs.get(s).copied().flatten().unwrap_or(w)))
                .collect();
            (!counted.is_empty()).then(|| counted.iter().sum::<f64>() / counted.len() as f64)
        })
        .collect();
    let mut order: Vec<usize> = (0..scores.len()).collect();
    // A stable sort: equal means keep the order drawn.
    order.sort_by(|&a, &b| match (means[a], means[b]) {
        (Some(x), Some(y)) => match direction {
            Direction::Lower => x.total_cmp(&y),
            Direction::Higher => y.total_cmp(&x),
        },
        _ => std::cmp::Ordering::Equal,
    });
    let defined = scores
        .iter()
        .map(|xs| xs.iter().filter(|x| x.is_some()).count())
        .collect();
    Ranking {
        order,
        means,
        defined,
    }
}

/// A figure's value in a cell: None if empty or not a finite number (undefined).
fn figure(cell: &str) -> Option<f64> {
    cell.parse::<f64>().ok().filter(|x| x.is_finite())
}

/// The objective of tuned point `point`'s tuning runs, by setting then tuning seed, from
/// `rows`; every tuning run must have its row.
fn scores(
    identity: &Identity,
    tune: &TuneIdentity,
    point: usize,
    objective: usize,
    rows: &BTreeMap<usize, Record>,
) -> Result<Vec<Vec<Option<f64>>>> {
    (0..tune.budget)
        .map(|setting| {
            (0..tune.seeds.len())
                .map(|seed| {
                    let run = identity.tuning_run(point, setting, seed);
                    let row = rows.get(&run).with_context(|| {
                        format!("tuning run {run} has no row: the tuning stage is not complete")
                    })?;
                    Ok(row.get(objective).and_then(|c| figure(c)))
                })
                .collect()
        })
        .collect()
}

/// The ranking at each tuned point, from the tuning runs' rows.
fn rankings(
    identity: &Identity,
    columns: &[String],
    rows: &BTreeMap<usize, Record>,
) -> Result<Vec<Ranking>> {
    let Some(tune) = &identity.tune else {
        return Ok(Vec::new());
    };
    let objective = columns
        .iter()
        .position(|c| *c == tune.objective)
        .with_context(|| format!("runs.csv has no column {:?}, the objective", tune.objective))?;
    (0..tune.points.len())
        .map(|p| {
            Ok(rank(
                &scores(identity, tune, p, objective, rows)?,
                tune.direction,
            ))
        })
        .collect()
}

/// Each tuned point's winning setting (its index in the order drawn), from the rows of
/// its tuning runs in `rows` (cells in `columns` order).
pub fn winners(
    identity: &Identity,
    columns: &[String],
    rows: &BTreeMap<usize, Record>,
) -> Result<Vec<usize>> {
    Ok(rankings(identity, columns, rows)?
        .iter()
        .map(|r| r.order.first().copied().unwrap_or(0))
        .collect())
}

/// A held-out row already in `rows` (a resumed sweep) must be of the winner: one of
/// another setting was run with other tuning rows, and is refused.
pub fn check_held_out_rows(
    held_out: &[Planned],
    columns: &[String],
    rows: &BTreeMap<usize, Record>,
) -> Result<()> {
    let tuned = columns
        .iter()
        .position(|c| c == "tuned")
        .context("runs.csv has no column \"tuned\"")?;
    for run in held_out {
        if let Some(row) = rows.get(&run.index) {
            if row.get(tuned) != Some(&run.tuned) {
                bail!(
                    "runs.csv: held-out run {} was run with {:?}, but the tuning runs' rows \
                     choose {:?}: the rows were edited or come from another sweep",
                    run.index,
                    row.get(tuned).map_or("", String::as_str),
                    run.tuned
                );
            }
        }
    }
    Ok(())
}

/// A case and grid point as the report and the plan name it.
fn point_name(case: &str, point: &[String], grid_keys: &[String]) -> String {
    let values: Vec<String> = grid_keys
        .iter()
        .zip(point)
        .map(|(k, v)| format!("{k} = {v}"))
        .collect();
    if values.is_empty() {
        format!("case {case}")
    } else {
        format!("case {case} at [{}]", values.join(", "))
    }
}

/// `--plan`'s lines for the tuning and held-out stages.
pub fn plan_text(identity: &Identity, tune: &TuneIdentity, grid_keys: &[String]) -> String {
    let mut text = String::new();
    let first = identity.tuning_run(0, 0, 0);
    let held = identity.first_held_out_run();
    let direction = match tune.direction {
        Direction::Lower => "lower",
        Direction::Higher => "higher",
    };
    let _ = writeln!(
        text,
        "  tuning: runs {first} to {}, {} tuned points x {} settings x {} tuning seeds; \
         objective {} ({direction} is better)",
        held.saturating_sub(1),
        tune.points.len(),
        tune.budget,
        tune.seeds.len(),
        tune.objective
    );
    for p in &tune.points {
        let _ = writeln!(
            text,
            "    {} ({}): {}",
            point_name(&p.case, &p.point, grid_keys),
            p.policy,
            p.settings.join("; ")
        );
    }
    let _ = writeln!(
        text,
        "  held-out: runs {held} to {}, each tuned point's winner on the {} held-out seeds \
         (chosen once the tuning runs are done)",
        identity.runs_total().saturating_sub(1),
        identity.seeds.len()
    );
    text
}

/// The report's section on tuning, from a results folder's manifest and rows: per tuned
/// case, grid point and policy, the settings tried with their scores on the tuning seeds,
/// the winner and the runner-up, and the runs spent (or, while a tuning run has no row,
/// that there is no winner yet). None without `[tune]`.
pub fn summary(m: &Manifest, rows: &BTreeMap<usize, Record>) -> Result<Option<String>> {
    let Some(tune) = &m.identity.tune else {
        return Ok(None);
    };
    let ranked = match rankings(&m.identity, &m.columns, rows) {
        Ok(ranked) => ranked,
        // A folder whose sweep stopped in its tuning stage: no winner yet.
        Err(e) => return Ok(Some(format!("## Tuning\n\nNo winners yet: {e:#}.\n"))),
    };
    let better = match tune.direction {
        Direction::Lower => "lower",
        Direction::Higher => "higher",
    };
    let mut md = String::new();
    let _ = writeln!(
        md,
        "## Tuning\n\nObjective `{}` ({better} is better), mean over the {} tuning seeds; on a \
         seed where a setting's objective is undefined it counts as the worst setting's value \
         there. Each tuned policy tried {} settings per case and grid point; the winner ran \
         on the {} held-out seeds, the rows `stage = held-out` compared above.\n",
        tune.objective,
        tune.seeds.len(),
        tune.budget,
        m.identity.seeds.len()
    );
    for (p, r) in tune.points.iter().zip(&ranked) {
        let _ = writeln!(
            md,
            "### {} ({})\n\n| setting | mean on the tuning seeds | seeds defined | rank |\n\
             |---|---|---|---|",
            point_name(&p.case, &p.point, &m.grid_keys),
            p.policy
        );
        for (i, setting) in p.settings.iter().enumerate() {
            let rank = r.order.iter().position(|&j| j == i).map_or(0, |k| k + 1);
            let _ = writeln!(
                md,
                "| `{setting}` | {} | {} of {} | {}{} |",
                shown(r.means[i]),
                r.defined[i],
                tune.seeds.len(),
                rank,
                if rank == 1 { " (winner)" } else { "" }
            );
        }
        let name = |k: usize| {
            r.order.get(k).map_or("none".into(), |&i| {
                format!("`{}` ({})", p.settings[i], shown(r.means[i]))
            })
        };
        let _ = writeln!(
            md,
            "\nWinner {}, runner-up {}; runs spent: {} tuning ({} settings x {} seeds), {} \
             held-out.\n",
            name(0),
            name(1),
            tune.budget * tune.seeds.len(),
            tune.budget,
            tune.seeds.len(),
            m.identity.seeds.len()
        );
    }
    Ok(Some(md))
}

/// A score as the report shows it: four decimals, or "-" if undefined.
fn shown(x: Option<f64>) -> String {
    x.map_or("-".into(), |x| format!("{x:.4}"))
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;
    use crate::folder::{self, Resumes};
    use crate::sweep::spec::{self, Shard};
    use crate::sweep::{table, SweepConfig};

    #[test]
    fn the_best_mean_wins_ties_go_to_the_first_drawn_and_an_undefined_value_is_the_worst() {
        // Means 2, 1.5, 1.5: the second and third tie, the second was drawn first.
        let scores = vec![
            vec![Some(1.0), Some(3.0)],
            vec![Some(2.0), Some(1.0)],
            vec![Some(1.5), Some(1.5)],
        ];
        let r = rank(&scores, Direction::Lower);
        assert_eq!(r.order, [1, 2, 0]);
        assert_eq!(r.means, [Some(2.0), Some(1.5), Some(1.5)]);
        assert_eq!(rank(&scores, Direction::Higher).order, [0, 1, 2]);
        // Setting 0 has no value on seed 1: it counts as the worst there (3.0, setting
        // 2's), so its mean is (0 + 3) / 2 = 1.5, against 2.0 and 2.0.
        let scores = vec![
            vec![Some(0.0), None],
            vec![Some(2.0), Some(2.0)],
            vec![Some(1.0), Some(3.0)],
        ];
        let r = rank(&scores, Direction::Lower);
        assert_eq!(r.means, [Some(1.5), Some(2.0), Some(2.0)]);
        assert_eq!((r.order[0], r.defined[0]), (0, 1));
        // Higher is better: the worst on seed 1 is 2.0, so setting 0 scores 1.0, last.
        let r = rank(&scores, Direction::Higher);
        assert_eq!(r.means[0], Some(1.0));
        assert_eq!(r.order, [1, 2, 0]);
        // A seed on which no setting is defined counts for none.
        let r = rank(
            &[vec![None, Some(4.0)], vec![None, Some(5.0)]],
            Direction::Lower,
        );
        assert_eq!(r.means, [Some(4.0), Some(5.0)]);
    }

    /// Runs the sweep `spec` (its scenario the built-in default) whole into `dir`, with
    /// the report.
    fn sweep_into(spec: &str, dir: &Path) -> spec::Plan {
        let plan = spec::plan(spec, Path::new(".")).expect("plans");
        let cfg = SweepConfig::Run {
            plan: plan.clone(),
            out: folder::claim(dir, "--out", false, Resumes::Same).expect("claims"),
            shard: Shard::WHOLE,
            jobs: 2,
            report: true,
            plan_only: false,
        };
        crate::sweep::run(cfg).expect("sweeps");
        plan
    }

    /// The cells of column `name` of every row, by run number.
    fn column_of(dir: &Path, name: &str) -> BTreeMap<usize, String> {
        let (m, rows) = table::read(dir).expect("reads");
        let c = m.columns.iter().position(|c| c == name).expect(name);
        rows.into_iter().map(|(k, r)| (k, r[c].clone())).collect()
    }

    /// A small, fast case: 4 robots for 20 s.
    const SMALL: &str = "[set]\nduration_s = 20.0\n\"robots.count\" = 4\n";

    #[test]
    fn tuning_picks_the_best_setting_on_the_tuning_seeds_and_runs_the_held_out_seeds_after() {
        let dir = tempfile::tempdir().expect("tempdir");
        // A toy objective (`toy_spec`): the `robots` column is the robots.count tried, so
        // the lowest, 2, must win.
        let plan = sweep_into(&toy_spec(), dir.path());
        // 2 policies x 2 seeds ordinary runs (0-3), 3 settings x 2 tuning seeds (4-9),
        // then 2 held-out seeds (10, 11).
        assert_eq!(plan.runs_total(), 12);
        let tune = plan.identity.tune.as_ref().expect("tune");
        let text = plan_text(&plan.identity, tune, &plan.grid_keys);
        assert!(
            text.contains("tuning: runs 4 to 9, 1 tuned points x 3 settings x 2 tuning seeds"),
            "{text}"
        );
        assert!(text.contains("held-out: runs 10 to 11"), "{text}");
        let (stage, tuned, seed) = (
            column_of(dir.path(), "stage"),
            column_of(dir.path(), "tuned"),
            column_of(dir.path(), "seed"),
        );
        let robots = column_of(dir.path(), "robots");
        assert_eq!(stage.len(), 12);
        for run in 0..4 {
            assert_eq!((stage[&run].as_str(), tuned[&run].as_str()), ("", ""));
        }
        // Tuning rows are on the tuning seeds 1001 and 1002 only.
        for run in 4..10 {
            assert_eq!(stage[&run], "tuning");
            assert!(["1001", "1002"].contains(&seed[&run].as_str()), "{run}");
        }
        // The winner, computed here from the tuning rows: the setting with the lowest
        // mean of `robots` over the tuning seeds.
        let mut means: BTreeMap<String, Vec<f64>> = BTreeMap::new();
        for run in 4..10 {
            let x: f64 = robots[&run].parse().expect("a number");
            means.entry(tuned[&run].clone()).or_default().push(x);
        }
        let best = means
            .iter()
            .min_by(|a, b| {
                let m = |v: &Vec<f64>| v.iter().sum::<f64>() / v.len() as f64;
                m(a.1).total_cmp(&m(b.1))
            })
            .map(|(k, _)| k.clone())
            .expect("settings");
        assert_eq!(best, "robots.count = 2");
        for run in 10..12 {
            assert_eq!(stage[&run], "held-out");
            assert_eq!(tuned[&run], best);
            assert_eq!(robots[&run], "2");
        }
        assert_eq!((seed[&10].as_str(), seed[&11].as_str()), ("1", "2"));
        let report = std::fs::read_to_string(dir.path().join("report.md")).expect("report");
        assert!(report.contains("## Tuning"), "{report}");
        assert!(
            report.contains("Winner `robots.count = 2` (2.0000)"),
            "{report}"
        );
        assert!(report.contains(", tuned (held-out seeds)"), "{report}");
    }
    /// The toy tuning of `fixed` (the fastest runs) by its robot count, on the small case.
    fn toy_spec() -> String {
        format!(
            "seeds = [1, 2]\n{SMALL}[grid]\n\"model.policy\" = [\"fixed\", \"nod\"]\n\
             [tune]\nseeds = 2\nobjective = \"robots\"\ndirection = \"lower\"\nbudget = 3\n\
             [tune.policy.fixed]\n\"robots.count\" = [4, 2, 3]\n"
        )
    }

    #[test]
    fn a_sweep_cut_after_its_tuning_stage_resumes_to_the_same_table() {
        let dir = tempfile::tempdir().expect("tempdir");
        let plan = sweep_into(&toy_spec(), dir.path());
        let runs = dir.path().join(table::RUNS);
        let whole = std::fs::read_to_string(&runs).expect("reads");
        let held = plan.identity.first_held_out_run();
        let run_of = |line: &str| line.split(',').next().and_then(|c| c.parse::<usize>().ok());
        // Cut after stage 1 (no held-out row), and one tuning row lost too.
        let cut: String = whole
            .lines()
            .filter(|l| run_of(l).is_none_or(|r| r < held && r != 5))
            .map(|l| format!("{l}\n"))
            .collect();
        assert_eq!(cut.lines().count(), whole.lines().count() - 3);
        std::fs::write(&runs, &cut).expect("writes");
        sweep_into(&toy_spec(), dir.path());
        assert_eq!(std::fs::read_to_string(&runs).expect("reads"), whole);
        // A held-out row of a setting that did not win is not resumed.
        let edited = whole.replacen(
            ",held-out,robots.count = 2,",
            ",held-out,robots.count = 3,",
            1,
        );
        assert_ne!(edited, whole);
        std::fs::write(&runs, edited).expect("writes");
        let cfg = SweepConfig::Run {
            plan,
            out: folder::claim(dir.path(), "--out", false, Resumes::Same).expect("claims"),
            shard: Shard::WHOLE,
            jobs: 1,
            report: false,
            plan_only: false,
        };
        let err = format!("{:#}", crate::sweep::run(cfg).expect_err("a loser's row"));
        assert!(
            err.contains("held-out run 10 was run with \"robots.count = 3\""),
            "{err}"
        );
    }

    #[test]
    fn a_tuned_sweep_is_not_split_into_parts() {
        let dir = tempfile::tempdir().expect("tempdir");
        let plan = spec::plan(&toy_spec(), Path::new(".")).expect("plans");
        let cfg = SweepConfig::Run {
            plan,
            out: folder::claim(dir.path(), "--out", false, Resumes::Same).expect("claims"),
            shard: Shard { index: 0, count: 2 },
            jobs: 1,
            report: false,
            plan_only: false,
        };
        let err = crate::sweep::run(cfg).expect_err("a part");
        assert!(err.downcast_ref::<crate::input::UsageError>().is_some());
        assert!(err.to_string().contains("held-out runs"), "{err}");
        assert!(!dir.path().join(table::RUNS).exists());
    }
    /// The mean of column `name` over the runs `runs`.
    fn mean_of(dir: &Path, name: &str, runs: impl Iterator<Item = usize>) -> f64 {
        let cells = column_of(dir, name);
        let xs: Vec<f64> = runs
            .map(|r| cells[&r].parse::<f64>().expect("a number"))
            .collect();
        xs.iter().sum::<f64>() / xs.len() as f64
    }

    #[test]
    fn tuned_threshold_wastes_less_travel_than_the_shipped_threshold_on_held_out_seeds() {
        let dir = tempfile::tempdir().expect("tempdir");
        // 6 robots for 60 s (the trash event at 60 s dropped); the ordinary runs (0-3)
        // are threshold at the shipped q_min = 1.5 on the held-out seeds.
        let spec = "seeds = [1, 2, 3, 4]\n[set]\nduration_s = 60.0\n\"robots.count\" = 6\n\
             [grid]\n\"model.policy\" = [\"threshold\"]\n\
             [tune]\nseeds = 3\nobjective = \"wasted_travel_m\"\ndirection = \"lower\"\n\
             budget = 4\n[tune.policy.threshold]\n\"model.q_min\" = [1.0, 1.1, 1.2, 1.5]\n";
        let plan = sweep_into(spec, dir.path());
        let held = plan.identity.first_held_out_run();
        let shipped = mean_of(dir.path(), "wasted_travel_m", 0..4);
        let tuned = mean_of(dir.path(), "wasted_travel_m", held..held + 4);
        // The shipped q_min = 1.5 is among the settings tried, and a lower threshold
        // switches less (q falls below it less often), so less travel between patches:
        // the winner is a lower one, and it travels less on seeds it was not chosen on.
        let winner = &column_of(dir.path(), "tuned")[&held];
        assert_ne!(winner, "model.q_min = 1.5");
        assert!(tuned < shipped, "tuned {tuned} m, shipped {shipped} m");
    }
}
