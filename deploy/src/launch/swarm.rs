//! The run's children as one (`Swarm`), from their start to their stop; `run` only
//! prepares the folder before and reads the summary after.
//!
//! - The start, in order: the world on a free loopback port (`children`'s retry loop),
//!   the launcher's observer session on the world's state, the world's liveliness token
//!   (it takes joins), then the monitor and the agent processes through the start window
//!   (`pacing`). A signal meanwhile, or a child that cannot start, stops those started.
//! - The watch, until the world ends: one loop over the world's states, the progress
//!   bar, due faults and recoveries (`faults`), agents that end, the world's and the
//!   monitor's exits, and Ctrl-C; one struct holds its state and each input goes to one
//!   method.
//! - The stop: what the run cost (`resources`) written, then every child stopped in the
//!   order that fits how the run ended (`proc`).
//!
//! Nothing here reads a flag: the configuration was checked before.

use std::time::Duration;

use anyhow::{anyhow, bail, Result};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use nodswarm_protocol::keys::Keys;
use nodswarm_protocol::{codec, WorldState};
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;
use tracing::{info, warn};
use zenoh::sample::Sample;

use super::children::Children;
use super::faults::Chaos;
use super::observer::Observer;
use super::pacing::{stopped_by_signal, Pacer};
use super::proc::{self, Proc, Procs};
use super::resources::{Measured, Meter};
use crate::config::RunConfig;
use crate::error::DIVERGED_EXIT;

/// A started run: every child, how to start each again (`children`, for the restarts of
/// the chaos plan), the start window's subscription and the meter.
pub(super) struct Swarm<'a> {
    cfg: &'a RunConfig,
    children: Children<'a>,
    procs: Procs,
    /// Kept until the stop (see there).
    pacer: Pacer,
    meter: Meter,
}

impl<'a> Swarm<'a> {
    /// Starts the run's children in order, and the observer session that watches them.
    pub async fn start(
        cfg: &'a RunConfig,
        interrupted: &CancellationToken,
    ) -> Result<(Self, Observer)> {
        let mut children = Children::new(cfg)?;
        let mut world = tokio::select! {
            world = children.start_world(None) => world?,
            // Dropping the start kills the world it was waiting for (`kill_on_drop`).
            _ = interrupted.cancelled() => return Err(stopped_by_signal()),
        };
        let mut meter = Meter::new(Instant::now(), cfg.scenario.ticks());
        let opened = tokio::select! {
            opened = Observer::open(cfg, children.client_endpoint(), meter.clock()) => opened,
            _ = interrupted.cancelled() => Err(stopped_by_signal()),
        };
        let observer = match opened {
            Ok(observer) => observer,
            Err(e) => {
                world.stop(Duration::from_secs(5)).await;
                children.remove_socket();
                return Err(e);
            }
        };
        let within = world_token_bound(cfg.scenario.robots.count);
        let token = observer.world_token();
        let ready = world_ready(token, within, &mut world, interrupted).await;
        let pacer = match ready {
            Ok(()) => observer.pacer(cfg.launch_window).await,
            Err(e) => Err(e),
        };
        let mut pacer = match pacer {
            Ok(pacer) => pacer,
            Err(e) => {
                world.stop(Duration::from_secs(5)).await;
                children.remove_socket();
                return Err(e);
            }
        };
        meter.launching(Instant::now());
        let procs = start_monitor_and_agents(&children, world, &mut pacer, interrupted)
            .await
            .inspect_err(|_| children.remove_socket())?;
        info!(
            agents = procs.hosts.iter().map(|h| h.len()).sum::<usize>(),
            processes = procs.agents.len(),
            out = %cfg.out.display(),
            run = %cfg.run_name,
            faults = cfg.faults.len(),
            "swarm started"
        );
        let swarm = Self {
            cfg,
            children,
            procs,
            pacer,
            meter,
        };
        Ok((swarm, observer))
    }

