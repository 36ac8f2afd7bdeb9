//! `nodswarm bench realtime`: the largest swarm a realtime run keeps on time on this
//! machine. Lockstep runs as fast as its slowest agent; a real robot runs at a fixed rate,
//! and `run --realtime` ticks at it whatever the agents do. For each process layout
//! (`single`: one agent per process, `k100`: 100 per process) and each rate (`--hz`, the
//! scenario's dt_s = 1 / Hz), a search over the swarm size N: each probe is a real `run
//! --realtime` of N agents (`launch::swarm`: the default scenario grown at its own density,
//! the world's checkpoint on, as a user runs it) of `--seconds` of ticks after the join,
//! which is not counted. A probe passes (`passes`) when at most 0.1 % of its ticks were
//! late (the world's own measure, `realtime.json`: a tick is on time when the world took
//! its commands at most a quarter of dt_s after its schedule), no live agent's command was
//! missed (summary.json's `missed_commands`: a robot's latest command more than 5 ticks
//! old) and no agent died (`deaths`), and the run finished. The search (`Search`) starts at
//! `--from`, doubles N while the probes pass (up to `--max-agents`), then bisects between
//! the largest passing and the smallest failing N until they are within 10 % of the
//! passing one (at least 1 agent). Prints each probe as it ends, then a table of the N
//! found with that probe's figures and CPU by class of process (`resources.json`), and
//! writes `bench.json` and `realtime.png`/`realtime.svg` (every probe's p99 lateness
//! against its size) in `--out`.

use std::path::PathBuf;

use anyhow::{bail, Result};
use clap::Parser;
use serde::Serialize;

use super::scale::Machine;
use crate::cli::bench::{Layout, RealtimeBenchArgs};
use crate::cli::{Cli, Command};
use crate::config::RunConfig;
use crate::launch::{self, Measured, PerClass};
use crate::realtime_report::RealtimeReport;
use nodswarm_lab::plots::{self, Curve};
use nodswarm_lab::UsageError;

/// The search bisects until the smallest failing N is within this percentage of the
/// largest passing one (and at least one agent above it).
const RESOLUTION_PERCENT: u32 = 10;

/// At most one late tick per this many ticks passes: 0.1 %.
const TICKS_PER_LATE_TICK: u64 = 1000;

impl Layout {
    /// `single`, `k100`.
    fn label(self) -> &'static str {
        match self {
            Layout::Single => "single",
            Layout::K100 => "k100",
        }
    }

    fn agents_per_process(self) -> u32 {
        match self {
            Layout::Single => 1,
            Layout::K100 => 100,
        }
    }
}

/// The rates, layouts and bounds to search, checked.
#[derive(Debug)]
struct Plan {
    hz: Vec<u32>,
    layouts: Vec<Layout>,
    from: u32,
    max_agents: u32,
    seconds: f64,
    out: PathBuf,
    /// `out`, its old results (with `--replace`) to be removed first.
    out_claim: nodswarm_lab::folder::Claim,
}

impl Plan {
    fn from_args(a: &RealtimeBenchArgs) -> Result<Self> {
        let (out, out_claim) = super::claim_out(a.out.as_deref(), "realtime", a.replace)?;
        let (hz, from, max_agents, seconds) = if a.quick {
            (vec![10], 1, 8, 3.0)
        } else {
            (a.hz.clone(), a.from, a.max_agents, a.seconds)
        };
        let plan = Self {
            hz,
            layouts: a.layouts.clone(),
            from,
            max_agents,
            seconds,
            out,
            out_claim,
        };
        plan.check()?;
        Ok(plan)
    }

    /// Every flag within its bounds, each refusal naming its flag.
    fn check(&self) -> Result<()> {
        let max = nodswarm_world_core::scenario::MAX_ROBOTS;
        if self.hz.is_empty() || self.hz.iter().any(|hz| !(1..=100).contains(hz)) {
            return Err(UsageError("--hz: 1 to 100 each".into()).into());
        }
        if self.layouts.is_empty() {
            return Err(UsageError("--layouts: name single, k100 or both".into()).into());
        }
        if !(1..=max).contains(&self.max_agents) {
            return Err(UsageError(format!("--max-agents: 1 to {max}")).into());
        }
        if !(1..=self.max_agents).contains(&self.from) {
            return Err(UsageError(format!(
                "--from {}: 1 to --max-agents ({})",
                self.from, self.max_agents
            ))
            .into());
        }
        let slowest = f64::from(*self.hz.iter().min().unwrap_or(&1));
        if !(self.seconds.is_finite() && self.seconds * slowest >= 10.0 && self.seconds <= 3600.0) {
            return Err(UsageError(format!(
                "--seconds {}: at most 3600, and at least 10 ticks at the slowest --hz",
                self.seconds
            ))
            .into());
        }
        Ok(())
    }

