//! `nodswarm sweep`: a small grid of policies and seeds, split into shards and merged,
//! resumed after being cut short, and checked against the distributed swarm.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

use statrs::distribution::{ContinuousCDF, StudentsT};

use crate::harness::*;

const LIMIT: Duration = Duration::from_secs(600);

/// A spec of 4 policies x 2 seeds in two cases (the second kills a quarter of the robots
/// at 20 s): 16 runs of 8 robots for 60 s.
fn spec(dir: &Path) -> PathBuf {
    let path = dir.join("small.toml");
    std::fs::write(
        &path,
        r#"
seeds = [1, 2]
[set]
duration_s = 60.0
"robots.count" = 8
[grid]
"model.policy" = ["nod", "threshold", "fixed", "random"]
[[case]]
name = "plain"
[[case]]
name = "killed"
set = { "sweep.kill_share" = 0.25, "sweep.kill_at_s" = 20.0 }
"#,
    )
    .expect("write the spec");
    path
}

fn sweep(args: &[&str], dir: &Path, name: &str) -> Finished {
    let mut cmd = nodswarm();
    cmd.arg("sweep").args(args);
    let child = spawn_logged(cmd, dir, name);
    finish(child, dir, name, LIMIT)
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[test]
fn a_sweep_split_in_three_shards_merges_into_the_unsharded_sweep() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let spec = spec(d);
    let whole = d.join("whole");
    let r = sweep(&[s(&spec), "--out", s(&whole), "--jobs", "2"], d, "whole");
    assert!(r.status.success(), "{}", r.stderr);
    let rows = csv_rows(&whole.join("runs.csv"));
    assert_eq!(rows.len(), 16);
    // Numbered case by case, policy by policy, seed by seed.
    for (i, row) in rows.iter().enumerate() {
        assert_eq!(row["run"], i.to_string());
        assert_eq!(row["case"], if i < 8 { "plain" } else { "killed" });
        assert_eq!(row["seed"], ["1", "2"][i % 2]);
        assert_eq!(row["policy"], row["model.policy"]);
    }
    // What the policies do: a fixed swarm never changes patch; the others, starting half
    // in the poor patch, do.
    let switches = |row: &std::collections::BTreeMap<String, String>| -> f64 {
        row["patch_switches_per_robot_min"]
            .parse()
            .expect("a number")
    };
    // (A random robot at NOD's rate, a few switches a run, seldom gets as far as the other
    // patch before it turns again: its opinion switches are what it shows.)
    let flips = |row: &std::collections::BTreeMap<String, String>| -> f64 {
        row["opinion_switches_per_robot_min"]
            .parse()
            .expect("a number")
    };
    assert!(
        rows.iter()
            .filter(|r| r["policy"] == "random")
            .map(flips)
            .sum::<f64>()
            > 0.0
    );
    for policy in ["nod", "threshold"] {
        assert!(
            rows.iter()
                .filter(|r| r["policy"] == policy)
                .map(switches)
                .sum::<f64>()
                > 0.0,
            "{policy} never switched"
        );
    }
    for row in &rows {
        if row["policy"] == "fixed" {
            assert_eq!(switches(row), 0.0, "{row:?}");
        }
        // Trash collected is never more than there was.
        let share: f64 = row["collected_share"].parse().expect("a number");
        assert!((0.0..=1.0).contains(&share));
        // Re-allocation is measured from the kill only where there is one.
        if row["case"] == "plain" {
            assert!(row["realloc_after_kill_s"].is_empty());
        }
    }
    assert!(rows
        .iter()
        .any(|r| r["case"] == "killed" && !r["realloc_after_kill_s"].is_empty()));
    // The random policy switches at the rate NOD's twin run of the same seed measured.
    for seed in ["1", "2"] {
        let random = rows
            .iter()
            .find(|r| r["policy"] == "random" && r["seed"] == seed && r["case"] == "plain")
            .expect("a random run");
        let rate: f64 = random["random_rate_per_s"].parse().expect("a rate");
        let nod = rows
            .iter()
            .find(|r| r["policy"] == "nod" && r["seed"] == seed && r["case"] == "plain")
            .expect("a nod run");
        let nod_per_min: f64 = nod["opinion_switches_per_robot_min"]
            .parse()
            .expect("a number");
        // NOD's own switches, counted exactly by the agents, and those seen every
        // telemetry tick agree unless a robot flipped twice within a quarter second.
        assert!(
            rate > 0.0 && (rate * 60.0 - nod_per_min).abs() <= 0.1 * nod_per_min.max(0.1),
            "random rate {rate}/s against NOD's {nod_per_min}/min"
        );
    }

    let parts: Vec<PathBuf> = (0..3).map(|i| d.join(format!("part{i}"))).collect();
    for (i, part) in parts.iter().enumerate() {
        let shard = format!("{i}/3");
        let r = sweep(
            &[s(&spec), "--out", s(part), "--shard", &shard, "--jobs", "1"],
            d,
            &format!("part{i}"),
        );
        assert!(r.status.success(), "{}", r.stderr);
        let n = csv_rows(&part.join("runs.csv")).len();
        assert_eq!(n, [6, 5, 5][i], "part {i}");
    }
    let merged = d.join("merged");
    let r = sweep(
        &[
            "--merge",
            s(&parts[0]),
            s(&parts[1]),
            s(&parts[2]),
            "--out",
            s(&merged),
            "--report",
        ],
        d,
        "merge",
    );
    assert!(r.status.success(), "{}", r.stderr);
    assert_eq!(
        read(&merged.join("runs.csv")),
        read(&whole.join("runs.csv"))
    );
    // A part missing, or one given twice, is refused, naming the runs.
    let r = sweep(
        &[
            "--merge",
            s(&parts[0]),
            s(&parts[2]),
            "--out",
            s(&d.join("gap")),
        ],
        d,
        "gap",
    );
    assert!(!r.status.success());
    assert!(
        r.stderr
            .contains("5 of 16 runs are in no part (runs 1, 4, 7, 10, 13)"),
        "{}",
        r.stderr
    );
    let r = sweep(
        &[
            "--merge",
            s(&parts[0]),
            s(&parts[1]),
            s(&parts[1]),
            s(&parts[2]),
            "--out",
            s(&d.join("double")),
        ],
        d,
        "double",
    );
    assert!(!r.status.success());
    assert!(r.stderr.contains("run 1 is in both"), "{}", r.stderr);

    // The report: a table per case, one row per policy with all its seeds, NOD set
    // against each baseline, and the plots it names.
    let report = read(&merged.join("report.md"));
    for case in ["## plain", "## killed"] {
        assert!(report.contains(case), "{report}");
    }
    // A fixed swarm's switches: 0 in every run, so 0 with an empty interval.
    assert!(
        report
            .lines()
            .any(|l| l.starts_with("| fixed | 2 |") && l.contains("| 0 [0, 0] |")),
        "{report}"
    );
    for baseline in ["threshold", "fixed", "random"] {
        assert_eq!(
            report
                .lines()
                .filter(|l| l.starts_with(&format!("| {baseline} |")))
                .count(),
            4,
            "{report}"
        );
    }
    for png in [
        "report-collection_per_min.png",
        "report-allocation_error.png",
    ] {
        assert!(report.contains(png), "{report}");
        assert!(std::fs::metadata(merged.join(png)).expect(png).len() > 1000);
    }
    // Its figures: each mean, interval and verdict is the one recomputed here from
    // runs.csv by the textbook formulas.
    assert_report_figures(&report, &csv_rows(&merged.join("runs.csv")));
}

