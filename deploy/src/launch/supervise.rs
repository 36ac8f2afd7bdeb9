//! Watching a started run until the world ends: the launcher's own observer session on
//! the world's state, the progress bar, due faults and recoveries, agents that end, the
//! world's and the monitor's exits, and Ctrl-C. One struct holds the loop's state and
//! each input goes to one method. It never starts the run nor stops it (`mod.rs` does).

use std::time::Duration;

use anyhow::{anyhow, bail, Context, Result};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use nodswarm_protocol::keys::Keys;
use nodswarm_protocol::{codec, WorldState};
use tokio::time::Instant;
use tracing::warn;
use zenoh::handlers::RingChannel;
use zenoh::sample::Sample;

use super::children::Children;
use super::faults::Chaos;
use super::proc::{Proc, Procs};
use super::resources;
use crate::config::RunConfig;
use crate::zenoh_cfg;

/// Watches the run until the world has ended and the monitor has written its files.
pub(super) async fn supervise(
    cfg: &RunConfig,
    children: &Children<'_>,
    procs: &mut Procs,
) -> Result<()> {
    let (session, keys) = open_observer(cfg, children).await?;
    let states = session
        .declare_subscriber(keys.world_state())
        .with(RingChannel::new(1))
        .await
        .map_err(|e| anyhow!("{e}"))
        .context("subscribing to the world state")?;
    let mut watch = Watch::new(cfg, procs.agents.len());
    let mut refresh = tokio::time::interval(Duration::from_millis(50));
    // Ctrl-C (SIGINT) or SIGTERM: stop every child, then report.
    let interrupted = crate::roles::shutdown_on_signals()?;
    let result = loop {
        tokio::select! {
            _ = interrupted.cancelled() => break Err(anyhow!("interrupted: stopped every process")),
            status = procs.world.child.wait(), if !watch.chaos.world_down => {
                break world_ended(status, &procs.world);
            }
            status = procs.monitor.child.wait(), if !watch.monitor_done && !watch.chaos.monitor_down => {
                if let Err(e) = watch.on_monitor_exit(status, &procs.monitor) {
                    break Err(e);
                }
            }
            sample = states.recv_async() => {
                let Ok(sample) = sample else { continue };
                watch.on_state(&sample, procs);
                // A fault just injected is reported at once: a world left without live
                // agents runs its remaining ticks in milliseconds, and a report waiting
                // for the next refresh could find the run over.
                watch.chaos.deliver(&session, &keys).await;
            }
            _ = refresh.tick() => {
                if let Err(e) = watch.on_refresh(children, procs, &session, &keys).await {
                    break Err(e);
                }
            }
        }
    };
    watch.bar.finish_and_clear();
    let _ = session.close().await;
    result?;
    if watch.monitor_done {
        return Ok(());
    }
    monitor_finished(&mut procs.monitor).await
}

/// The launcher's own client session (the operator's, with `--secure`).
async fn open_observer(cfg: &RunConfig, children: &Children<'_>) -> Result<(zenoh::Session, Keys)> {
    let (keys, config) = zenoh_cfg::observer(
        &children.endpoint,
        &cfg.run_name,
        cfg.secure
            .as_deref()
            .map(crate::secure::layout::operator_config),
    )?;
    let session = zenoh::open(config)
        .await
        .map_err(|e| anyhow!("{e}"))
        .context("opening the launcher's Zenoh session")?;
    Ok((session, keys))
}

/// The world's exit ends the watch: the run is over, or failed.
fn world_ended(status: std::io::Result<std::process::ExitStatus>, world: &Proc) -> Result<()> {
    match status {
        Ok(s) if s.success() => Ok(()),
        Ok(s) => Err(anyhow!(
            "the world exited with {s}; last lines of {}:\n{}",
            world.log.display(),
            world.tail(15)
        )),
        Err(e) => Err(anyhow!("waiting for the world: {e}")),
    }
}

/// After the world: the monitor writes its files on the final state, within 30 s.
async fn monitor_finished(monitor: &mut Proc) -> Result<()> {
    match tokio::time::timeout(Duration::from_secs(30), monitor.child.wait()).await {
        Ok(Ok(s)) if s.success() => Ok(()),
        Ok(Ok(s)) => bail!(
            "the monitor exited with {s}; last lines of {}:\n{}",
            monitor.log.display(),
            monitor.tail(15)
        ),
        Ok(Err(e)) => bail!("waiting for the monitor: {e}"),
        Err(_) => bail!("the monitor did not finish within 30 s after the world"),
    }
}

/// The watch loop's state.
struct Watch<'a> {
    cfg: &'a RunConfig,
    chaos: Chaos,
    bar: ProgressBar,
    ticks_total: u64,
    /// When the tick rate was last measured, and the tick then.
    rate: Option<(Instant, u64)>,
    ticks_per_s: f64,
    last_bar: Instant,
    resources_written: bool,
    /// Per agent process: whether it has ended on its own.
    dead_agents: Vec<bool>,
    monitor_done: bool,
}