    /// Ticks of every probe at `hz`.
    fn ticks(&self, hz: u32) -> u64 {
        (self.seconds * f64::from(hz)).round() as u64
    }
}

/// The search for the largest passing swarm size in `from..=max`: `from` first, then
/// doubling while the probes pass, then bisecting between the largest passing and the
/// smallest failing size until they are within `RESOLUTION_PERCENT` of the passing one
/// (at least one agent apart). If `from` fails the bisection runs below it, down to 1.
/// It assumes a pass at N means a pass below N; a noisy probe that breaks this ends the
/// search at the largest size that passed.
#[derive(Debug, Clone, PartialEq)]
struct Search {
    from: u32,
    max: u32,
    /// The largest size that passed (0: none yet).
    passed: u32,
    /// The smallest size that failed.
    failed: Option<u32>,
    probed: bool,
}

impl Search {
    fn new(from: u32, max: u32) -> Self {
        Self {
            from,
            max,
            passed: 0,
            failed: None,
            probed: false,
        }
    }

    /// The resolution at the largest passing size: 10 % of it, at least 1 agent.
    fn step(&self) -> u32 {
        (self.passed * RESOLUTION_PERCENT / 100).max(1)
    }

    /// The next size to probe, or `None` when the search is over.
    fn next(&self) -> Option<u32> {
        if !self.probed {
            return Some(self.from);
        }
        match self.failed {
            None => (self.passed < self.max).then(|| self.passed.saturating_mul(2).min(self.max)),
            Some(failed) => {
                let gap = failed.saturating_sub(self.passed);
                (gap > self.step()).then(|| self.passed + gap / 2)
            }
        }
    }

    /// The probe of `n` passed or failed.
    fn record(&mut self, n: u32, passed: bool) {
        self.probed = true;
        if passed {
            self.passed = self.passed.max(n);
        } else {
            self.failed = Some(self.failed.map_or(n, |f| f.min(n)));
        }
    }
}

/// The rule a probe passes by: it ticked, at most 0.1 % of its ticks were late, no
/// command was missed and no agent died.
fn passes(ticks: u64, late_ticks: u64, missed_commands: u64, deaths: usize) -> bool {
    ticks > 0 && late_ticks * TICKS_PER_LATE_TICK <= ticks && missed_commands == 0 && deaths == 0
}

/// One realtime run of the search.
#[derive(Debug, Clone, Serialize)]
struct Probe {
    agents: u32,
    passed: bool,
    /// Whether the run reached its last tick.
    finished: bool,
    /// The realtime ticks the world stepped, and those not on time (`realtime.json`).
    ticks: u64,
    late_ticks: u64,
    lateness_p50_ms: Option<f64>,
    lateness_p99_ms: Option<f64>,
    lateness_max_ms: Option<f64>,
    missed_commands: u64,
    deaths: usize,
    /// CPU seconds per wall-clock second in the steady window, by class of process.
    cpu_cores: Option<PerClass>,
    /// Why the run failed, if it did not end with its files.
    error: Option<String>,
}

impl Probe {
    /// A run that ended with an error: failed.
    fn failed(agents: u32, error: &anyhow::Error) -> Self {
        Self {
            agents,
            passed: false,
            finished: false,
            ticks: 0,
            late_ticks: 0,
            lateness_p50_ms: None,
            lateness_p99_ms: None,
            lateness_max_ms: None,
            missed_commands: 0,
            deaths: 0,
            cpu_cores: None,
            error: Some(format!("{error:#}")),
        }
    }

