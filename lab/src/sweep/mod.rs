//! `nodswarm sweep`: many runs of the one-process reference (`sim`), a grid of parameter
//! values times seeds, on every core (each run on one thread, deterministic), with a
//! progress bar; one row of figures per run in `runs.csv`, appended as runs finish, so
//! that a sweep cut short resumes where it stopped. `--shard I/N` runs one of N disjoint
//! parts (for a cluster's job array), `--merge` joins the parts, `--report` compares the
//! policies (`report`), `--measure` prints the figures of a run's folder from `run` or
//! `sim` (the same figures, from the same files; re-allocation after a kill from the kill
//! its `events.csv` records, or `--kill-at`).

pub mod metrics;
mod report;
pub mod spec;
pub mod table;
pub mod tune;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc;

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use nodswarm_monitor_core::tables::{EventRow, Row as _};
use nodswarm_monitor_core::Summary;
use nodswarm_monitor_files::MAX_TABLE_BYTES;
use nodswarm_protocol::Policy;
use nodswarm_world_core::Scenario;
use rayon::prelude::*;

use crate::folder::Claim;
use crate::input::UsageError;
use crate::sweep::metrics::{Moments, RunMetrics};
use crate::sweep::spec::{Plan, Planned, Shard, Stage};
use crate::sweep::table::{Manifest, Record};

/// `nodswarm sweep`: what to do, with the spec planned and every flag checked.
#[derive(Debug)]
pub enum SweepConfig {
    /// Run this part of the plan into `out`, then report if asked.
    Run {
        plan: Plan,
        /// The results folder: new, this part of this sweep to resume, or cleared first.
        out: Claim,
        shard: Shard,
        jobs: usize,
        report: bool,
        /// Print the plan only.
        plan_only: bool,
    },
    /// Join the parts' folders into `out`, then report if asked.
    Merge {
        parts: Vec<PathBuf>,
        /// The joined folder: new, this sweep's merge already, or cleared first.
        out: Claim,
        report: bool,
    },
    /// Report on the results already in `out`.
    Report { out: PathBuf },
    /// Print the figures of a finished run's folder; re-allocation from `kill_at_s` if
    /// given (`--kill-at`), else from the kill its events record.
    Measure {
        run_dir: PathBuf,
        kill_at_s: Option<f64>,
    },
}

/// Runs `cfg` to its end.
pub fn run(cfg: SweepConfig) -> Result<()> {
    run_until(cfg, &Remote::default())
}

/// What a front end shares with a sweep it runs on another thread: a flag that stops it,
/// and how far it is.
#[derive(Debug, Default)]
pub struct Remote {
    /// Set to stop the sweep (see `run_until`).
    pub stop: AtomicBool,
    /// Runs of this part with their row in `runs.csv` (those a resumed sweep found
    /// included).
    pub done: AtomicUsize,
    /// Runs in this part, once the sweep has started (0 before).
    pub total: AtomicUsize,
}

/// Runs `cfg` until `remote.stop` is set (from another thread: a front end's Ctrl-C):
/// the runs under way finish and their rows are kept, no other run starts, and the sweep
/// returns an error saying so (the same command resumes it). `remote.done` and
/// `remote.total` follow its runs.
pub fn run_until(cfg: SweepConfig, remote: &Remote) -> Result<()> {
    match cfg {
        SweepConfig::Run {
            plan,
            out,
            shard,
            jobs,
            report,
            plan_only,
        } => {
            if plan_only {
                print_plan(&plan);
                return Ok(());
            }
            if plan.tune.is_some() && shard != Shard::WHOLE {
                return Err(UsageError(format!(
                    "--shard {}/{}: a sweep with [tune] runs whole: its held-out runs take \
                     the setting that won over every tuning run, which no part holds alone",
                    shard.index, shard.count
                ))
                .into());
            }
            out.prepare()?;
            sweep(&plan, out.dir(), shard, jobs, remote)?;
            if report {
                report::write(out.dir())?;
            }
            Ok(())
        }
        SweepConfig::Merge { parts, out, report } => {
            for part in &parts {
                if table::manifest(part).is_ok_and(|m| m.identity.tune.is_some()) {
                    return Err(UsageError(format!(
                        "--merge: {} holds a sweep with [tune], which runs whole (its \
                         held-out runs depend on every tuning run): there are no parts to join",
                        part.display()
                    ))
                    .into());
                }
            }
            // The parts are read and checked before the old results go.
            let (m, n) = table::merge(&parts, out.dir(), || out.prepare())?;
            let out = out.dir();
            println!(
                "merged {n} runs of sweep {} from {} parts into {}",
                m.fingerprint,
                parts.len(),
                out.join(table::RUNS).display()
            );
            if report {
                report::write(out)?;
            }
            Ok(())
        }
        SweepConfig::Report { out } => report::write(&out),
        SweepConfig::Measure { run_dir, kill_at_s } => measure_folder(&run_dir, kill_at_s),
    }
}