#[test]
fn a_sweep_cut_short_resumes_with_the_runs_it_had_finished() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let spec = spec(d);
    let out = d.join("out");
    let r = sweep(&[s(&spec), "--out", s(&out), "--jobs", "2"], d, "first");
    assert!(r.status.success(), "{}", r.stderr);
    let full = read(&out.join("runs.csv"));
    // Cut the table to its header and first five rows, the fifth marked so that a run
    // done again would show, then half a row, as a kill in mid-write leaves it.
    let lines: Vec<&str> = full.lines().collect();
    let cells: Vec<&str> = lines[5].split(',').collect();
    let wasted = lines[0]
        .split(',')
        .position(|c| c == "wasted_travel_m")
        .expect("a wasted_travel_m column");
    let mut edited: Vec<String> = cells.iter().map(|c| c.to_string()).collect();
    edited[wasted] = "12345".into();
    let mut cut = lines[..5].join("\n") + "\n" + &edited.join(",") + "\n";
    cut.push_str(&lines[6][..lines[6].len() / 2]);
    std::fs::write(out.join("runs.csv"), cut).expect("cut the table");
    let r = sweep(&[s(&spec), "--out", s(&out), "--jobs", "2"], d, "again");
    assert!(r.status.success(), "{}", r.stderr);
    assert!(
        r.stderr.contains("16 runs, 5 done, 11 to run"),
        "{}",
        r.stderr
    );
    let resumed = read(&out.join("runs.csv"));
    // The marked run was not done again; every other row is what the first sweep wrote.
    assert!(resumed.lines().nth(5).expect("row 5").contains(",12345,"));
    let differing: Vec<usize> = resumed
        .lines()
        .zip(full.lines())
        .enumerate()
        .filter(|(_, (a, b))| a != b)
        .map(|(i, _)| i)
        .collect();
    assert_eq!(differing, [5]);
    assert_eq!(resumed.lines().count(), full.lines().count());
    // Another sweep into the same folder is refused.
    let other = d.join("other.toml");
    std::fs::write(
        &other,
        read(&spec).replace("seeds = [1, 2]", "seeds = [1, 3]"),
    )
    .expect("write");
    let r = sweep(&[s(&other), "--out", s(&out)], d, "other");
    assert!(!r.status.success());
    assert!(r.stderr.contains("another sweep"), "{}", r.stderr);
}