    /// A run that ended: its summary, what the launcher measured, and the world's report.
    fn of(
        agents: u32,
        summary: &nodswarm_monitor_core::Summary,
        m: &Measured,
        report: &RealtimeReport,
    ) -> Self {
        let deaths = summary.deaths.len();
        let missed = summary.missed_commands;
        Self {
            agents,
            passed: summary.finished && passes(report.ticks, report.late_ticks, missed, deaths),
            finished: summary.finished,
            ticks: report.ticks,
            late_ticks: report.late_ticks,
            lateness_p50_ms: Some(report.lateness_p50_ms),
            lateness_p99_ms: Some(report.lateness_p99_ms),
            lateness_max_ms: Some(report.lateness_max_ms),
            missed_commands: missed,
            deaths,
            cpu_cores: m
                .window
                .as_ref()
                .filter(|w| w.wall_s > 0.0)
                .map(|w| w.cpu_s.scaled(1.0 / w.wall_s)),
            error: None,
        }
    }
}

/// One row of the table: a layout at a rate, the largest size that passed, and every
/// probe of its search.
#[derive(Debug, Clone, Serialize)]
struct Row {
    layout: &'static str,
    agents_per_process: u32,
    hz: u32,
    /// The largest swarm size that passed (0: none did).
    agents: u32,
    /// Whether it is `--max-agents`: the capacity is at least that.
    at_max_agents: bool,
    /// The smallest size that failed, if one did.
    smallest_failing: Option<u32>,
    /// The probe at `agents` (none if none passed).
    found: Option<Probe>,
    /// Every probe, in the order run.
    probes: Vec<Probe>,
}

/// How the search was run, for the record.
#[derive(Debug, Serialize)]
struct Method {
    rule: String,
    on_time_fraction: f64,
    seconds: f64,
    from: u32,
    max_agents: u32,
    growth: u32,
    resolution_percent: u32,
}

#[derive(Debug, Serialize)]
struct Bench {
    machine: Machine,
    method: Method,
    rows: Vec<Row>,
}

pub(crate) async fn realtime(a: &RealtimeBenchArgs) -> Result<()> {
    let plan = Plan::from_args(a)?;
    plan.out_claim.prepare()?;
    let machine = Machine::here();
    println!(
        "{} cores ({}), zenoh {}, {}",
        machine.cores, machine.model, machine.zenoh, machine.date
    );
    println!(
        "each probe: {} s of realtime ticks after the join; passes with at most 0.1 % late \
         ticks (taken more than {:.0} % of dt_s after schedule), no missed command, no death",
        plan.seconds,
        100.0 * nodswarm_world_bus::shell::ON_TIME_FRACTION
    );
    let mut rows = Vec::new();
    for &layout in &plan.layouts {
        for &hz in &plan.hz {
            rows.push(capacity(&plan, layout, hz).await?);
        }
    }
    println!();
    print_table(&rows);
    let plotted = plot(&plan, &rows)?;
    let bench = Bench {
        machine,
        method: method(&plan),
        rows,
    };
    let path = plan.out.join("bench.json");
    std::fs::write(&path, serde_json::to_vec_pretty(&bench)?)
        .map_err(|e| anyhow::anyhow!("writing {}: {e}", path.display()))?;
    if plotted {
        println!("wrote {} and realtime.png", path.display());
    } else {
        println!("wrote {} (no plot: no probes of two sizes)", path.display());
    }
    Ok(())
}

fn method(plan: &Plan) -> Method {
    Method {
        rule: "late_ticks <= 0.1 % of ticks, missed_commands == 0, deaths == 0, finished".into(),
        on_time_fraction: nodswarm_world_bus::shell::ON_TIME_FRACTION,
        seconds: plan.seconds,
        from: plan.from,
        max_agents: plan.max_agents,
        growth: 2,
        resolution_percent: RESOLUTION_PERCENT,
    }
}

/// The search of one layout at one rate, each probe printed as it ends.
async fn capacity(plan: &Plan, layout: Layout, hz: u32) -> Result<Row> {
    let mut search = Search::new(plan.from, plan.max_agents);
    let mut probes = Vec::new();
    while let Some(n) = search.next() {
        let probe = probe(plan, layout, hz, n).await?;
        print_probe(layout, hz, &probe);
        search.record(n, probe.passed);
        probes.push(probe);
    }
    let found = probes
        .iter()
        .find(|p| p.passed && p.agents == search.passed)
        .cloned();
    Ok(Row {
        layout: layout.label(),
        agents_per_process: layout.agents_per_process(),
        hz,
        agents: search.passed,
        at_max_agents: search.passed == plan.max_agents,
        smallest_failing: search.failed,
        found,
        probes,
    })
}

