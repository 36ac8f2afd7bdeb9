//! `nodswarm chaos`: a campaign of random fault plans, in the spirit of simulation
//! testing. For each seed it draws a plan (`chaos::random`), runs it with `nodswarm run
//! --chaos random:SEED` as a child of this executable (each in `OUT/seed-SEED`, with the
//! plan in `chaos-plan.txt` and the launcher's output in `launcher.log`), checks the run's
//! invariants (`chaos::invariants`), and prints one line per seed. A plan that only kills the
//! world is compared with one run of the same scenario without faults
//! (`OUT/without-faults`, run once when first needed). At the end it prints the count,
//! then for every failing seed its violations, the command that replays it and its plan;
//! it fails if any seed did. It takes a validated `ChaosConfig` and checks no flag itself.

use std::path::{Path, PathBuf};
use std::process::ExitStatus;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use nodswarm_monitor_core::Summary;

use crate::chaos::invariants::{self, Expect, Violation};
use crate::chaos::{self, Fault};
use crate::cli::flag;
use crate::config::{self, ChaosConfig};
use crate::launch::proc::{Kind, Proc};
use nodswarm_lab::run_files::write_scenario;

/// A seed that broke an invariant, with what it takes to replay it.
#[derive(Debug)]
struct Failure {
    seed: u64,
    faults: Vec<Fault>,
    violations: Vec<Violation>,
    command: String,
    dir: PathBuf,
}

pub(crate) async fn run(cfg: ChaosConfig) -> Result<()> {
    cfg.out_claim.prepare()?;
    write_scenario(&cfg.out, &cfg.scenario)?;
    let exe = std::env::current_exe().context("locating the nodswarm executable")?;
    print_start(&cfg);
    let mut without_faults = None;
    let mut failures = Vec::new();
    for seed in cfg.first..cfg.first + cfg.seeds {
        failures.extend(run_seed(&cfg, &exe, seed, &mut without_faults).await?);
    }
    let passed = cfg.seeds - failures.len() as u64;
    println!("\n{passed} of {} seeds passed", cfg.seeds);
    for f in &failures {
        print_failure(f);
    }
    if !failures.is_empty() {
        bail!(
            "{} of {} seeds broke an invariant",
            failures.len(),
            cfg.seeds
        );
    }
    Ok(())
}

fn print_start(cfg: &ChaosConfig) {
    let per_process = if cfg.agents_per_process > 1 {
        format!(" ({} per process)", cfg.agents_per_process)
    } else {
        String::new()
    };
    println!(
        "nodswarm chaos: seeds {} to {}, {} agents{per_process}, {} ticks, lease {} ms; runs in {}",
        cfg.first,
        cfg.first + cfg.seeds - 1,
        cfg.scenario.robots.count,
        cfg.scenario.ticks(),
        cfg.lease_ms,
        cfg.out.display()
    );
}

/// The run of one seed in `OUT/seed-SEED`, checked, and its line printed: its failure if
/// it broke an invariant. `without_faults` holds the run without faults once one was due.
async fn run_seed(
    cfg: &ChaosConfig,
    exe: &Path,
    seed: u64,
    without_faults: &mut Option<Result<Summary, String>>,
) -> Result<Option<Failure>> {
    let bounds = config::plan_bounds(&cfg.scenario, cfg.agents_per_process, cfg.lease_ms);
    let faults = chaos::random::draw(seed, bounds);
    let dir = cfg.out.join(format!("seed-{seed}"));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let plan_file = dir.join("chaos-plan.txt");
    std::fs::write(&plan_file, chaos::render(&faults))
        .with_context(|| format!("writing {}", plan_file.display()))?;
    let started = Instant::now();
    let args = run_args(cfg, &dir, Some(seed));
    let mut violations = finished_run(exe, &args, &dir, cfg.timeout).await?;
    let reference = if chaos::random::world_kills_only(&faults) {
        if without_faults.is_none() {
            *without_faults = Some(reference_run(cfg, exe).await?);
        }
        reference_of(without_faults.as_ref(), &mut violations)
    } else {
        None
    };
    if violations.iter().all(|v| v.invariant != "finished") {
        let expect = Expect {
            faults: &faults,
            lease_ms: cfg.lease_ms,
            agents_per_process: cfg.agents_per_process,
            without_faults: reference,
        };
        violations.extend(checked(&dir, &expect));
    }
    println!(
        "seed {seed}: {}, {} ({:.1} s)",
        counted(faults.len(), "fault"),
        outcome(&violations),
        started.elapsed().as_secs_f64()
    );
    if violations.is_empty() {
        return Ok(None);
    }
    let replay = cfg.out.join(format!("seed-{seed}-replay"));
    Ok(Some(Failure {
        seed,
        faults,
        violations,
        command: command_line(&run_args(cfg, &replay, Some(seed))),
        dir,
    }))
}