/// `--plan`: the runs by case, with their robots and length; then, with `[tune]`, the
/// tuning and held-out stages.
fn print_plan(plan: &Plan) {
    println!("sweep {}: {} runs", plan.fingerprint, plan.runs_total());
    let mut i = 0;
    while let Some(first) = plan.runs.get(i).filter(|r| r.stage == Stage::Ordinary) {
        let n = plan.runs[i..]
            .iter()
            .take_while(|r| r.case == first.case && r.stage == Stage::Ordinary)
            .count();
        let robot_ticks: u64 = plan.runs[i..i + n]
            .iter()
            .map(|r| u64::from(r.scenario.robots.count) * r.scenario.ticks())
            .sum();
        println!(
            "  case {}: runs {} to {}, {} robots for {} s, {:.2e} robot-ticks",
            first.case,
            i,
            i + n - 1,
            first.scenario.robots.count,
            first.scenario.duration_s,
            robot_ticks as f64
        );
        i += n;
    }
    if let Some(t) = &plan.identity.tune {
        print!("{}", tune::plan_text(&plan.identity, t, &plan.grid_keys));
    }
}

/// The columns of `runs.csv`: the run's identity (with `stage` and `tuned` before the
/// seed when the sweep tunes), then its figures.
fn columns(grid_keys: &[String], tuned: bool) -> Vec<String> {
    let mut c: Vec<String> = ["run", "case"].map(String::from).into();
    c.extend(grid_keys.iter().cloned());
    if tuned {
        c.extend(["stage", "tuned"].map(String::from));
    }
    c.extend(["seed", "policy", "random_rate_per_s"].map(String::from));
    c.extend(metrics::COLUMNS.iter().map(|s| s.to_string()));
    c
}

/// Runs the part `shard` of `plan` into `out`, skipping the runs already there. With
/// `[tune]` (whole sweeps only), stage 1 runs the ordinary and tuning runs; the winners
/// are then chosen from the rows in `runs.csv` (so a resumed sweep chooses the same), and
/// stage 2 runs the held-out runs.
fn sweep(plan: &Plan, out: &Path, shard: Shard, jobs: usize, remote: &Remote) -> Result<()> {
    let manifest = Manifest {
        fingerprint: plan.fingerprint.clone(),
        runs_total: plan.runs_total(),
        shard,
        grid_keys: plan.grid_keys.clone(),
        columns: columns(&plan.grid_keys, plan.tune.is_some()),
        identity: plan.identity.clone(),
    };
    let (mut appender, done) = table::open(out, &manifest)?;
    let mine: Vec<&Planned> = plan.runs.iter().filter(|r| shard.holds(r.index)).collect();
    let mine_n = mine.len() + (plan.runs_total() - plan.runs.len());
    let done_n = done.iter().filter(|r| shard.holds(**r)).count();
    announce(plan, shard, (mine_n, done_n), jobs, out);
    remote.done.store(done_n, Ordering::Relaxed);
    remote.total.store(mine_n, Ordering::Relaxed);
    let bar = ProgressBar::new(mine_n as u64).with_position(done_n as u64);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} runs, eta {eta}")
            .context("progress template")?
            .progress_chars("=> "),
    );
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs)
        .build()
        .context("cannot start the sweep's threads")?;
    let columns_tuned = plan.tune.is_some();
    let pending: Vec<&Planned> = mine
        .into_iter()
        .filter(|r| !done.contains(&r.index))
        .collect();
    let mut batch = Batch {
        appender: &mut appender,
        bar: &bar,
        pool: &pool,
        out,
        columns_tuned,
        remote,
    };
    batch.run(&pending)?;
    if plan.tune.is_some() {
        let (_, rows) = table::read(out)?;
        let winners = tune::winners(&plan.identity, &manifest.columns, &rows)?;
        let held_out = plan.held_out(&winners)?;
        tune::check_held_out_rows(&held_out, &manifest.columns, &rows)?;
        let pending: Vec<&Planned> = held_out
            .iter()
            .filter(|r| !done.contains(&r.index))
            .collect();
        batch.run(&pending)?;
    }
    bar.finish_and_clear();
    table::sort(out, &manifest)?;
    println!("{mine_n} runs in {}", out.join(table::RUNS).display());
    Ok(())
}