#[test]
fn the_distributed_swarm_gives_the_figures_of_the_reference_run() {
    // Two points of the grid, run as processes over Zenoh and measured from their files:
    // the same figures as the sweep's rows for the same scenario and seed.
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let spec = d.join("two.toml");
    std::fs::write(
        &spec,
        "seeds = [3]\n[set]\nduration_s = 20.0\n\"robots.count\" = 6\n[grid]\n\"model.policy\" = [\"nod\", \"threshold\"]\n",
    )
    .expect("write");
    let out = d.join("sweep");
    let r = sweep(&[s(&spec), "--out", s(&out), "--jobs", "2"], d, "sweep");
    assert!(r.status.success(), "{}", r.stderr);
    let rows = csv_rows(&out.join("runs.csv"));
    let default = std::fs::read_to_string(repo().join("deploy/scenarios/default.toml"))
        .expect("default scenario");
    for row in &rows {
        let policy = &row["policy"];
        let scenario = d.join(format!("{policy}.toml"));
        let mut text = default
            .replace("duration_s = 120.0", "duration_s = 20.0")
            .replace("count = 12 ", "count = 6 ")
            .replace("[model]\n", &format!("[model]\npolicy = \"{policy}\"\n"));
        // The default's trash event at 60 s is after this run's end, which a scenario
        // file may not have; the sweep's `duration_s` leaves it out the same way.
        let event = text
            .find("[[trash.events]]")
            .expect("the default's trash event");
        let end = event + text[event..].find("\n\n").expect("a blank line after it");
        text.replace_range(event..end, "");
        assert!(
            text.contains("count = 6 ") && text.contains("policy ="),
            "the default scenario changed shape"
        );
        std::fs::write(&scenario, text).expect("write");
        let run = d.join(format!("run-{policy}"));
        let mut args = vec![
            "--scenario",
            s(&scenario),
            "--seed",
            "3",
            "--trajectory-every",
            "5",
        ];
        args.extend(PATIENT);
        let r = run_swarm(&args, &run, LIMIT);
        assert!(r.status.success(), "{}\n{}", r.stdout, r.stderr);
        let m = sweep(&["--measure", s(&run)], d, &format!("measure-{policy}"));
        assert!(m.status.success(), "{}", m.stderr);
        let mut lines = m.stdout.lines();
        let header: Vec<&str> = lines.next().expect("header").split(',').collect();
        let values: Vec<&str> = lines.next().expect("values").split(',').collect();
        for (h, v) in header.iter().zip(&values) {
            assert_eq!(&row[*h], v, "{policy}: {h}");
        }
        assert!(row["collected"].parse::<u64>().expect("a count") > 0);
    }
}

type CsvRow = BTreeMap<String, String>;

/// Every figure the report may show: its table heading, its column, whether higher
/// (Some(true)) or lower (Some(false)) is better, and whether it is a time of something
/// that may not happen (a "happened" share is compared beside it). The report's own
/// list is checked against this one: a heading not here fails the test.
const FIGURES: [(&str, &str, Option<bool>, bool); 16] = [
    ("pieces collected per minute", "collection_per_min", Some(true), false),
    ("allocation error by position, mean over the run", "allocation_error", Some(false), false),
    ("allocation error by position, last quarter", "allocation_error_end", Some(false), false),
    ("allocation error counted by opinion", "allocation_error_opinion", Some(false), false),
    ("intake regret", "intake_regret", Some(false), false),
    ("intake regret after the trash event", "intake_regret_after_event", Some(false), false),
    ("pieces collected per metre", "pieces_per_m", Some(true), false),
    ("event pieces collected within 30 s", "event_collected_30s", Some(true), false),
    ("event pieces collected within 60 s", "event_collected_60s", Some(true), false),
    ("first arrival at the trash event (s)", "event_first_arrival_s", Some(false), true),
    ("patch switches per robot per minute", "patch_switches_per_robot_min", None, false),
    ("travel between the patches per robot (m)", "wasted_travel_m", Some(false), false),
    ("a robot's first opinion switch (s)", "first_switch_s", None, true),
    ("re-allocation after the trash event (s)", "realloc_after_event_s", Some(false), true),
    ("re-allocation after the kill (s)", "realloc_after_kill_s", Some(false), true),
    ("dispersal of the start cluster (s)", "dispersal_s", Some(false), false),
];

/// The figure of a report heading.
fn figure(heading: &str) -> (&'static str, Option<bool>, bool) {
    let (_, column, higher, settling) = FIGURES
        .iter()
        .find(|f| f.0 == heading)
        .unwrap_or_else(|| panic!("the report shows a figure this test does not know: {heading:?}"));
    (column, *higher, *settling)
}

/// The 97.5 % quantile of Student's t.
fn t975(df: f64) -> f64 {
    StudentsT::new(0.0, 1.0, df)
        .expect("a t distribution")
        .inverse_cdf(0.975)
}

/// The two-sided p of a t statistic at `df` degrees of freedom.
fn t_p(t: f64, df: f64) -> f64 {
    2.0 * (1.0 - StudentsT::new(0.0, 1.0, df).expect("t").cdf(t.abs()))
}

/// n, mean, sample sd and the 95 % half-width of the mean (0 for one value).
fn estimate(xs: &[f64]) -> (usize, f64, f64, f64) {
    let n = xs.len();
    let mean = xs.iter().sum::<f64>() / n as f64;
    if n < 2 {
        return (n, mean, 0.0, 0.0);
    }
    let sd = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt();
    (n, mean, sd, t975((n - 1) as f64) * sd / (n as f64).sqrt())
}