impl<'a> Watch<'a> {
    fn new(cfg: &'a RunConfig, agents: usize) -> Self {
        let ticks_total = cfg.scenario.ticks();
        let bar = if cfg.quiet {
            ProgressBar::with_draw_target(Some(ticks_total), ProgressDrawTarget::hidden())
        } else {
            ProgressBar::new(ticks_total)
        };
        bar.set_style(
            ProgressStyle::with_template("{bar:30.cyan/blue} {msg}")
                .expect("static template")
                .progress_chars("=> "),
        );
        Self {
            cfg,
            chaos: Chaos::new(cfg.faults.clone(), cfg.scenario.seed, cfg.agent_hosts()),
            bar,
            ticks_total,
            rate: None,
            ticks_per_s: 0.0,
            last_bar: Instant::now(),
            resources_written: false,
            dead_agents: vec![false; agents],
            monitor_done: false,
        }
    }

    /// The monitor ends when it has the world's final state (the world lingers a moment
    /// after that); any other exit fails the run.
    fn on_monitor_exit(
        &mut self,
        status: std::io::Result<std::process::ExitStatus>,
        monitor: &Proc,
    ) -> Result<()> {
        match status {
            Ok(s) if s.success() => {
                self.monitor_done = true;
                Ok(())
            }
            other => Err(anyhow!(
                "the monitor exited early ({}); last lines of {}:\n{}",
                other.map_or("unknown status".to_owned(), |s| s.to_string()),
                monitor.log.display(),
                monitor.tail(15)
            )),
        }
    }

    /// A world state: due faults, the tick rate, the bar, and the memory sample at half
    /// time.
    fn on_state(&mut self, sample: &Sample, procs: &mut Procs) {
        let now = Instant::now();
        // Decoding a big state every tick costs the world CPU on a small machine: only
        // when a fault or recovery is pending or the bar is due.
        if !self.chaos.pending() && now.duration_since(self.last_bar) < Duration::from_millis(200) {
            return;
        }
        let Ok(state) = codec::decode::<WorldState>(&sample.payload().to_bytes()) else {
            return;
        };
        // Faults hit a running run only (check() keeps them before the end).
        if state.finished {
            self.chaos.run_over();
        } else {
            self.chaos.inject_due(state.t_s, procs);
        }
        self.measure_rate(now, state.tick);
        if now.duration_since(self.last_bar) >= Duration::from_millis(200) || state.finished {
            self.last_bar = now;
            self.draw(&state);
        }
        if !self.resources_written && state.tick * 2 >= self.ticks_total {
            self.resources_written = true;
            resources::write(&self.cfg.out, state.tick, procs);
        }
    }

    /// Ticks per second over the last second or more.
    fn measure_rate(&mut self, now: Instant, tick: u64) {
        match self.rate {
            Some((t0, k0)) if now.duration_since(t0) >= Duration::from_secs(1) => {
                self.ticks_per_s =
                    (tick.saturating_sub(k0)) as f64 / now.duration_since(t0).as_secs_f64();
                self.rate = Some((now, tick));
            }
            None => self.rate = Some((now, tick)),
            _ => {}
        }
    }

    fn draw(&self, state: &WorldState) {
        let alive = state.robots.iter().filter(|r| r.alive).count();
        let collected: u64 = state.patches.iter().map(|p| p.collected).sum();
        self.bar.set_position(state.tick);
        self.bar.set_message(format!(
            "t {:.1}/{:.1} s | {:.0} ticks/s | alive {}/{} | collected {}",
            state.t_s,
            self.cfg.scenario.duration_s,
            self.ticks_per_s,
            alive,
            state.robots.len(),
            collected
        ));
    }

    /// Every 50 ms: due recoveries, fault reports to the world, agents that ended.
    async fn on_refresh(
        &mut self,
        children: &Children<'_>,
        procs: &mut Procs,
        session: &zenoh::Session,
        keys: &Keys,
    ) -> Result<()> {
        self.chaos.recover_due(children, procs).await?;
        self.chaos.deliver(session, keys).await;
        for (i, (a, ids)) in procs.agents.iter_mut().zip(&procs.hosts).enumerate() {
            // The launcher took down every agent of a process it hit, or none of them.
            if self.chaos.agents_down.contains(&ids.start) {
                continue;
            }
            match a.child.try_wait() {
                Ok(Some(status)) if !self.dead_agents[i] => {
                    self.dead_agents[i] = true;
                    if !status.success() {
                        warn!(agents = ?ids, %status, log = %a.log.display(), "agent process ended");
                    }
                }
                Ok(None) => self.dead_agents[i] = false,
                _ => {}
            }
        }
        Ok(())
    }
}