/// The line a sweep starts with: its runs (`mine_n` in this part, `done_n` of them done)
/// and where the results go.
fn announce(plan: &Plan, shard: Shard, (mine_n, done_n): (usize, usize), jobs: usize, out: &Path) {
    eprintln!(
        "sweep {}: {mine_n} runs{}, {done_n} done, {} to run on {jobs} threads; results in {}",
        plan.fingerprint,
        if shard == Shard::WHOLE {
            String::new()
        } else {
            format!(
                " in part {}/{} of {}",
                shard.index,
                shard.count,
                plan.runs_total()
            )
        },
        mine_n - done_n,
        out.join(table::RUNS).display()
    );
}

/// What runs a batch of runs at once and appends their rows.
struct Batch<'a> {
    appender: &'a mut table::Appender,
    bar: &'a ProgressBar,
    pool: &'a rayon::ThreadPool,
    out: &'a Path,
    /// Whether the rows have the `stage` and `tuned` cells.
    columns_tuned: bool,
    /// Its flag set from outside starts no more runs (`run_until`); its count of runs
    /// done follows the bar.
    remote: &'a Remote,
}

impl Batch<'_> {
    /// Runs `pending` on the pool, appending each row as its run finishes; an error names
    /// the runs that failed once the others are done.
    fn run(&mut self, pending: &[&Planned]) -> Result<()> {
        let (tx, rx) = mpsc::channel::<(usize, Result<Record>)>();
        let mut failures = Vec::new();
        // Set when a row cannot be written (a full disk): the runs not started are not.
        let stop = AtomicBool::new(false);
        let (pool, columns_tuned, stopped) = (self.pool, self.columns_tuned, &self.remote.stop);
        std::thread::scope(|s| -> Result<()> {
            s.spawn(|| {
                pool.install(|| {
                    pending.par_iter().for_each_with(tx, |tx, run| {
                        if stop.load(Ordering::Relaxed) || stopped.load(Ordering::Relaxed) {
                            return;
                        }
                        // The receiver outlives every sender; a send fails only if it is gone.
                        let _ = tx.send((run.index, run_one(run, columns_tuned)));
                    })
                })
            });
            for (index, result) in rx {
                match result {
                    Ok(record) => {
                        if let Err(e) = self.appender.append(&record) {
                            stop.store(true, Ordering::Relaxed);
                            return Err(e);
                        }
                    }
                    Err(e) => {
                        self.bar.suspend(|| eprintln!("run {index} failed: {e:#}"));
                        failures.push((index, e));
                    }
                }
                self.bar.inc(1);
                self.remote.done.fetch_add(1, Ordering::Relaxed);
            }
            Ok(())
        })?;
        if !failures.is_empty() {
            self.bar.finish_and_clear();
            let runs: Vec<String> = failures.iter().map(|(i, _)| i.to_string()).collect();
            bail!(
                "{} runs failed (runs {}); the others are in {}, and the failed ones run again \
                 when the same command is given",
                failures.len(),
                runs.join(", "),
                self.out.join(table::RUNS).display()
            );
        }
        if stopped.load(Ordering::Relaxed) {
            self.bar.finish_and_clear();
            bail!(
                "the sweep was stopped; the runs that finished are in {}, and the same \
                 sweep into the same folder runs the rest",
                self.out.join(table::RUNS).display()
            );
        }
        Ok(())
    }
}

/// What the figures of a run of `scenario` are measured from: its trash events (time and
/// patch), the kill, whether it avoided collisions, and its patches' reach regions.
fn moments(scenario: &Scenario, kill_s: Option<f64>) -> Moments {
    Moments {
        trash_events: metrics::trash_events(scenario),
        kill_s,
        safety: scenario.safety.enabled,
        reach: Some(metrics::reach_regions(scenario)),
    }
}