/// McNemar's exact two-sided p for b and c discordant pairs: 2 P(X <= min(b, c)) for
/// X ~ Bin(b + c, 1/2), at most 1.
fn mcnemar(b: usize, c: usize) -> f64 {
    let n = b + c;
    let choose = |k: usize| (0..k).fold(1.0, |acc, i| acc * (n - i) as f64 / (i + 1) as f64);
    let tail: f64 = (0..=b.min(c)).map(|k| choose(k) / 2f64.powi(n as i32)).sum();
    (2.0 * tail).min(1.0)
}

/// Holm's step-down adjustment of `ps`, in their order.
fn holm(ps: &[f64]) -> Vec<f64> {
    let m = ps.len();
    let mut order: Vec<usize> = (0..m).collect();
    order.sort_by(|a, b| ps[*a].total_cmp(&ps[*b]));
    let mut adjusted = vec![0.0; m];
    let mut floor: f64 = 0.0;
    for (rank, i) in order.into_iter().enumerate() {
        floor = floor.max(((m - rank) as f64 * ps[i]).min(1.0));
        adjusted[i] = floor;
    }
    adjusted
}

/// The report prints four significant digits.
fn close(printed: f64, exact: f64) -> bool {
    printed == exact || (printed - exact).abs() <= 1e-3 * exact.abs() + 1e-6
}

/// "M [L, H]" (with " n = k" or ", k/n" after it): M and the interval, none for "[-]".
fn interval(cell: &str) -> (f64, Option<(f64, f64)>) {
    let num = |t: &str| -> f64 { t.trim().parse().unwrap_or_else(|_| panic!("{cell:?}")) };
    let (m, rest) = cell.split_once(" [").unwrap_or_else(|| panic!("{cell:?}"));
    let (lo_hi, _) = rest.split_once(']').unwrap_or_else(|| panic!("{cell:?}"));
    if lo_hi == "-" {
        return (num(m), None);
    }
    let (lo, hi) = lo_hi.split_once(", ").unwrap_or_else(|| panic!("{cell:?}"));
    (num(m), Some((num(lo), num(hi))))
}

/// The adjusted p a contrast cell prints: "p = 0.123" or "p = < 0.001"; none for a cell
/// without a test.
fn printed_p(cell: &str) -> Option<f64> {
    let rest = cell.split_once("p = ")?.1;
    let p = rest.split(", ").next().expect("a p");
    if p.starts_with("none") {
        None
    } else if p == "< 0.001" {
        Some(0.0)
    } else {
        Some(p.parse().unwrap_or_else(|_| panic!("{cell:?}")))
    }
}

/// A markdown table's rows by their first cell, each with its cells by column heading,
/// and the headings in order.
fn md_table(lines: &[&str]) -> (Vec<String>, BTreeMap<String, BTreeMap<String, String>>) {
    let cells = |l: &str| -> Vec<String> {
        let inner = l.trim().trim_start_matches('|').trim_end_matches('|');
        inner.split(" | ").map(|c| c.trim().to_string()).collect()
    };
    let header = cells(lines[0]);
    let rows = lines[2..]
        .iter()
        .map(|l| {
            let row = cells(l);
            assert_eq!(row.len(), header.len(), "{l}");
            let by: BTreeMap<String, String> = header.iter().cloned().zip(row.clone()).collect();
            (row[0].clone(), by)
        })
        .collect();
    (header, rows)
}

/// What a contrast cell must say, recomputed from the runs: its figures, and the raw p
/// that Holm's adjustment over the group starts from.
struct Expected {
    cell: String,
    raw_p: Option<f64>,
    /// The difference and its direction's meaning, for the verdict.
    diff: f64,
    higher: Option<bool>,
}

/// NOD against `baseline` in `column` of `case`, from the runs by the textbook formulas:
/// paired by seed on the seeds where both have the figure (at least 2), else Welch.
fn expected_value(rows: &[CsvRow], case: &str, baseline: &str, column: &str) -> Option<Expected> {
    let by_seed = |policy: &str| -> BTreeMap<String, Option<f64>> {
        rows.iter()
            .filter(|r| r["case"] == case && r["policy"] == policy)
            .map(|r| (r["seed"].clone(), r[column].parse().ok()))
            .collect()
    };
    let (a, b) = (by_seed("nod"), by_seed(baseline));
    let defined = |m: &BTreeMap<String, Option<f64>>| m.values().flatten().count();
    if defined(&a) == 0 || defined(&b) == 0 {
        return None;
    }
    let diffs: Vec<f64> = a
        .iter()
        .filter_map(|(seed, x)| Some((*x)? - b.get(seed).copied().flatten()?))
        .collect();
    let (cell, raw_p, diff) = if diffs.len() >= 2 {
        let (n, mean, sd, half) = estimate(&diffs);
        let se = sd / (n as f64).sqrt();
        let p = (se > 0.0).then(|| t_p(mean / se, (n - 1) as f64));
        (format!("{mean} [{}, {}], paired, {n} seeds", mean - half, mean + half), p, mean)
    } else {
        let xs: Vec<f64> = a.values().flatten().copied().collect();
        let ys: Vec<f64> = b.values().flatten().copied().collect();
        if xs.len() < 2 || ys.len() < 2 {
            return Some(Expected { cell: "too few runs".into(), raw_p: None, diff: 0.0, higher: None });
        }
        let ((na, ma, sa, _), (nb, mb, sb, _)) = (estimate(&xs), estimate(&ys));
        let (va, vb) = (sa * sa / na as f64, sb * sb / nb as f64);
        let df = (va + vb).powi(2) / (va * va / (na - 1) as f64 + vb * vb / (nb - 1) as f64);
        let se = (va + vb).sqrt();
        let diff = ma - mb;
        let half = if se > 0.0 { t975(df) * se } else { 0.0 };
        let p = (se > 0.0).then(|| t_p(diff / se, df));
        (format!("{diff} [{}, {}], Welch, {na} and {nb} runs", diff - half, diff + half), p, diff)
    };
    Some(Expected { cell, raw_p, diff, higher: None })
}

