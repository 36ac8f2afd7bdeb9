//! Watching a started run until the world ends: the launcher's own observer session on
//! the world's state, the progress bar, due faults and recoveries, agents that end, the
//! world's and the monitor's exits, and Ctrl-C. One struct holds the loop's state and
//! each input goes to one method. It never starts the run nor stops it (`mod.rs` does).

use std::time::Duration;

use anyhow::{anyhow, bail, Context, Result};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use nodswarm_protocol::keys::Keys;
use nodswarm_protocol::{codec, WorldState};
use tokio::sync::watch;
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;
use tracing::warn;
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;

use super::children::Children;
use super::faults::Chaos;
use super::proc::{Proc, Procs};
use super::resources::{Meter, TickClock};
use crate::config::RunConfig;
use crate::error::DIVERGED_EXIT;
use crate::zenoh_cfg;

/// The launcher's own client session (the operator's, with `--secure`), subscribed to
/// the world's state before any agent starts, so that it sees the world's first state:
/// every state's arrival is timed in Zenoh's callback (`TickClock`), and the latest waits
/// in `latest` for the watch loop, which skips those it has no use for.
pub(super) struct Observer {
    session: zenoh::Session,
    keys: Keys,
    latest: watch::Receiver<Option<Sample>>,
    states: Subscriber<()>,
}

impl Observer {
    pub async fn open(cfg: &RunConfig, children: &Children<'_>, clock: TickClock) -> Result<Self> {
        let (keys, config) = zenoh_cfg::observer(
            &children.endpoint,
            &cfg.run_name,
            cfg.secure
                .as_deref()
                .map(crate::secure::layout::operator_config),
        )?;
        let session = zenoh::open(config)
            .await
            .map_err(|e| anyhow!("{}", crate::zenoh_cfg::zenoh_message(&e)))
            .context("opening the launcher's Zenoh session")?;
        let (tx, latest) = watch::channel(None);
        let states = session
            .declare_subscriber(keys.world_state())
            .callback(move |sample| {
                if let Ok(tick) = codec::state_tick(&sample.payload().to_bytes()) {
                    clock.arrived(Instant::now(), tick);
                }
                tx.send_replace(Some(sample));
            })
            .await
            .map_err(|e| anyhow!("{e}"))
            .context("subscribing to the world state")?;
        Ok(Self {
            session,
            keys,
            latest,
            states,
        })
    }

    /// Waits until the world's liveliness token is on the bus: it declares it once it
    /// takes joins, after a key per robot (seconds at thousands of robots). Agents started
    /// before would open their sessions while the router is busy with those declarations.
    pub async fn world_ready(&self, within: Duration) -> Result<()> {
        let (tx, mut up) = watch::channel(false);
        let _token = self
            .session
            .liveliness()
            .declare_subscriber(self.keys.alive_world())
            .history(true)
            .callback(move |sample| {
                if sample.kind() == zenoh::sample::SampleKind::Put {
                    tx.send_replace(true);
                }
            })
            .await
            .map_err(|e| anyhow!("{e}"))
            .context("subscribing to the world's liveliness token")?;
        tokio::time::timeout(within, up.wait_for(|up| *up))
            .await
            .map_err(|_| {
                anyhow!(
                    "the world did not declare its liveliness token within {} s",
                    within.as_secs()
                )
            })?
            .map_err(|_| anyhow!("the world's token subscriber closed"))?;
        Ok(())
    }

    /// The pacer of the agents' start, on this session (`--launch-window`).
    pub async fn pacer(&self, window: usize) -> Result<super::pacing::Pacer> {
        super::pacing::Pacer::new(window, &self.session, &self.keys).await
    }
}

/// How a watched run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Ended {
    /// The world ended and the monitor wrote its files.
    Complete,
    /// SIGINT, SIGTERM or SIGHUP: the children are still running, to be stopped in the
    /// order that records where the run stood (`Procs::stop_interrupted`).
    Interrupted,
}

