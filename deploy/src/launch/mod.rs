//! `nodswarm run`: starts a world, a monitor and the agent processes (one per robot, or
//! `--agents-per-process K` consecutive robots each), all children of this executable,
//! each with its own log file; watches them (`supervise`); stops every child on Ctrl-C, on
//! a failure or at the end; writes the report and prints the summary. It takes a validated
//! `RunConfig` and checks no flag itself.
//!
//! - `proc`: one child process (spawn, signal, stop) and the ordered stop of all;
//! - `children`: the children's command lines, built from the configuration;
//! - `supervise`: the observer session, the progress bar and the watch loop;
//! - `pacing`: agent processes started no faster than the router takes them in;
//! - `faults`: the chaos plan as it unfolds (signals, restarts, fault reports);
//! - `resources`: what the run cost (start-up, ticks/s, tick periods, CPU by process class,
//!   memory), measured from outside into `resources.json`.

mod children;
mod faults;
mod pacing;
mod proc;
mod resources;
mod supervise;

use std::time::Duration;

use anyhow::{bail, Context, Result};
use nodswarm_monitor_core::Summary;
use tokio_util::sync::CancellationToken;
use tracing::{info, warn};

use crate::config::RunConfig;
use crate::outputs::{print_summary, write_scenario};
use children::Children;
pub(crate) use proc::AGENT_ZENOH_RUNTIME;
use proc::{Proc, Procs};
use resources::Meter;
pub(crate) use resources::{Measured, PerClass};

pub(crate) async fn run(cfg: RunConfig) -> Result<()> {
    let (summary, _) = swarm(&cfg).await?;
    report(&cfg, &summary)
}

/// Runs the swarm of `cfg` to its end, without the report: the monitor's summary and
/// what the launcher measured (also written to `resources.json`). A run stopped by a
/// signal once it ran ends the same way, with the summary of where it stood
/// (`interrupted_at_tick`, not finished).
pub(crate) async fn swarm(cfg: &RunConfig) -> Result<(Summary, Measured)> {
    prepare_out(cfg)?;
    if !cfg.faults.is_empty() {
        // The plan as run (a random one included), to replay it with `--chaos PLAN`.
        info!(plan = %crate::chaos::inline(&cfg.faults), "chaos plan");
    }
    // Ctrl-C (SIGINT), SIGTERM or SIGHUP from here on stops every child started so far, in
    // order. A launcher that dies otherwise (SIGKILL) takes its children with it: each
    // asked the kernel to end with it (`roles::end_with_launcher`).
    let interrupted = crate::roles::shutdown_on_signals()?;
    if let Some(http) = &cfg.http {
        eprintln!(
            "live view: http://{}/   metrics: http://{}/metrics",
            http.addr, http.addr
        );
    }
    let mut children = Children::new(cfg)?;
    let mut world = tokio::select! {
        world = start_world(&mut children) => world?,
        // Dropping the start kills the world it was waiting for (`kill_on_drop`).
        _ = interrupted.cancelled() => return Err(stopped_by_signal()),
    };
    let mut meter = Meter::new(tokio::time::Instant::now(), cfg.scenario.ticks());
    let opened = tokio::select! {
        opened = supervise::Observer::open(cfg, &children, meter.clock()) => opened,
        _ = interrupted.cancelled() => Err(stopped_by_signal()),
    };
    let observer = match opened {
        Ok(observer) => observer,
        Err(e) => {
            world.stop(Duration::from_secs(5)).await;
            return Err(e);
        }
    };
    let mut pacer = match world_ready(cfg, &observer, &interrupted).await {
        Ok(pacer) => pacer,
        Err(e) => {
            world.stop(Duration::from_secs(5)).await;
            return Err(e);
        }
    };
    meter.launching(tokio::time::Instant::now());
    let mut procs = start_monitor_and_agents(&children, world, &mut pacer, &interrupted).await?;
    info!(
        agents = children.agent_hosts().iter().map(|h| h.len()).sum::<usize>(),
        processes = procs.agents.len(),
        out = %cfg.out.display(),
        run = %cfg.run_name,
        faults = cfg.faults.len(),
        "swarm started"
    );
    let outcome = supervise::supervise(
        cfg,
        &children,
        &mut procs,
        observer,
        &mut meter,
        &interrupted,
    )
    .await;
    // The pacer's subscription to the agents' tokens ends with the observer's session, not
    // when the last agent has started: the router answers a subscription with a final
    // message, and Zenoh logged one that came after the subscription was dropped as
    // `ERROR ... Unknown interest` on the terminal (a run of one agent drops it within a
    // millisecond; 12 of 16 such runs side by side did).
    drop(pacer);
    let measured = meter.finish(cfg.scenario.robots.count, procs.agents.len());
    measured.write(&cfg.out);
    if matches!(outcome, Ok(supervise::Ended::Interrupted)) {
        procs.stop_interrupted().await;
    } else {
        procs.stop_all().await;
    }
    outcome?;
    Ok((read_summary(cfg)?, measured))
}