/// NOD against `baseline` in how often the time in `column` happened, on their seeds,
/// by McNemar's exact test.
fn expected_share(rows: &[CsvRow], case: &str, baseline: &str, column: &str) -> Expected {
    let happened = |policy: &str| -> BTreeMap<String, bool> {
        rows.iter()
            .filter(|r| r["case"] == case && r["policy"] == policy)
            .map(|r| (r["seed"].clone(), !r[column].is_empty()))
            .collect()
    };
    let (a, b) = (happened("nod"), happened(baseline));
    let pairs: Vec<(bool, bool)> = a.iter().filter_map(|(s, x)| Some((*x, *b.get(s)?))).collect();
    let count = |f: fn(&(bool, bool)) -> bool| pairs.iter().filter(|p| f(p)).count();
    let (k_a, k_b) = (count(|p| p.0), count(|p| p.1));
    let p = mcnemar(count(|p| p.0 && !p.1), count(|p| !p.0 && p.1));
    Expected {
        cell: format!("{k_a}/{n} against {k_b}/{n}, McNemar", n = pairs.len()),
        raw_p: Some(p),
        diff: k_a as f64 - k_b as f64,
        higher: None,
    }
}

/// Checks the report's tables, case by case, against the runs of `rows`: each policy's
/// mean and 95 % interval (Student's t over its seeds; a duration's within the range of
/// its values and never below 0), and every cell of NOD against each baseline: the
/// difference paired by seed with its t interval, the Holm-adjusted p recomputed over the
/// whole table, and the verdict that adjusted p gives.
fn assert_report_figures(report: &str, rows: &[CsvRow]) {
    let sections: Vec<&str> = report.split("\n## ").skip(1).collect();
    let mut checked = 0;
    for case in ["plain", "killed"] {
        let section = sections
            .iter()
            .find(|s| s.starts_with(&format!("{case}\n")))
            .unwrap_or_else(|| panic!("no section {case}: {report}"));
        let lines: Vec<&str> = section.lines().collect();
        let mut tables = lines
            .split(|l| !l.starts_with('|'))
            .filter(|t| !t.is_empty());
        let (headings, estimates) = md_table(tables.next().expect("the policies' table"));
        let (contrast_headings, contrasts) = md_table(tables.next().expect("NOD against the baselines"));
        let policies = ["nod", "threshold", "fixed", "random"];
        let values = |policy: &str, column: &str| -> Vec<f64> {
            rows.iter()
                .filter(|r| r["case"] == case && r["policy"] == policy)
                .filter_map(|r| r[column].parse().ok())
                .collect()
        };
        // Every figure some run of the case has is in the table, and none other.
        for (heading, column, _, _) in FIGURES {
            let any = policies.iter().any(|p| !values(p, column).is_empty());
            let has_column = rows[0].contains_key(column);
            assert_eq!(headings.contains(&heading.to_string()), any && has_column, "{case}: {heading}");
        }
        for heading in &headings[2..] {
            let (column, _, settling) = figure(heading);
            for policy in policies {
                let xs = values(policy, column);
                let cell = &estimates[policy][heading];
                if xs.is_empty() {
                    assert!(cell.starts_with('-'), "{case} {policy} {column}: {cell}");
                    continue;
                }
                let (n, mean, _, half) = estimate(&xs);
                let (m, bounds) = interval(cell);
                assert!(close(m, mean), "{case}, {policy}, {column}: {cell} against {mean}");
                match bounds {
                    None => assert_eq!(n, 1, "{case} {policy} {column}: {cell}"),
                    Some((lo, hi)) if column.ends_with("_s") => {
                        // The bootstrap's interval: inside the values' range, about the mean.
                        let (min, max) = xs.iter().fold((f64::MAX, f64::MIN), |(a, b), x| (a.min(*x), b.max(*x)));
                        assert!(lo >= 0.0 && close(lo.max(min), lo) && close(hi.min(max), hi), "{case} {policy} {column}: {cell} for {xs:?}");
                        assert!(lo <= m && m <= hi, "{case} {policy} {column}: {cell}");
                    }
                    Some((lo, hi)) => assert!(
                        close(lo, mean - half) && close(hi, mean + half),
                        "{case}, {policy}, {column}: {cell} against {mean} +- {half}"
                    ),
                }
                let runs = rows.iter().filter(|r| r["case"] == case && r["policy"] == policy).count();
                if settling {
                    assert!(cell.ends_with(&format!(", {n}/{runs}")), "{case} {policy} {column}: {cell}");
                } else {
                    assert_eq!(cell.contains(&format!(" n = {n}")), n < runs, "{case} {policy} {column}: {cell}");
                }
                checked += 1;
            }
        }
        // NOD against each baseline: every cell recomputed, then Holm over the table's
        // p-values in its order (row by row), as the report's family.
        let mut expected: Vec<(String, String, Expected)> = Vec::new();
        for baseline in ["threshold", "fixed", "random"] {
            for heading in &contrast_headings[1..] {
                let (column, higher, share) = match heading.strip_suffix(": happened") {
                    Some(h) => {
                        let (c, higher, _) = figure(h);
                        // Happening is better where a shorter time is.
                        (c, (higher == Some(false)).then_some(true), true)
                    }
                    None => {
                        let (c, higher, _) = figure(heading);
                        (c, higher, false)
                    }
                };
                let e = if share {
                    Some(expected_share(rows, case, baseline, column))
                } else {
                    expected_value(rows, case, baseline, column)
                };
                let cell = &contrasts[baseline][heading];
                match e {
                    None => assert_eq!(cell, "-", "{case} {baseline} {heading}"),
                    Some(e) => expected.push((baseline.to_string(), heading.clone(), Expected { higher, ..e })),
                }
            }
        }
        let raw: Vec<f64> = expected.iter().filter_map(|e| e.2.raw_p).collect();
        let mut adjusted = holm(&raw).into_iter();
        for (baseline, heading, e) in &expected {
            let cell = &contrasts[baseline][heading];
            let what = format!("{case}, NOD against {baseline}, {heading}: {cell}, wants {}", e.cell);
            if e.cell == "too few runs" {
                assert_eq!(cell, "too few runs", "{what}");
                continue;
            }
            match e.cell.split_once(" [") {
                // A share: the counts as written.
                None => assert!(cell.starts_with(&format!("{} p = ", e.cell)), "{what}"),
                // A difference: the same numbers to four digits, then the design.
                Some((want_m, rest)) => {
                    let (want, design) = rest.split_once("], ").expect("an expected interval");
                    let (wl, wh) = want.split_once(", ").expect("bounds");
                    let num = |t: &str| t.parse::<f64>().expect("a number");
                    let (m, bounds) = interval(cell);
                    let (lo, hi) = bounds.unwrap_or_else(|| panic!("{what}: no interval"));
                    assert!(
                        close(m, num(want_m)) && close(lo, num(wl)) && close(hi, num(wh)),
                        "{what}"
                    );
                    assert!(cell.contains(&format!("], {design}, ")), "{what}");
                }
            }
            let p = e.raw_p.map(|_| adjusted.next().expect("an adjusted p"));
            match (p, printed_p(cell)) {
                (None, printed) => assert_eq!(printed, None, "{what}"),
                (Some(p), Some(printed)) => assert!(
                    (p < 0.001 && printed == 0.0) || (p - printed).abs() <= 0.0005 + 1e-9,
                    "{what}: adjusted p {p}"
                ),
                (Some(p), None) => panic!("{what}: no p, wants {p}"),
            }
            let verdict = match (p, e.higher) {
                (None, _) => "no test",
                (Some(p), _) if p >= 0.05 => "no clear difference",
                (Some(_), None) if e.diff > 0.0 => "NOD higher",
                (Some(_), None) => "NOD lower",
                (Some(_), Some(up)) if up == (e.diff > 0.0) => "**NOD better**",
                (Some(_), Some(_)) => "**NOD worse**",
            };
            assert!(cell.ends_with(&format!(", {verdict}")), "{what}: wants {verdict}");
            checked += 1;
        }
    }
    assert!(checked >= 40, "only {checked} figures checked");
}

