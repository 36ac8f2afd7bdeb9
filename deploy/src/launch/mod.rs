//! `nodswarm run`: starts a world, a monitor and the agent processes (one per robot, or
//! `--agents-per-process K` consecutive robots each), all children of this executable,
//! each with its own log file; watches them; stops every child on Ctrl-C, on a failure or
//! at the end; writes the report and prints the summary. It takes a validated `RunConfig`
//! and checks no flag itself. Each module calls only those listed after it:
//!
//! - `swarm`: the run's children as one, from their start in order through the watch
//!   loop to their stop in order;
//! - `observer`: the launcher's own session on the bus (the world's states and token);
//! - `faults`: the chaos plan as it unfolds (signals, restarts, fault reports);
//! - `children`: the children's command lines, built from the configuration, and the
//!   start of each (the world's retried until it listens);
//! - `pacing`: agent processes started no faster than the router takes them in;
//! - `resources`: what the run cost (start-up, ticks/s, tick periods, CPU by process class,
//!   memory), measured from outside into `resources.json`;
//! - `proc`: one child process (spawn, signal, stop), started so that it ends with this
//!   one (`bench`'s echo process too), and the ordered stops of a run's children.

mod children;
mod faults;
mod observer;
mod pacing;
pub(crate) mod proc;
mod resources;
mod swarm;

use anyhow::{bail, Context, Result};
use nodswarm_monitor_core::Summary;
use tracing::info;

use crate::config::RunConfig;
use nodswarm_lab::run_files::{print_summary, write_scenario};
pub(crate) use resources::{cpu_of, pss_kib_of, switches_of, Measured, PerClass};
use swarm::Swarm;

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
    let (mut swarm, observer) = Swarm::start(cfg, &interrupted).await?;
    let outcome = swarm.watch(observer, &interrupted).await;
    let measured = swarm.stop(&outcome).await;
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
    nodswarm_lab::report::write(&cfg.out, &cfg.scenario, summary).context("writing the report")?;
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