/// The summary of the run without faults, or a violation of `same-as-without-faults`
/// if that run failed.
fn reference_of<'a>(
    without_faults: Option<&'a Result<Summary, String>>,
    violations: &mut Vec<Violation>,
) -> Option<&'a Summary> {
    match without_faults? {
        Ok(summary) => Some(summary),
        Err(e) => {
            violations.push(Violation {
                invariant: "same-as-without-faults",
                detail: format!("the run without faults failed: {e}"),
            });
            None
        }
    }
}

/// The invariants the finished run in `dir` breaks; a run whose files cannot be read
/// breaks `finished`.
fn checked(dir: &Path, expect: &Expect<'_>) -> Vec<Violation> {
    match invariants::read(dir) {
        Ok(record) => invariants::check(&record, expect),
        Err(e) => vec![Violation {
            invariant: "finished",
            detail: format!("{e:#}"),
        }],
    }
}

/// `ok`, or how many violations of which invariants.
fn outcome(violations: &[Violation]) -> String {
    if violations.is_empty() {
        return "ok".to_owned();
    }
    let mut names: Vec<&str> = violations.iter().map(|v| v.invariant).collect();
    names.dedup();
    format!(
        "{}: {}",
        counted(violations.len(), "violation"),
        names.join(", ")
    )
}

/// `run` with the campaign's scenario and flags into `dir`, with the plan of `seed`.
fn run_args(cfg: &ChaosConfig, dir: &Path, seed: Option<u64>) -> Vec<String> {
    let mut a = vec![
        "run".to_owned(),
        flag("--scenario", cfg.out.join("scenario.toml").display()),
        flag("--lease-ms", cfg.lease_ms),
        flag("--resume-grace-s", cfg.resume_grace_s),
        "--quiet".into(),
        flag("--out", dir.display()),
    ];
    if cfg.agent_state {
        a.push("--agent-state".into());
    }
    if cfg.agents_per_process > 1 {
        a.push(flag("--agents-per-process", cfg.agents_per_process));
    }
    if let Some(seed) = seed {
        a.push(flag("--chaos", format_args!("random:{seed}")));
    }
    a
}

/// The command a user types to run `args` again.
fn command_line(args: &[String]) -> String {
    std::iter::once("nodswarm")
        .chain(args.iter().map(String::as_str))
        .collect::<Vec<_>>()
        .join(" ")
}

/// Runs `nodswarm ARGS` with its output in `dir/launcher.log`; a run that fails or does
/// not end within `limit` is a violation of `finished`. Only a stop signal to the
/// campaign is an error.
async fn finished_run(
    exe: &Path,
    args: &[String],
    dir: &Path,
    limit: Duration,
) -> Result<Vec<Violation>> {
    let log = dir.join("launcher.log");
    let detail = match run_child(exe, args, &log, limit).await {
        Ok(Ended::Exited(status)) if status.success() => return Ok(Vec::new()),
        Ok(Ended::Exited(status)) => format!("nodswarm run exited with {status}"),
        Ok(Ended::TimedOut) => {
            format!("nodswarm run did not end within {} s", limit.as_secs())
        }
        Err(e) if e.is::<crate::Interrupted>() => return Err(e),
        Err(e) => format!("{e:#}"),
    };
    Ok(vec![Violation {
        invariant: "finished",
        detail: format!("{detail}; see {}", log.display()),
    }])
}