/// Re-allocation after `t0` by the definition of docs/experiments.md, recomputed from a
/// run's tables: at each recorded tick the allocation error by position, the total
/// variation distance 1/2 (|w1 / n - r1 / r| + |w2 / n - r2 / r| + w0 / n) between the
/// live robots' split over patch 1, patch 2 and between them (the `patch` column) and
/// the trash's (r pieces lying in the world, placed by then and not yet picked, r_i of
/// them in patch i), and the time from t0 to the first tick at or after it from which
/// the error stays within max(0.1, 1 / n) for 10 s, the 10 s ending within the run.
fn realloc_after(run: &Path, t0: f64) -> Option<f64> {
    let trash: Vec<(String, f64, Option<f64>)> = csv_rows(&run.join("trash.csv"))
        .iter()
        .map(|r| {
            (
                r["patch"].clone(),
                r["placed_t_s"].parse().expect("placed_t_s"),
                r["picked_t_s"].parse().ok(),
            )
        })
        .collect();
    let mut frames: Vec<(f64, Option<f64>, f64)> = Vec::new();
    let rows = csv_rows(&run.join("trajectories.csv"));
    for tick in rows.chunk_by(|a, b| a["tick"] == b["tick"]) {
        let t: f64 = tick[0]["t_s"].parse().expect("t_s");
        let live: Vec<&str> = tick
            .iter()
            .filter(|r| r["alive"] == "true")
            .map(|r| r["patch"].as_str())
            .collect();
        let lying = |patch: &str| {
            trash
                .iter()
                .filter(|(p, placed, picked)| {
                    p == patch && *placed <= t && picked.is_none_or(|x| x > t)
                })
                .count() as f64
        };
        let (r1, r2) = (lying("1"), lying("2"));
        let n = live.len() as f64;
        let w = |patch: &str| live.iter().filter(|p| **p == patch).count() as f64;
        let (w1, w2) = (w("1"), w("2"));
        let error = (n > 0.0 && r1 + r2 > 0.0).then(|| {
            let r = r1 + r2;
            0.5 * ((w1 / n - r1 / r).abs() + (w2 / n - r2 / r).abs() + (n - w1 - w2) / n)
        });
        frames.push((t, error, (1.0 / n.max(1.0)).max(0.1)));
    }
    let end: f64 = summary(run)["sim_time_s"].as_f64().expect("sim_time_s");
    let after: Vec<_> = frames.iter().filter(|f| f.0 >= t0).collect();
    after.iter().enumerate().find_map(|(i, start)| {
        let holds = after[i..]
            .iter()
            .take_while(|f| f.0 < start.0 + 10.0)
            .all(|f| f.1.is_none_or(|e| e <= f.2));
        (holds && start.1.is_some() && start.0 + 10.0 <= end + 1e-9).then_some(start.0 - t0)
    })
}