/// Simulates `scenario` with `removals`, recording every robot at every telemetry tick
/// (so that every recorded robot has an opinion); the figures and the summary.
fn simulate(
    scenario: &Scenario,
    removals: &[(u64, u32)],
    kill_s: Option<f64>,
) -> Result<(RunMetrics, Summary, nodswarm_monitor_core::Aggregator)> {
    let mut rows = nodswarm_monitor_core::StreamedRows::default();
    let every = u64::from(scenario.telemetry_every);
    let (agg, wall) = crate::sim::simulate_removing(scenario, 1.0, every, removals, |r, _| {
        rows.extend(r);
        Ok(())
    })?;
    let summary = agg.summary(wall).context("the run left no summary")?;
    let m = metrics::measure(
        &summary,
        &rows.trajectories,
        agg.pieces(),
        moments(scenario, kill_s),
    );
    Ok((m, summary, agg))
}

/// One run of the sweep: its row of `runs.csv` (with its `stage` and `tuned` cells if
/// `columns_tuned`).
fn run_one(run: &Planned, columns_tuned: bool) -> Result<Record> {
    let mut scenario = run.scenario.clone();
    let removals: Vec<(u64, u32)> = run
        .kill
        .iter()
        .flat_map(|k| k.ids.iter().map(|id| (k.tick, *id)))
        .collect();
    let kill_s = run.kill.as_ref().map(|k| k.at_s);
    let random = scenario.model.policy == Policy::Random;
    if random && run.match_random_rate {
        // The rate NOD switched at in the same world: its twin run under NOD, with the same
        // seed and faults; switches per robot and second of the run.
        let mut twin = scenario.clone();
        twin.model.policy = Policy::Nod;
        let (_, summary, agg) = simulate(&twin, &removals, kill_s).context("NOD's twin run")?;
        let switches: u64 = agg
            .agent_rows()
            .iter()
            .filter_map(|a| a.opinion_switches)
            .sum();
        scenario.model.random_rate_per_s = switches as f64
            / f64::from(summary.agents.max(1))
            / summary.sim_time_s.max(f64::MIN_POSITIVE);
    }
    let (m, _, _) = simulate(&scenario, &removals, kill_s)
        .with_context(|| format!("case {} seed {}", run.case, run.seed))?;
    let mut record: Record = vec![run.index.to_string(), run.case.clone()];
    record.extend(run.point.iter().cloned());
    if columns_tuned {
        record.extend([run.stage.cell().to_string(), run.tuned.clone()]);
    }
    record.push(run.seed.to_string());
    record.push(run.policy().name().to_string());
    record.push(if random {
        scenario.model.random_rate_per_s.to_string()
    } else {
        String::new()
    });
    record.extend(m.cells());
    Ok(record)
}

/// Runs at once per core at most (`sweep --jobs`): each run is one busy thread, so more
/// than one per core only shares the cores, and each holds a world in memory.
pub const MAX_JOBS_PER_CORE: usize = 4;

/// `--jobs`, or one run per core; at least 1, at most `MAX_JOBS_PER_CORE` per core. The
/// refusal names the flag, as every front end reports it.
pub fn check_jobs(jobs: Option<usize>, cores: usize) -> Result<usize> {
    let most = MAX_JOBS_PER_CORE * cores;
    match jobs {
        None => Ok(cores),
        Some(0) => Err(UsageError("--jobs: value 0 must be at least 1".into()).into()),
        Some(j) if j > most => Err(UsageError(format!(
            "--jobs: value {j} must be at most {most}, {MAX_JOBS_PER_CORE} runs at once per \
             core of the {cores} this machine has"
        ))
        .into()),
        Some(j) => Ok(j),
    }
}

/// Whether the results folder `out` may take part `shard` of `plan`: the same part of the
/// same sweep resumes; another part, another sweep's results or anything else that is a
/// results folder is another run's (refused unless replaced, `folder::claim`).
pub fn resumes(plan: &Plan, out: &Path, shard: Shard) -> crate::folder::Resumes {
    use crate::folder::Resumes;
    match table::manifest(out) {
        Ok(m) if m.fingerprint == plan.fingerprint && m.shard == shard => Resumes::Same,
        Ok(m) if m.fingerprint == plan.fingerprint => Resumes::Other(format!(
            "part {}/{} of this sweep, not {}/{}",
            m.shard.index, m.shard.count, shard.index, shard.count
        )),
        Ok(m) => Resumes::Other(format!(
            "of another sweep (fingerprint {}, this one {})",
            m.fingerprint, plan.fingerprint
        )),
        Err(_) => Resumes::Never,
    }
}