/// One probe: a realtime run of `n` agents. A run that fails is a failed probe (its error
/// kept), unless a signal stopped it: then the bench stops.
async fn probe(plan: &Plan, layout: Layout, hz: u32, n: u32) -> Result<Probe> {
    let cfg = run_config(plan, layout, hz, n)?;
    let ran = launch::swarm(&cfg).await;
    if crate::roles::stop_signal().is_some() {
        bail!(
            "stopped by a signal during the probe of {n} agents ({} at {hz} Hz)",
            layout.label()
        );
    }
    let ended = ran.and_then(|(summary, m)| {
        let report = RealtimeReport::read(&cfg.out)?;
        Ok(Probe::of(n, &summary, &m, &report))
    });
    Ok(ended.unwrap_or_else(|e| Probe::failed(n, &e)))
}

/// The launcher's configuration of one probe, as `nodswarm run --realtime` would parse
/// it: the default scenario grown at its own density (`--keep-density`), ticks of 1 / `hz`
/// seconds for the plan's seconds, no progress bar.
fn run_config(plan: &Plan, layout: Layout, hz: u32, n: u32) -> Result<RunConfig> {
    let dir = plan
        .out
        .join("runs")
        .join(format!("{}-{hz}hz-{n}", layout.label()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut line: Vec<String> = ["nodswarm", "run", "--quiet", "--keep-density", "--realtime"]
        .map(String::from)
        .into();
    line.extend(["--agents".into(), n.to_string()]);
    line.extend(["--out".into(), dir.display().to_string()]);
    line.extend([
        "--agents-per-process".into(),
        layout.agents_per_process().to_string(),
    ]);
    let Command::Run(args) = Cli::try_parse_from(&line)?.command else {
        unreachable!("a run line parses as a run");
    };
    let mut cfg = RunConfig::from_args(args)?;
    cfg.scenario.dt_s = 1.0 / f64::from(hz);
    cfg.scenario = cfg
        .scenario
        .clone()
        .with_duration(plan.ticks(hz) as f64 * cfg.scenario.dt_s);
    cfg.scenario
        .validate()
        .map_err(|e| UsageError(format!("--hz {hz}: {e}")))?;
    Ok(cfg)
}

fn print_probe(layout: Layout, hz: u32, p: &Probe) {
    let verdict = if p.passed { "pass" } else { "FAIL" };
    let ms = |v: Option<f64>| v.map_or("-".into(), |x| format!("{x:.2}"));
    println!(
        "probe {:<6} {hz:>3} Hz {:>6} agents: {verdict}  ticks {}, late {}, p99 lateness {} ms, \
         max {} ms, missed {}, deaths {}{}",
        layout.label(),
        p.agents,
        p.ticks,
        p.late_ticks,
        ms(p.lateness_p99_ms),
        ms(p.lateness_max_ms),
        p.missed_commands,
        p.deaths,
        p.error
            .as_ref()
            .map_or(String::new(), |e| format!(", error: {e}"))
    );
}

/// The table's columns, in order.
const COLUMNS: [&str; 10] = [
    "layout",
    "Hz",
    "N found",
    "first fail",
    "ticks",
    "late ticks",
    "p99 lateness ms",
    "missed commands",
    "deaths",
    "CPU cores w/m/a/l",
];

fn print_table(rows: &[Row]) {
    println!(
        "{:<7} {:>4} {:>8} {:>10} {:>7} {:>10} {:>15} {:>15} {:>6} {:>23}",
        COLUMNS[0],
        COLUMNS[1],
        COLUMNS[2],
        COLUMNS[3],
        COLUMNS[4],
        COLUMNS[5],
        COLUMNS[6],
        COLUMNS[7],
        COLUMNS[8],
        COLUMNS[9]
    );
    for r in rows {
        let found = match (r.agents, r.at_max_agents) {
            (0, _) => "none".to_owned(),
            (n, true) => format!(">={n}"),
            (n, false) => n.to_string(),
        };
        let p = r.found.as_ref();
        let count = |f: fn(&Probe) -> u64| p.map_or("-".into(), |p| f(p).to_string());
        let cpu = p.and_then(|p| p.cpu_cores).map_or("-".into(), |c| {
            format!(
                "{:.2}/{:.2}/{:.2}/{:.2}",
                c.world, c.monitor, c.agents, c.launcher
            )
        });
        println!(
            "{:<7} {:>4} {:>8} {:>10} {:>7} {:>10} {:>15} {:>15} {:>6} {:>23}",
            r.layout,
            r.hz,
            found,
            r.smallest_failing.map_or("-".into(), |n| n.to_string()),
            count(|p| p.ticks),
            count(|p| p.late_ticks),
            p.and_then(|p| p.lateness_p99_ms)
                .map_or("-".into(), |x| format!("{x:.2}")),
            count(|p| p.missed_commands),
            count(|p| p.deaths as u64),
            cpu
        );
    }
}

/// Every probe's p99 lateness against its swarm size (log10), one curve per layout and
/// rate: how the lateness grows towards the edge. `false` (and no plot) when no curve
/// has two sizes.
fn plot(plan: &Plan, rows: &[Row]) -> Result<bool> {
    let labels: Vec<String> = rows
        .iter()
        .map(|r| format!("{} {} Hz", r.layout, r.hz))
        .collect();
    let curves: Vec<Curve<'_>> = rows
        .iter()
        .zip(&labels)
        .map(|(r, label)| {
            let mut points: Vec<(f64, f64)> = r
                .probes
                .iter()
                .filter_map(|p| Some((f64::from(p.agents).log10(), p.lateness_p99_ms?)))
                .collect();
            points.sort_by(|a, b| a.0.total_cmp(&b.0));
            Curve { label, points }
        })
        .collect();
    let spread = curves
        .iter()
        .any(|c| c.points.windows(2).any(|w| w[0].0 < w[1].0));
    if !spread {
        return Ok(false);
    }
    plots::lines(
        &plan.out,
        "realtime",
        "p99 tick lateness of run --realtime against the swarm size",
        ("log10 agents", "p99 lateness ms"),
        &curves,
        &[],
    )?;
    Ok(true)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(flags: &[&str]) -> RealtimeBenchArgs {
        let mut line = vec!["nodswarm", "bench", "realtime"];
        line.extend(flags);
        let Command::Bench(crate::cli::bench::BenchCommand::Realtime(a)) =
            Cli::try_parse_from(line).expect("parses").command
        else {
            panic!("not bench realtime");
        };
        a
    }

    /// Runs the search against `passes_at`, returning the sizes probed and the size found.
    fn search(from: u32, max: u32, passes_at: impl Fn(u32) -> bool) -> (Vec<u32>, Search) {
        let mut s = Search::new(from, max);
        let mut probed = Vec::new();
        while let Some(n) = s.next() {
            assert!(probed.len() < 64, "the search does not end: {probed:?}");
            probed.push(n);
            s.record(n, passes_at(n));
        }
        (probed, s)
    }

    #[test]
    fn the_search_doubles_until_a_failure_then_bisects_to_ten_percent() {
        // Passes up to 37. Doubling from 1: 1 .. 32 pass, 64 fails. Bisection between
        // 32 and 64 (step 10 % of 32 = 3): 48 fails, 40 fails, 36 passes (step 3 at 36),
        // 38 fails; 38 - 36 = 2 <= 3: found 36, within 10 % of 37.
        let (probed, s) = search(1, 1000, |n| n <= 37);
        assert_eq!(probed, [1, 2, 4, 8, 16, 32, 64, 48, 40, 36, 38]);
        assert_eq!((s.passed, s.failed), (36, Some(38)));
    }

    #[test]
    fn a_failing_first_size_is_bisected_below_it_and_nothing_passing_finds_zero() {
        // Passes up to 3, from 10: 10 fails, 5 fails, 2 passes (step 1), 3 passes, 4
        // fails; 4 - 3 = 1: found 3 exactly.
        let (probed, s) = search(10, 100, |n| n <= 3);
        assert_eq!(probed, [10, 5, 2, 3, 4]);
        assert_eq!((s.passed, s.failed), (3, Some(4)));
        // Nothing passes: 1 fails, and nothing is below it.
        let (probed, s) = search(1, 100, |_| false);
        assert_eq!((probed, s.passed), (vec![1], 0));
    }

    #[test]
    fn a_search_that_passes_at_the_most_agents_stops_there() {
        // 1, 2, 4, 8 pass; 8 is --max-agents.
        let (probed, s) = search(1, 8, |_| true);
        assert_eq!((probed, s.passed, s.failed), (vec![1, 2, 4, 8], 8, None));
        // Doubling is capped at the most: 6, 12 -> 20.
        let (probed, _) = search(6, 20, |_| true);
        assert_eq!(probed, [6, 12, 20]);
    }

    #[test]
    fn for_every_capacity_the_search_finds_it_to_its_resolution_and_never_above() {
        for capacity in 0..=300u32 {
            let (probed, s) = search(10, 250, |n| n <= capacity);
            assert!(s.passed <= capacity, "{capacity}: found {}", s.passed);
            if capacity >= 250 {
                assert_eq!(s.passed, 250, "{capacity}");
            } else {
                // Within 10 % of the size found, at least one agent: below one step.
                let step = (s.passed / 10).max(1);
                assert!(capacity - s.passed < step, "{capacity}: found {}", s.passed);
                // And a size above the capacity failed: the search saw the edge.
                assert!(s.failed.is_some_and(|f| f > capacity), "{capacity}");
            }
            // Every size is probed once at most.
            let mut unique = probed.clone();
            unique.sort_unstable();
            unique.dedup();
            assert_eq!(unique.len(), probed.len(), "{capacity}: {probed:?}");
        }
    }

    #[test]
    fn a_probe_passes_with_at_most_one_late_tick_in_a_thousand_no_miss_and_no_death() {
        assert!(passes(200, 0, 0, 0));
        // 1 late tick in 200 is 0.5 %: fails; in 1 000 it is 0.1 %: passes; 2 fail.
        assert!(!passes(200, 1, 0, 0));
        assert!(passes(1000, 1, 0, 0));
        assert!(!passes(1000, 2, 0, 0));
        assert!(!passes(200, 0, 1, 0), "a missed command");
        assert!(!passes(200, 0, 0, 1), "a death");
        assert!(!passes(0, 0, 0, 0), "no tick");
    }

    #[test]
    fn the_quick_plan_is_ten_hertz_up_to_eight_agents_and_bad_flags_name_themselves() {
        let plan = Plan::from_args(&args(&["--quick", "--out", "o"])).expect("valid");
        assert_eq!(
            (plan.hz.as_slice(), plan.from, plan.max_agents),
            (&[10][..], 1, 8)
        );
        assert_eq!(plan.layouts, [Layout::Single, Layout::K100]);
        // 3 s at 10 Hz.
        assert_eq!(plan.ticks(10), 30);
        let refused = |flags: &[&str]| {
            Plan::from_args(&args(flags))
                .expect_err("refused")
                .to_string()
        };
        assert!(refused(&["--hz", "0"]).starts_with("--hz"));
        assert!(refused(&["--from", "20", "--max-agents", "10"]).starts_with("--from 20"));
        assert!(refused(&["--max-agents", "0"]).starts_with("--max-agents"));
        // 0.5 s at 10 Hz is 5 ticks.
        assert!(refused(&["--seconds", "0.5", "--hz", "10"]).starts_with("--seconds"));
    }

    #[test]
    fn a_probe_is_a_realtime_run_at_the_rate_for_the_seconds_in_its_layout() {
        let tmp = tempfile::tempdir().expect("temp dir");
        let out = tmp.path().display().to_string();
        let plan = Plan::from_args(&args(&["--seconds", "20", "--out", &out])).expect("valid");
        let cfg = run_config(&plan, Layout::K100, 30, 250).expect("valid");
        assert!(cfg.clock.realtime && cfg.quiet);
        // 20 s at 30 Hz: 600 ticks of 1/30 s.
        assert_eq!(
            (cfg.scenario.robots.count, cfg.scenario.ticks()),
            (250, 600)
        );
        assert!((cfg.scenario.dt_s - 1.0 / 30.0).abs() < 1e-12);
        // 250 agents, 100 per process: 3 processes.
        assert_eq!(cfg.agent_hosts().len(), 3);
        assert!(cfg.out.ends_with("runs/k100-30hz-250"));
        let single = run_config(&plan, Layout::Single, 10, 4).expect("valid");
        assert_eq!(
            (single.agent_hosts().len(), single.scenario.ticks()),
            (4, 200)
        );
    }
}