#[test]
fn a_run_with_agents_killed_is_measured_from_its_kill() {
    // The distributed swarm with two agents killed by its chaos plan: --measure takes the
    // kill from the run's events.csv (the fault the world logged), and its re-allocation
    // time is the one recomputed here from the run's own tables. --kill-at names another.
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let default = std::fs::read_to_string(repo().join("deploy/scenarios/default.toml"))
        .expect("default scenario");
    let text = default
        .replace("duration_s = 120.0", "duration_s = 60.0")
        .replace("count = 12 ", "count = 8 ");
    assert!(
        text.contains("count = 8 "),
        "the default scenario changed shape"
    );
    let scenario = d.join("killed.toml");
    std::fs::write(&scenario, text).expect("write");
    let run = d.join("run");
    let mut args = vec![
        "--scenario",
        s(&scenario),
        "--seed",
        "1",
        "--trajectory-every",
        "5",
        "--chaos",
        "kill 2 agents at 20 s",
    ];
    args.extend(PATIENT);
    let r = run_swarm(&args, &run, LIMIT);
    assert!(r.status.success(), "{}\n{}", r.stdout, r.stderr);
    let faults: Vec<CsvRow> = csv_rows(&run.join("events.csv"))
        .into_iter()
        .filter(|e| e["event"] == "fault")
        .collect();
    assert_eq!(faults.len(), 1, "{faults:?}");
    assert!(
        faults[0]["detail"].starts_with("kill 2 agents"),
        "{faults:?}"
    );
    let t0: f64 = faults[0]["t_s"].parse().expect("t_s");
    // The launcher kills at t >= 20 s and reports it at once; the world logs the report
    // when it reads it, a few ticks later on a loaded machine. 20 s of slack for that
    // still leaves the 10 s a re-allocation needs before the end.
    assert!((20.0..40.0).contains(&t0), "the kill logged at {t0} s");
    let measured = |extra: &[&str], name: &str| -> CsvRow {
        let mut a = vec!["--measure", s(&run)];
        a.extend(extra);
        let m = sweep(&a, d, name);
        assert!(m.status.success(), "{}", m.stderr);
        let mut lines = m.stdout.lines();
        let header = lines.next().expect("header").split(',');
        header
            .zip(lines.next().expect("values").split(','))
            .map(|(h, v)| (h.to_string(), v.to_string()))
            .collect()
    };
    // Seed 1 re-allocates 27.5 s into the run, wherever from 20 s to 22 s the kill falls
    // (measured by moving it): a launcher late by a few ticks changes t0, not the test.
    let expected = realloc_after(&run, t0).expect("the swarm re-allocates after the kill");
    let row = measured(&[], "measure");
    let got: f64 = row["realloc_after_kill_s"]
        .parse()
        .unwrap_or_else(|_| panic!("{row:?}"));
    assert!((got - expected).abs() < 1e-9, "{got} against {expected}");
    // From another instant, given by hand: the value from that instant.
    let other = 5.0;
    let row = measured(&["--kill-at", "5"], "measure-at-5");
    let expected = realloc_after(&run, other);
    let got: Option<f64> = row["realloc_after_kill_s"].parse().ok();
    assert_eq!(
        got.map(|g| (g * 1e6).round()),
        expected.map(|e| (e * 1e6).round())
    );
}