/// The run's folder with its `logs/` and the scenario as run, which the world reads.
fn prepare_out(cfg: &RunConfig) -> Result<()> {
    cfg.out_claim.prepare()?;
    let logs = cfg.logs();
    std::fs::create_dir_all(&logs).with_context(|| format!("creating {}", logs.display()))?;
    write_scenario(&cfg.out, &cfg.scenario)
}

fn free_loopback_port() -> Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").context("finding a free port")?;
    Ok(l.local_addr()?.port())
}

/// Starts the world on a free loopback port; if another process takes the port between
/// our probe and the world's bind, tries another, three times in all.
async fn start_world(children: &mut Children<'_>) -> Result<Proc> {
    let mut attempt = 0;
    loop {
        attempt += 1;
        children.set_port(free_loopback_port()?);
        if let Some(dir) = children.world_state() {
            let _ = std::fs::remove_dir_all(dir);
        }
        let proc = match children
            .world_listening(false, None, Duration::from_secs(60))
            .await?
        {
            Ok(proc) => return Ok(proc),
            Err(proc) => proc,
        };
        if attempt == 3 {
            bail!(
                "the world did not come up on {}; last lines of {}:\n{}",
                children.endpoint,
                proc.log.display(),
                proc.tail(15)
            );
        }
    }
}

/// Waits for the world to take joins (its token on the bus), then makes the pacer of the
/// agents' start.
async fn world_ready(
    cfg: &RunConfig,
    observer: &supervise::Observer,
    interrupted: &CancellationToken,
) -> Result<pacing::Pacer> {
    // A world declares 3 keys per robot before it takes joins: seconds at thousands.
    let within = Duration::from_secs(60) + Duration::from_millis(10) * cfg.scenario.robots.count;
    tokio::select! {
        ready = observer.world_ready(within) => ready?,
        _ = interrupted.cancelled() => return Err(stopped_by_signal()),
    }
    observer.pacer(cfg.launch_window).await
}

/// What a run stopped by SIGINT, SIGTERM or SIGHUP while it starts reports, naming the
/// signal (exit code 128 + its number).
fn stopped_by_signal() -> anyhow::Error {
    crate::roles::interrupted("stopped every process")
}

/// Starts the monitor, then the agent processes in id order; if one cannot be started, or
/// `interrupted` is cancelled meanwhile, stops what was started.
async fn start_monitor_and_agents(
    children: &Children<'_>,
    mut world: Proc,
    pacer: &mut pacing::Pacer,
    interrupted: &CancellationToken,
) -> Result<Procs> {
    let mut monitor = children.monitor(false)?;
    let hosts = children.agent_hosts();
    let mut agents = Vec::with_capacity(hosts.len());
    for ids in &hosts {
        let spawned = match pacer.admit(interrupted).await {
            Ok(()) => children.agent(ids.clone(), false),
            Err(e) => Err(e),
        };
        match spawned {
            Ok(p) => agents.push(p),
            Err(e) => {
                warn!("{e:#}");
                proc::stop_all(&mut world, &mut monitor, &mut agents).await;
                return Err(e);
            }
        }
        pacer.started(ids.clone());
    }
    Ok(Procs {
        world,
        monitor,
        agents,
        hosts,
    })
}

/// The monitor's `summary.json`.
fn read_summary(cfg: &RunConfig) -> Result<Summary> {
    let path = cfg.out.join("summary.json");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).context("parsing summary.json")
}

/// The report and the summary; a run that did not finish is an error, and one stopped by
/// a signal says so, with its exit code (`error::Interrupted`).
fn report(cfg: &RunConfig, summary: &Summary) -> Result<()> {
    crate::report::write(&cfg.out, &cfg.scenario, summary).context("writing the report")?;
    print_summary(summary, &cfg.out);
    if crate::roles::stop_signal().is_some() && !summary.finished {
        let stood = summary.interrupted_at_tick.map_or_else(
            || "the world did not record where it stood".to_owned(),
            |tick| format!("the run stands at tick {tick}"),
        );
        return Err(crate::roles::interrupted(format!(
            "stopped every process; {stood} (see {})",
            cfg.out.display()
        )));
    }
    if !summary.finished {
        bail!("the run did not finish; see {}", cfg.logs().display());
    }
    Ok(())
}