    /// Watches the run until the world has ended and the monitor has written its files,
    /// or a stop signal; closes the observer's session.
    pub async fn watch(
        &mut self,
        observer: Observer,
        interrupted: &CancellationToken,
    ) -> Result<Ended> {
        let Observer {
            session,
            keys,
            mut latest,
            states,
        } = observer;
        let Self {
            cfg,
            children,
            procs,
            meter,
            ..
        } = self;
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

    /// Writes what the run cost (`resources.json`), then stops every child: in the order
    /// that records where the run stood after a stop signal, else in the plain order.
    pub async fn stop(self, outcome: &Result<Ended>) -> Measured {
        let Self {
            cfg,
            children,
            mut procs,
            pacer,
            meter,
        } = self;
        // The pacer's subscription to the agents' tokens ends with the observer's session,
        // not when the last agent has started: the router answers a subscription with a
        // final message, and Zenoh logged one that came after the subscription was dropped
        // as `ERROR ... Unknown interest` on the terminal (a run of one agent drops it
        // within a millisecond; 12 of 16 such runs side by side did).
        drop(pacer);
        let measured = meter.finish(cfg.scenario.robots.count, procs.agents.len());
        measured.write(&cfg.out);
        if matches!(outcome, Ok(Ended::Interrupted)) {
            procs.stop_interrupted().await;
        } else {
            procs.stop_all().await;
        }
        children.remove_socket();
        measured
    }
}

/// How long the start waits for the world's liveliness token. It guards against a world
/// that never comes up (alive, but stuck before it takes joins; one that exits is
/// reported at once, `world_ready`), not against a slow one, which only delays the run.
/// A world declares 3 keys per robot before its token (about 8 s at 10 000 robots, a
/// release build on an idle two-core machine), and a debug build beside many tests at
/// load average 25 once took over the 60 s + 10 ms per robot this was, with one robot.
/// Ten minutes, plus 100 ms per robot (over 100 times the idle cost of its keys), leaves
/// such a machine ten times that margin and still ends a stuck start.
fn world_token_bound(robots: u32) -> Duration {
    Duration::from_secs(600) + Duration::from_millis(100) * robots
}

/// Waits for `token` (the world's liveliness token on the bus) at most `within`; fails
/// at once if the world exits meanwhile, with its last lines, or on a stop signal.
async fn world_ready(
    token: impl std::future::Future<Output = Result<()>>,
    within: Duration,
    world: &mut Proc,
    interrupted: &CancellationToken,
) -> Result<()> {
    tokio::select! {
        ready = tokio::time::timeout(within, token) => ready.map_err(|_| {
            anyhow!(
                "the world did not declare its liveliness token within {} s",
                within.as_secs()
            )
        })?,
        status = world.child.wait() => {
            let how = match status {
                Ok(s) => format!("exited with {s}"),
                Err(e) => format!("could not be waited for ({e})"),
            };
            bail!(
                "the world {how} before it declared its liveliness token; last lines of {}:\n{}",
                world.log.display(),
                world.tail(15)
            )
        }
        _ = interrupted.cancelled() => Err(stopped_by_signal()),
    }
}

/// Starts the monitor, then the agent processes in id order; if one cannot be started, or
/// `interrupted` is cancelled meanwhile, stops what was started.
async fn start_monitor_and_agents(
    children: &Children<'_>,
    mut world: Proc,
    pacer: &mut Pacer,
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

/// How a watched run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Ended {
    /// The world ended and the monitor wrote its files.
    Complete,
    /// SIGINT, SIGTERM or SIGHUP: the children are still running, to be stopped in the
    /// order that records where the run stood (`Procs::stop_interrupted`).
    Interrupted,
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
        children: &mut Children<'_>,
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
    use crate::launch::proc::Kind;

    /// A child that runs `sh -c script` as the world, logging into `dir`.
    fn world(dir: &std::path::Path, script: &str) -> Proc {
        Proc::spawn(
            std::path::Path::new("/bin/sh"),
            "world".to_owned(),
            &["-c".to_owned(), script.to_owned()],
            dir.join("world.log"),
            Kind::Role,
            false,
        )
        .expect("spawns")
    }

    /// A world that ends before it takes joins fails the start as soon as it ends, with
    /// what it said, instead of after the token's bound (minutes). The test's own bound
    /// only keeps a failure from hanging.
    #[tokio::test]
    async fn a_world_that_exits_before_its_token_fails_the_start_with_its_last_words() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut world = world(dir.path(), "echo 'cannot declare the keys' >&2; exit 3");
        let never = std::future::pending::<Result<()>>();
        let go = CancellationToken::new();
        let waited = world_ready(never, Duration::from_secs(3600), &mut world, &go);
        let e = tokio::time::timeout(Duration::from_secs(120), waited)
            .await
            .expect("the start ends when the world does")
            .expect_err("the world is gone");
        let e = format!("{e:#}");
        assert!(
            e.contains(
                "the world exited with exit status: 3 before it declared its liveliness token"
            ),
            "{e}"
        );
        assert!(e.contains("cannot declare the keys"), "{e}");
    }

    /// A world that lives on but never declares its token ends the start at the bound,
    /// which names what it waited for.
    #[tokio::test]
    async fn a_world_that_never_declares_its_token_is_reported_at_the_bound() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut world = world(dir.path(), "sleep 600");
        let never = std::future::pending::<Result<()>>();
        let e = world_ready(
            never,
            Duration::from_secs(1),
            &mut world,
            &CancellationToken::new(),
        )
        .await
        .expect_err("no token");
        assert_eq!(
            e.to_string(),
            "the world did not declare its liveliness token within 1 s"
        );
        world.stop(Duration::from_secs(5)).await;
    }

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
