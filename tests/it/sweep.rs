//! `nodswarm sweep`: a small grid of policies and seeds, split into shards and merged,
//! resumed after being cut short, and checked against the distributed swarm.

use std::path::{Path, PathBuf};
use std::time::Duration;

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
    let default = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("deploy/scenarios/default.toml"),
    )
    .expect("default scenario");
    for row in &rows {
        let policy = &row["policy"];
        let scenario = d.join(format!("{policy}.toml"));
        let text = default
            .replace("duration_s = 120.0", "duration_s = 20.0")
            .replace("count = 12 ", "count = 6 ")
            .replace("[model]\n", &format!("[model]\npolicy = \"{policy}\"\n"));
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