/// Watches the run until the world has ended and the monitor has written its files, or
/// a stop signal.
pub(super) async fn supervise(
    cfg: &RunConfig,
    children: &Children<'_>,
    procs: &mut Procs,
    observer: Observer,
    meter: &mut Meter,
    interrupted: &CancellationToken,
) -> Result<Ended> {
    let Observer {
        session,
        keys,
        mut latest,
        states,
    } = observer;
    let mut watch = Watch::new(cfg, procs.agents.len(), meter);
    let mut refresh = tokio::time::interval(Duration::from_millis(50));
    let result = loop {
        tokio::select! {
            // Ctrl-C (SIGINT), SIGTERM or SIGHUP: stop every child, then report.
            _ = interrupted.cancelled() => break Ok(Ended::Interrupted),
            status = procs.world.child.wait(), if !watch.chaos.world_down => {
                // Agents whose model diverged ended before the world could: the run failed.
                watch.agents_ended(procs);
                if let Some(e) = watch.divergence(true) {
                    break Err(e);
                }
                break world_ended(status, &procs.world).map(|()| Ended::Complete);
            }
            status = procs.monitor.child.wait(), if !watch.monitor_done && !watch.chaos.monitor_down => {
                if let Err(e) = watch.on_monitor_exit(status, &procs.monitor) {
                    break Err(e);
                }
            }
            changed = latest.changed() => {
                if changed.is_err() {
                    continue;
                }
                let Some(sample) = latest.borrow_and_update().clone() else { continue };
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
    drop(states);
    let _ = session.close().await;
    let ended = result?;
    if ended == Ended::Interrupted || watch.monitor_done {
        return Ok(ended);
    }
    monitor_finished(&mut procs.monitor).await?;
    Ok(Ended::Complete)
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
    meter: &'a mut Meter,
    chaos: Chaos,
    bar: ProgressBar,
    /// When the tick rate was last measured, and the tick then.
    rate: Option<(Instant, u64)>,
    ticks_per_s: f64,
    last_bar: Instant,
    /// Per agent process: whether it has ended on its own.
    dead_agents: Vec<bool>,
    monitor_done: bool,
    /// The newest world state's tick: the ticks the world has stepped.
    last_tick: u64,
    /// Each agent whose opinion diverged, from its process's last words: (tick, id, what
    /// it said, as `sim` says it).
    diverged: Vec<(u64, u32, String)>,
}

impl<'a> Watch<'a> {
    fn new(cfg: &'a RunConfig, agents: usize, meter: &'a mut Meter) -> Self {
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
            meter,
            chaos: Chaos::new(cfg.faults.clone(), cfg.scenario.seed, cfg.agent_hosts()),
            bar,
            rate: None,
            ticks_per_s: 0.0,
            last_bar: Instant::now(),
            dead_agents: vec![false; agents],
            monitor_done: false,
            last_tick: 0,
            diverged: Vec::new(),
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

    /// A world state: the meter, due faults, the tick rate and the bar.
    fn on_state(&mut self, sample: &Sample, procs: &mut Procs) {
        let now = Instant::now();
        let bytes = sample.payload().to_bytes();
        if let Ok(tick) = codec::state_tick(&bytes) {
            self.meter.on_tick(tick, procs);
            self.last_tick = self.last_tick.max(tick);
        }
        // Decoding a big state every tick costs CPU that the world needs on a small
        // machine: only the first, and when a fault or recovery is pending or the bar is
        // due.
        let first = self.meter.wants_first_state();
        if !first
            && !self.chaos.pending()
            && now.duration_since(self.last_bar) < Duration::from_millis(200)
        {
            return;
        }
        let Ok(state) = codec::decode::<WorldState>(&bytes) else {
            return;
        };
        if first {
            self.meter
                .on_first_state(now, state.robots.iter().all(|r| r.alive));
        }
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
        self.agents_ended(procs);
        match self.divergence(false) {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    /// Notes the agent processes that ended on their own since the last look, and what
    /// those whose model diverged said.
    fn agents_ended(&mut self, procs: &mut Procs) {
        for (i, (a, ids)) in procs.agents.iter_mut().zip(&procs.hosts).enumerate() {
            // The launcher took down every agent of a process it hit, or none of them.
            if self.chaos.agents_down.contains(&ids.start) {
                continue;
            }
            match a.child.try_wait() {
                Ok(Some(status)) if !self.dead_agents[i] => {
                    self.dead_agents[i] = true;
                    if status.code() == Some(i32::from(DIVERGED_EXIT)) {
                        let said = divergences(&a.tail(5));
                        warn!(agents = ?ids, log = %a.log.display(), "agent process ended: its model diverged");
                        if said.is_empty() {
                            self.diverged.push((
                                u64::MAX,
                                ids.start,
                                format!(
                                    "the agent process of robots {ids:?} ended: its model \
                                     diverged; last lines of {}:\n{}",
                                    a.log.display(),
                                    a.tail(15)
                                ),
                            ));
                        }
                        self.diverged.extend(said);
                    } else if !status.success() {
                        warn!(agents = ?ids, %status, log = %a.log.display(), "agent process ended");
                    }
                }
                Ok(None) => self.dead_agents[i] = false,
                _ => {}
            }
        }
    }

    /// The run's failure once an agent's opinion diverged, worded as `sim` words it: the
    /// first by tick, then by id, as `sim` meets them. In lockstep the world steps tick T
    /// only once every agent of that tick has answered or gone, so once it has stepped
    /// past the first tick an agent diverged at (or has ended), every agent that diverged
    /// then has ended and been noted.
    fn divergence(&self, world_ended: bool) -> Option<anyhow::Error> {
        first_divergence(&self.diverged, self.last_tick, world_ended).map(|m| anyhow!("{m}"))
    }
}

/// Of the agents that diverged, (tick, id, words), the words of the first by tick and id,
/// once the world has stepped past its tick (`stepped` ticks done) or has ended; None
/// while an agent that diverged at that tick may not have ended yet.
fn first_divergence(
    diverged: &[(u64, u32, String)],
    stepped: u64,
    world_ended: bool,
) -> Option<&str> {
    let first = diverged.iter().min()?;
    (world_ended || stepped > first.0).then_some(first.2.as_str())
}

/// What an agent process that exited with `DIVERGED_EXIT` said on its last line
/// (`nodswarm: agent N at tick T: implausible z = NaN`, several joined by `; `): each
/// agent as (tick, id, its words).
fn divergences(tail: &str) -> Vec<(u64, u32, String)> {
    let Some(line) = tail
        .lines()
        .rev()
        .find_map(|l| l.strip_prefix("nodswarm: "))
    else {
        return Vec::new();
    };
    line.split("; ")
        .filter_map(|part| {
            let (id, rest) = part.strip_prefix("agent ")?.split_once(" at tick ")?;
            let (tick, _) = rest.split_once(": ")?;
            Some((tick.parse().ok()?, id.parse().ok()?, part.to_owned()))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_diverged_agent_s_last_words_are_read_back_as_sim_words_them() {
        let tail = "2026-01-01 WARN something earlier\n\
                    nodswarm: agent 3 at tick 48: implausible z = NaN; agent 1 at tick 48: \
                    implausible z = inf\n";
        assert_eq!(
            divergences(tail),
            [
                (48, 3, "agent 3 at tick 48: implausible z = NaN".to_owned()),
                (48, 1, "agent 1 at tick 48: implausible z = inf".to_owned()),
            ]
        );
        assert!(divergences("nodswarm: zenoh failed\n").is_empty());
        assert!(divergences("").is_empty());
    }

    #[test]
    fn the_run_fails_with_the_first_divergence_once_the_world_has_stepped_past_it() {
        let mut seen = vec![(49, 0, "agent 0 at tick 49: x".to_owned())];
        seen.extend(divergences(
            "nodswarm: agent 3 at tick 48: implausible z = NaN; agent 1 at tick 48: y\n",
        ));
        // 48 ticks stepped: tick 48 is under way, and another agent may still end at it.
        assert_eq!(first_divergence(&seen, 48, false), None);
        assert_eq!(
            first_divergence(&seen, 49, false),
            Some("agent 1 at tick 48: y")
        );
        assert_eq!(
            first_divergence(&seen, 0, true),
            Some("agent 1 at tick 48: y")
        );
        assert_eq!(first_divergence(&[], 100, true), None);
    }
}