/// The same scenario without faults, into `OUT/without-faults`: its summary, or why
/// there is none. Only a stop signal to the campaign is an error.
async fn reference_run(cfg: &ChaosConfig, exe: &Path) -> Result<Result<Summary, String>> {
    let dir = cfg.out.join("without-faults");
    if let Err(e) = std::fs::create_dir_all(&dir) {
        return Ok(Err(format!("creating {}: {e}", dir.display())));
    }
    let args = run_args(cfg, &dir, None);
    if let Some(v) = finished_run(exe, &args, &dir, cfg.timeout).await?.first() {
        return Ok(Err(v.detail.clone()));
    }
    let path = dir.join("summary.json");
    Ok(std::fs::read_to_string(&path)
        .map_err(|e| format!("reading {}: {e}", path.display()))
        .and_then(|text| {
            serde_json::from_str(&text).map_err(|e| format!("parsing {}: {e}", path.display()))
        }))
}

/// How a `nodswarm run` child ended.
enum Ended {
    Exited(ExitStatus),
    /// It ran past the campaign's `--timeout-s`, and was stopped.
    TimedOut,
}

/// Runs the child to its end, at most `limit`: then SIGTERM (the launcher stops its own
/// children), and SIGKILL if it is still there 30 s later. It is started as the launcher
/// starts its own children (`launch::proc`): in a process group of its own, and asking the
/// kernel to end it when this process ends, `kill -9` included. A stop signal to the
/// campaign stops the child the same way (it records where it stood) and ends the campaign.
async fn run_child(exe: &Path, args: &[String], log: &Path, limit: Duration) -> Result<Ended> {
    let stop = crate::roles::shutdown_on_signals()?;
    let mut child = Proc::spawn(
        exe,
        "nodswarm run".into(),
        args,
        log.to_owned(),
        Kind::Role,
        false,
    )?;
    let ended = tokio::select! {
        status = tokio::time::timeout(limit, child.child.wait()) => status,
        () = stop.cancelled() => {
            child.stop(STOP_GRACE).await;
            return Err(crate::roles::interrupted(format!(
                "stopped the run in {}",
                log.parent().unwrap_or(log).display()
            )));
        }
    };
    match ended {
        Ok(status) => Ok(Ended::Exited(status.context("waiting for nodswarm run")?)),
        Err(_) => {
            child.stop(STOP_GRACE).await;
            Ok(Ended::TimedOut)
        }
    }
}

/// How long a `nodswarm run` child has to stop on SIGTERM before SIGKILL.
const STOP_GRACE: Duration = Duration::from_secs(30);

/// `n thing` or `n things`.
fn counted(n: usize, thing: &str) -> String {
    if n == 1 {
        format!("1 {thing}")
    } else {
        format!("{n} {thing}s")
    }
}

fn print_failure(f: &Failure) {
    println!(
        "\nseed {} broke {} (run in {}):",
        f.seed,
        counted(f.violations.len(), "invariant"),
        f.dir.display()
    );
    for v in &f.violations {
        println!("  {v}");
    }
    println!("replay: {}", f.command);
    println!(
        "or with the plan (also in {}):",
        f.dir.join("chaos-plan.txt").display()
    );
    for line in chaos::render(&f.faults).lines() {
        println!("  {line}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_seed_s_run_line_replays_its_plan_on_the_campaign_s_scenario() {
        let cfg = ChaosConfig {
            scenario: nodswarm_world_core::Scenario::default_scenario(),
            first: 1,
            seeds: 1,
            lease_ms: 2000,
            resume_grace_s: 10.0,
            agents_per_process: 1,
            agent_state: true,
            timeout: Duration::from_secs(60),
            out: PathBuf::from("c"),
            out_claim: nodswarm_lab::folder::claim(
                Path::new("c"),
                "--out",
                false,
                nodswarm_lab::folder::Resumes::Never,
            )
            .expect("no such folder"),
        };
        let line = command_line(&run_args(&cfg, Path::new("c/seed-7"), Some(7)));
        assert_eq!(
            line,
            "nodswarm run --scenario=c/scenario.toml --lease-ms=2000 --resume-grace-s=10 \
             --quiet --out=c/seed-7 --agent-state --chaos=random:7"
        );
        assert!(!command_line(&run_args(&cfg, Path::new("c/x"), None)).contains("--chaos"));
        // With several agents per process, the replay and the run without faults host
        // them the same way.
        let cfg = ChaosConfig {
            agents_per_process: 3,
            ..cfg
        };
        for seed in [Some(7), None] {
            let line = command_line(&run_args(&cfg, Path::new("c/x"), seed));
            assert!(line.contains(" --agents-per-process=3"), "{line}");
        }
    }
}