#[test]
fn a_refused_spec_value_is_named_as_the_user_wrote_it_with_exit_status_2() {
    // Each refusal names where the key was written, the key, the value and what is
    // allowed, on one line, before any run: never the scenario the sweep built from it.
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    for (i, (text, needle)) in [
        (
            "seeds = 2\n[grid]\n\"model.policy\" = [\"nod\", \"no-such-policy\"]\n",
            "case \"base\" at [model.policy = \"no-such-policy\"]: grid key \"model.policy\": \
             value \"no-such-policy\" is not one of nod, threshold, response-threshold, fixed, \
             random",
        ),
        (
            "seeds = 1\n[[case]]\nname = \"slow\"\nset = { \"robots.speed_max_mps\" = \"fast\" }\n",
            "case \"slow\" set key \"robots.speed_max_mps\": value \"fast\" is refused: invalid \
             type: string \"fast\", expected f64",
        ),
        (
            "seeds = 1\n[set]\n\"model.sigma\" = -0.5\n",
            "set key \"model.sigma\": value -0.5 must be a finite number",
        ),
        (
            "seeds = 1\n[set]\n\"modle.sigma\" = 0.5\n",
            "set key \"modle.sigma\": modle is not a field of the scenario (expected one of \
             `name`,",
        ),
        (
            "seeds = 1\n[grid]\nduration_s = [60.0, 10.0]\n[[case]]\nname = \"killed\"\n\
             set = { \"sweep.kill_share\" = 0.25, \"sweep.kill_at_s\" = 20.0 }\n",
            "case \"killed\" at [duration_s = 10.0]: case \"killed\" set key \
             \"sweep.kill_at_s\": value 20.0 must be before the end of the run (duration_s = \
             10 s)",
        ),
    ]
    .into_iter()
    .enumerate()
    {
        let spec = d.join(format!("bad{i}.toml"));
        std::fs::write(&spec, text).expect("write");
        let out = d.join(format!("out{i}"));
        let r = sweep(&[s(&spec), "--out", s(&out)], d, &format!("bad{i}"));
        assert_eq!(r.status.code(), Some(2), "{text}: {}", r.stderr);
        let expected = format!("sweep spec {}: {needle}", spec.display());
        assert!(
            r.stderr.contains(&expected),
            "{text}:\n{}\nwants\n{expected}",
            r.stderr
        );
        assert!(!r.stderr.contains("TOML parse error"), "{}", r.stderr);
        assert_eq!(r.stderr.trim().lines().count(), 1, "{}", r.stderr);
        assert!(!out.exists(), "a refused sweep wrote {}", out.display());
    }
}

/// `--merge ... --out Q` under the one rule for results folders: Q may not be one of the
/// parts, and a Q holding another sweep is refused and left as it was unless `--replace`,
/// which removes its old tables and pictures; the same sweep merged again is written
/// again.
#[test]
fn a_merge_refuses_a_part_or_another_sweep_as_its_folder_unless_replaced() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let spec = d.join("tiny.toml");
    let tiny = "[set]\nduration_s = 2.0\n\"robots.count\" = 2\n[grid]\n\"model.policy\" = [\"nod\", \"threshold\"]\n";
    std::fs::write(&spec, format!("seeds = [1, 2]\n{tiny}")).expect("write");
    let (p0, p1) = (d.join("p0"), d.join("p1"));
    for (i, part) in [&p0, &p1].into_iter().enumerate() {
        let shard = format!("{i}/2");
        let r = sweep(&[s(&spec), "--out", s(part), "--shard", &shard], d, "part");
        assert!(r.status.success(), "{}", r.stderr);
    }
    let part_rows = read(&p0.join("runs.csv"));
    let r = sweep(
        &["--merge", s(&p0), s(&p1), "--out", s(&p0)],
        d,
        "into-part",
    );
    assert_eq!(r.status.code(), Some(2), "{}", r.stderr);
    assert!(r.stderr.contains("is one of the parts"), "{}", r.stderr);
    assert_eq!(read(&p0.join("runs.csv")), part_rows);
    // Q holds another sweep, and an old picture of its report.
    let q = d.join("q");
    let other = d.join("other.toml");
    std::fs::write(&other, format!("seeds = [3]\n{tiny}")).expect("write");
    let r = sweep(&[s(&other), "--out", s(&q)], d, "other");
    assert!(r.status.success(), "{}", r.stderr);
    std::fs::write(q.join("report-old.png"), "old").expect("write");
    let theirs = read(&q.join("runs.csv"));
    let r = sweep(&["--merge", s(&p0), s(&p1), "--out", s(&q)], d, "over");
    assert_eq!(r.status.code(), Some(2), "{}", r.stderr);
    assert!(
        r.stderr.contains("holds another run's results")
            && r.stderr.contains("of sweep")
            && r.stderr.contains("--replace"),
        "{}",
        r.stderr
    );
    assert_eq!(read(&q.join("runs.csv")), theirs);
    let r = sweep(
        &["--merge", s(&p0), s(&p1), "--out", s(&q), "--replace"],
        d,
        "replaced",
    );
    assert!(r.status.success(), "{}", r.stderr);
    assert!(!q.join("report-old.png").exists(), "an old picture is left");
    assert_eq!(csv_rows(&q.join("runs.csv")).len(), 4);
    let merged = read(&q.join("runs.csv"));
    let r = sweep(&["--merge", s(&p0), s(&p1), "--out", s(&q)], d, "again");
    assert!(r.status.success(), "{}", r.stderr);
    assert_eq!(read(&q.join("runs.csv")), merged);
}
