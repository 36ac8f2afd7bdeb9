//! `nodswarm chaos`: a campaign of random fault plans, in the spirit of simulation
//! testing. For each seed it draws a plan (`chaos::random`), runs it with `nodswarm run
//! --chaos random:SEED` as a child of this executable (each in `OUT/seed-SEED`, with the
//! plan in `chaos-plan.txt` and the launcher's output in `launcher.log`), checks the run's
//! invariants (`invariants`), and prints one line per seed. A plan that only kills the
//! world is compared with one run of the same scenario without faults
//! (`OUT/without-faults`, run once when first needed). At the end it prints the count,
//! then for every failing seed its violations, the command that replays it and its plan;
//! it fails if any seed did. It takes a validated `ChaosConfig` and checks no flag itself.

use std::path::{Path, PathBuf};
use std::process::{ExitStatus, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use nodswarm_monitor_core::Summary;

use crate::chaos::{self, Fault};
use crate::cli::flag;
use crate::config::{self, ChaosConfig};
use crate::invariants::{self, Expect, Violation};
use crate::outputs::write_scenario;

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
    let bounds = config::plan_bounds(&cfg.scenario, cfg.agents_per_process, cfg.lease_ms);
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
    let mut without_faults: Option<Result<Summary, String>> = None;
    let mut failures = Vec::new();
    for seed in cfg.first..cfg.first + cfg.seeds {
        let faults = chaos::random::draw(seed, bounds);
        let dir = cfg.out.join(format!("seed-{seed}"));
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let plan_file = dir.join("chaos-plan.txt");
        std::fs::write(&plan_file, chaos::render(&faults))
            .with_context(|| format!("writing {}", plan_file.display()))?;
        let args = run_args(&cfg, &dir, Some(seed));
        let started = Instant::now();
        let mut violations = finished_run(&exe, &args, &dir, cfg.timeout).await;
        let reference = if chaos::random::world_kills_only(&faults) {
            let r = match without_faults.take() {
                Some(r) => r,
                None => reference_run(&cfg, &exe).await,
            };
            without_faults.insert(r).as_ref().map_err(|e| {
                violations.push(Violation {
                    invariant: "same-as-without-faults",
                    detail: format!("the run without faults failed: {e}"),
                })
            })
        } else {
            Err(())
        };
        if violations.iter().all(|v| v.invariant != "finished") {
            match invariants::read(&dir) {
                Ok(record) => violations.extend(invariants::check(
                    &record,
                    &Expect {
                        faults: &faults,
                        lease_ms: cfg.lease_ms,
                        agents_per_process: cfg.agents_per_process,
                        without_faults: reference.ok(),
                    },
                )),
                Err(e) => violations.push(Violation {
                    invariant: "finished",
                    detail: format!("{e:#}"),
                }),
            }
        }
        let outcome = if violations.is_empty() {
            "ok".to_owned()
        } else {
            let mut names: Vec<&str> = violations.iter().map(|v| v.invariant).collect();
            names.dedup();
            format!(
                "{}: {}",
                counted(violations.len(), "violation"),
                names.join(", ")
            )
        };
        println!(
            "seed {seed}: {}, {outcome} ({:.1} s)",
            counted(faults.len(), "fault"),
            started.elapsed().as_secs_f64()
        );
        if !violations.is_empty() {
            failures.push(Failure {
                seed,
                faults,
                violations,
                command: command_line(&run_args(
                    &cfg,
                    &cfg.out.join(format!("seed-{seed}-replay")),
                    Some(seed),
                )),
                dir,
            });
        }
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
/// not end within `limit` is a violation of `finished`.
async fn finished_run(exe: &Path, args: &[String], dir: &Path, limit: Duration) -> Vec<Violation> {
    let log = dir.join("launcher.log");
    match run_child(exe, args, &log, limit).await {
        Ok(status) if status.success() => Vec::new(),
        Ok(status) => vec![Violation {
            invariant: "finished",
            detail: format!("nodswarm run exited with {status}; see {}", log.display()),
        }],
        Err(e) => vec![Violation {
            invariant: "finished",
            detail: format!("{e:#}; see {}", log.display()),
        }],
    }
}

/// The same scenario without faults, into `OUT/without-faults`: its summary.
async fn reference_run(cfg: &ChaosConfig, exe: &Path) -> Result<Summary, String> {
    let dir = cfg.out.join("without-faults");
    std::fs::create_dir_all(&dir).map_err(|e| format!("creating {}: {e}", dir.display()))?;
    let args = run_args(cfg, &dir, None);
    if let Some(v) = finished_run(exe, &args, &dir, cfg.timeout).await.first() {
        return Err(v.detail.clone());
    }
    let path = dir.join("summary.json");
    let text =
        std::fs::read_to_string(&path).map_err(|e| format!("reading {}: {e}", path.display()))?;
    serde_json::from_str(&text).map_err(|e| format!("parsing {}: {e}", path.display()))
}

/// Runs the child to its end, at most `limit`: then SIGTERM (the launcher stops its own
/// children), and SIGKILL if it is still there 30 s later.
async fn run_child(exe: &Path, args: &[String], log: &Path, limit: Duration) -> Result<ExitStatus> {
    let file = std::fs::File::create(log).with_context(|| format!("creating {}", log.display()))?;
    let err = file.try_clone().context("duplicating a log file handle")?;
    let mut child = tokio::process::Command::new(exe)
        .args(args)
        .stdin(Stdio::null())
        .stdout(file)
        .stderr(err)
        .kill_on_drop(true)
        .spawn()
        .with_context(|| format!("starting {}", exe.display()))?;
    if let Ok(status) = tokio::time::timeout(limit, child.wait()).await {
        return status.context("waiting for nodswarm run");
    }
    if let Some(pid) = child.id().and_then(|p| i32::try_from(p).ok()) {
        let _ = kill(Pid::from_raw(pid), Signal::SIGTERM);
    }
    if tokio::time::timeout(Duration::from_secs(30), child.wait())
        .await
        .is_err()
    {
        let _ = child.kill().await;
    }
    bail!("nodswarm run did not end within {} s", limit.as_secs())
}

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
            out_claim: crate::folder::claim(
                Path::new("c"),
                "--out",
                false,
                crate::folder::Resumes::Never,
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