/// When agents were first killed in a run, by what its folder records: the simulated time
/// at which the world logged the first fault of the chaos plan that killed agents
/// (`events.csv`, event `fault`, detail `kill agent N ...` or `kill K agents ...`; the
/// world's and the monitor's kills, and faults skipped, do not count). None if no fault
/// killed an agent.
pub fn kill_time(events: &[EventRow]) -> Option<f64> {
    events
        .iter()
        .find(|e| {
            e.event == "fault"
                && e.detail.starts_with("kill ")
                && (e.agent.is_some() || e.detail.contains(" agents"))
        })
        .map(|e| e.t_s)
}

/// `--measure`: the figures of a finished run's folder, as a header and one row;
/// re-allocation after a kill from `kill_at_s`, or else from the kill its events record.
/// A run that did not finish, or tables that do not hold the whole run once
/// (`metrics::run_tables`), are refused: their figures would be of something else.
fn measure_folder(dir: &Path, kill_at_s: Option<f64>) -> Result<()> {
    let summary_path = dir.join("summary.json");
    let text = crate::input::read_at_most(&summary_path, MAX_TABLE_BYTES).map_err(UsageError)?;
    let summary: Summary = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a run's summary", summary_path.display()))?;
    if !summary.finished {
        return Err(UsageError(format!(
            "--measure: {} is of a run that did not finish (finished = false, {} s of {} \
             ticks): its figures would be those of part of a run",
            summary_path.display(),
            summary.sim_time_s,
            summary.ticks
        ))
        .into());
    }
    let scenario = crate::input::read_scenario(&dir.join("scenario.toml"))?;
    let tables = nodswarm_monitor_files::read_tables(dir)
        .map_err(|e| UsageError(format!("--measure: {:#}", anyhow::Error::new(e))))?;
    let trajectories = metrics::run_tables(&summary, tables.trajectories, &tables.trash)
        .map_err(|why| UsageError(format!("--measure: {}: {why}", dir.display())))?;
    let kill_s = match kill_at_s {
        Some(t) => Some(t),
        None => {
            let path = dir.join(EventRow::FILE);
            let text = crate::input::read_at_most(&path, MAX_TABLE_BYTES).map_err(UsageError)?;
            let events: Vec<EventRow> = nodswarm_monitor_core::tables::parse(&text)
                .with_context(|| format!("reading {}", path.display()))?;
            kill_time(&events)
        }
    };
    let m = metrics::measure(
        &summary,
        &trajectories,
        &tables.trash,
        moments(&scenario, kill_s),
    );
    println!("{}", metrics::COLUMNS.join(","));
    println!("{}", m.cells().join(","));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn event(t_s: f64, event: &'static str, agent: Option<u32>, detail: &str) -> EventRow {
        EventRow {
            seq: 0,
            tick: (t_s * 20.0) as u64,
            t_s,
            wall_ms: 0,
            event,
            agent,
            detail: detail.into(),
        }
    }

    #[test]
    fn the_kill_of_a_run_is_the_first_fault_that_killed_agents() {
        let mut events = vec![
            event(0.0, "started", None, "8 agents"),
            event(8.0, "fault", None, "kill world at t = 8.00 s"),
            event(9.5, "fault", None, "restart world (resume)"),
            event(12.0, "fault", Some(3), "stop agent 3 at t = 12.00 s"),
            event(
                15.0,
                "fault",
                None,
                "skipped (target gone): kill agent 9 at 15 s",
            ),
            event(16.0, "died", Some(2), ""),
        ];
        assert_eq!(kill_time(&events), None);
        events.push(event(
            20.05,
            "fault",
            None,
            "kill 2 agents at t = 20.00 s (agents [1 6])",
        ));
        events.push(event(30.0, "fault", Some(4), "kill agent 4 at t = 30.00 s"));
        assert_eq!(kill_time(&events), Some(20.05));
        events.remove(6);
        assert_eq!(kill_time(&events), Some(30.0));
    }
}
