//! Each role's entry point (`world`, `agent`, `monitor`): a validated configuration in, a
//! Zenoh session opened, the role's shell run until it finishes or a signal arrives, the
//! session closed. Also what every role does about its life as a process: the stop
//! signals (SIGINT, SIGTERM, SIGHUP), heard while the session opens too, a router that does
//! not answer reported, and the end of a child of `nodswarm run` with its launcher. No
//! flag is checked here (`config/` did that) and no role logic lives here (the shells
//! own it).

use std::future::Future;
use std::time::Duration;

use anyhow::{Context, Result};
use nix::sys::signal::Signal;
use nodswarm_agent_bus::host::Outcome;
use nodswarm_agent_bus::shell::{AgentError, AgentOptions};
use nodswarm_monitor_bus::shell::MonitorOptions;
use nodswarm_world_bus::shell::WorldOptions;
use nodswarm_world_core::World;
use nodswarm_world_files::Store;
use tokio_util::sync::CancellationToken;
use tracing::info;

use crate::config::{AgentConfig, MonitorConfig, WorldConfig, WorldStart};
use nodswarm_lab::UsageError;

/// The environment variable in which `nodswarm run` hands each child it starts its own
/// pid (`end_with_launcher`), as `nodswarm chaos` does to each run it starts. Roles started
/// by hand or by systemd have none.
pub(crate) const LAUNCHER_PID_ENV: &str = "NODSWARM_LAUNCHER_PID";

/// For a role started by `nodswarm run`: asks the kernel to SIGKILL this process when its
/// launcher ends, however it ends (`kill -9` included, which the launcher cannot act on),
/// and fails if the launcher ended before that request was made (this process would then
/// be an orphan already). To be called first thing in `main`, before any thread exists.
///
/// SIGKILL and not SIGTERM: a child the launcher had stopped (SIGSTOP, a hang fault)
/// acts on no other signal, and a launcher that is gone reports nothing, so a role's
/// clean exit would be for no one. The kernel sends the signal when the *thread* that
/// started this process ends: the launcher starts its children from one thread that
/// lives as long as it does (`launch::proc`).
pub fn end_with_launcher() -> Result<()> {
    let Some(value) = std::env::var_os(LAUNCHER_PID_ENV) else {
        return Ok(());
    };
    let launcher: i32 = value
        .to_str()
        .and_then(|v| v.parse().ok())
        .with_context(|| format!("{LAUNCHER_PID_ENV} is not a pid: {value:?}"))?;
    nix::sys::prctl::set_pdeathsig(Signal::SIGKILL)
        .context("asking to end with the launcher (PR_SET_PDEATHSIG)")?;
    let parent = nix::unistd::getppid().as_raw();
    if parent != launcher {
        anyhow::bail!(
            "the launcher that started this process (pid {launcher}) is gone; not starting \
             ({LAUNCHER_PID_ENV} is set by `nodswarm run` for its children only)"
        );
    }
    Ok(())
}

/// For a role started by `nodswarm run`: hands the launcher `line`, the error this
/// process ends with, on stdout, which for such a role is a socket the launcher reads and
/// nothing else writes to. The launcher then knows why the role failed even when the
/// role's log could not hold the line (a full disk). Roles started otherwise print
/// nothing more.
pub fn last_words(line: &str) {
    use std::io::Write as _;
    if std::env::var_os(LAUNCHER_PID_ENV).is_some() {
        let _ = writeln!(std::io::stdout(), "{line}");
    }
}

/// The signal that cancelled `shutdown_on_signals`'s token, once one did.
static STOPPED_BY: std::sync::OnceLock<Signal> = std::sync::OnceLock::new();

/// The signal that stopped this process, if one did.
pub(crate) fn stop_signal() -> Option<Signal> {
    STOPPED_BY.get().copied()
}

/// The error of a process stopped by a signal before its end (`what` says what it
/// recorded); exit code 128 + the signal's number (SIGTERM's if none is known).
pub(crate) fn interrupted(what: impl std::fmt::Display) -> anyhow::Error {
    let signal = stop_signal().unwrap_or(Signal::SIGTERM);
    crate::error::Interrupted {
        signal,
        message: format!("interrupted by {}: {what}", signal.as_str()),
    }
    .into()
}

/// Whether `signal` was ignored when this process started (`nohup` ignores SIGHUP): the
/// kernel's `SigIgn` mask in `/proc/self/status`, read before any handler is installed.
fn ignored_at_start(signal: Signal) -> bool {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("SigIgn:"))
        .and_then(|mask| u64::from_str_radix(mask.trim(), 16).ok())
        .is_some_and(|mask| mask & (1 << (signal as i32 - 1)) != 0)
}

/// The next delivery of `signal`, or never if it has no handler.
async fn next(signal: &mut Option<tokio::signal::unix::Signal>) {
    match signal {
        Some(s) => {
            s.recv().await;
        }
        None => std::future::pending().await,
    }
}

/// The process's one token cancelled by SIGINT (Ctrl-C), SIGTERM or SIGHUP (its terminal
/// closed, its ssh session dropped; unless SIGHUP was ignored when the process started,
/// as `nohup` does, which keeps it running as asked). Installing a handler takes the
/// signals' default action away for the rest of the process, so every caller (a command
/// that runs several swarms, `bench scale`) shares the first one: once cancelled, it
/// stays cancelled. A second stop signal ends the process at once, with status 128 + the
/// signal's number, for a stop that hangs.
pub(crate) fn shutdown_on_signals() -> Result<CancellationToken> {
    use tokio::signal::unix::{signal, SignalKind};
    static TOKEN: std::sync::OnceLock<CancellationToken> = std::sync::OnceLock::new();
    if let Some(token) = TOKEN.get() {
        return Ok(token.clone());
    }
    let token = CancellationToken::new();
    let mut term = signal(SignalKind::terminate()).context("installing the SIGTERM handler")?;
    let mut int = signal(SignalKind::interrupt()).context("installing the SIGINT handler")?;
    let mut hup = if ignored_at_start(Signal::SIGHUP) {
        None
    } else {
        Some(signal(SignalKind::hangup()).context("installing the SIGHUP handler")?)
    };
    let t = token.clone();
    tokio::spawn(async move {
        let mut first = true;
        loop {
            let received = tokio::select! {
                _ = term.recv() => Signal::SIGTERM,
                _ = int.recv() => Signal::SIGINT,
                _ = next(&mut hup) => Signal::SIGHUP,
            };
            if !first {
                tracing::warn!("{received} again: exiting at once");
                std::process::exit(128 + received as i32);
            }
            first = false;
            let _ = STOPPED_BY.set(received);
            info!("{received}: stopping");
            t.cancel();
        }
    });
    Ok(TOKEN.get_or_init(|| token).clone())
}

/// How long a session may take to open before the role says that no router answers, and
/// the longest pause between two such reports (each waits twice the one before).
const FIRST_NO_ROUTER_REPORT: Duration = Duration::from_secs(1);
const MAX_NO_ROUTER_REPORT: Duration = Duration::from_secs(600);

/// Opens a session on `config`: `None` if `shutdown` fired first. A client retries its
/// router until it answers (`connect/timeout_ms` -1), which could be forever, so while it
/// waits it says so: once after `FIRST_NO_ROUTER_REPORT` with the endpoints, then at
/// doubling intervals with how long it has tried.
///
/// Zenoh 1.10's `open(..).await` blocks the thread that awaits it until the session is
/// open (its future is `ready(self.wait())`), so nothing else on that thread, a signal's
/// cancellation included, could run: it opens on a thread of its own, which a stop leaves
/// behind (the process ends without waiting for it, as it would not for a tokio blocking
/// task).
async fn open_session(
    config: zenoh::Config,
    shutdown: &CancellationToken,
) -> Result<Option<zenoh::Session>> {
    use zenoh::Wait as _;
    let endpoints = config
        .get_json("connect/endpoints")
        .unwrap_or_else(|_| "[]".to_owned());
    let (opened_tx, mut opened) = tokio::sync::oneshot::channel();
    std::thread::Builder::new()
        .name("zenoh-open".into())
        .spawn(move || {
            let _ = opened_tx.send(zenoh::open(config).wait());
        })
        .context("starting the thread that opens the Zenoh session")?;
    let started = tokio::time::Instant::now();
    let mut pause = FIRST_NO_ROUTER_REPORT;
    let mut report_at = started + pause;
    loop {
        tokio::select! {
            opened = &mut opened => {
                let session = opened
                    .context("the thread opening the Zenoh session ended")?
                    .map_err(|e| anyhow::anyhow!("{}", crate::zenoh_cfg::zenoh_message(&e)))
                    .context("opening the Zenoh session")?;
                return Ok(Some(session));
            }
            _ = shutdown.cancelled() => {
                info!("stopped before the Zenoh session opened");
                return Ok(None);
            }
            _ = tokio::time::sleep_until(report_at) => {
                let tried_s = started.elapsed().as_secs();
                if pause == FIRST_NO_ROUTER_REPORT {
                    tracing::warn!("no router answers at {endpoints}; still trying (Ctrl-C stops)");
                } else {
                    tracing::warn!("still no router at {endpoints} after {tried_s} s; still trying");
                }
                pause = (pause * 2).min(MAX_NO_ROUTER_REPORT);
                report_at += pause;
            }
        }
    }
}

/// Says that no router answers at `endpoints` while `session` (the world's, a router) has
/// no link to one, at the growing intervals of `open_session`, until it has.
async fn report_unlinked(session: zenoh::Session, endpoints: String) {
    let started = tokio::time::Instant::now();
    let mut pause = FIRST_NO_ROUTER_REPORT;
    loop {
        tokio::time::sleep(pause).await;
        if session.info().routers_zid().await.next().is_some() {
            return;
        }
        let tried_s = started.elapsed().as_secs();
        tracing::warn!(
            "no router answers at {endpoints} after {tried_s} s; serving this world's \
             clients meanwhile, still trying"
        );
        pause = (pause * 2).min(MAX_NO_ROUTER_REPORT);
    }
}

/// Installs the signal handlers, opens a session on `config`, runs `shell` on it and
/// closes the session, whatever `shell` returned; `None` if a signal stopped the process
/// before the session opened.
async fn with_session<T, F, Fut>(config: zenoh::Config, shell: F) -> Result<Option<T>>
where
    F: FnOnce(zenoh::Session, CancellationToken) -> Fut,
    Fut: Future<Output = T>,
{
    let shutdown = shutdown_on_signals()?;
    if !crate::zenoh_cfg::closes_dead_links_at_once() {
        tracing::warn!(
            "this binary was built outside the repository's cargo configuration: a cut link \
             can stall every session of the world's router for up to 10 s (build with \
             `cargo build` in the checkout, not `cargo install`)"
        );
    }
    let Some(session) = open_session(config, &shutdown).await? else {
        return Ok(None);
    };
    let result = shell(session.clone(), shutdown).await;
    let _ = session.close().await;
    Ok(Some(result))
}

/// The world and its store: resumed from a state folder, or new from the scenario.
fn open_world(cfg: &WorldConfig) -> Result<(World, Store, bool)> {
    match &cfg.start {
        WorldStart::Resume(dir) => {
            let (world, store) = Store::resume(dir, cfg.durable)
                .map_err(|e| UsageError(format!("--resume: {e}")))?;
            Ok((world, store, true))
        }
        WorldStart::Fresh {
            scenario,
            state_dir,
        } => {
            let mut world = World::new(scenario);
            world.set_run_id(nodswarm_protocol::wall::session_token());
            let store = match state_dir {
                Some(claim) => {
                    claim.prepare()?;
                    Store::create(claim.dir(), cfg.durable, world.run_id())
                        .map_err(|e| UsageError(format!("--state-dir: {e}")))?
                }
                None => Store::in_memory(),
            };
            Ok((world, store, false))
        }
    }
}

pub(crate) async fn world(cfg: WorldConfig) -> Result<()> {
    let (world, store, resumed) = open_world(&cfg)?;
    let report_to = cfg.realtime_report.clone();
    let opts = WorldOptions {
        keys: cfg.keys,
        clock: cfg.clock.world_clock(),
        join_timeout: Duration::from_secs_f64(cfg.clock.join_timeout_s),
        wait_for_monitor: cfg.wait_monitor,
        state_every: 1,
        linger: Duration::from_secs(5),
        resume_grace: Duration::from_secs_f64(cfg.resume_grace_s),
        await_fault_report: cfg.await_fault_report,
        inbox: cfg.inbox,
    };
    // A world that also connects (to a router on another host) runs while that router is
    // away, its own clients served; it says so until the link is up.
    let links = cfg
        .zenoh
        .get_json("connect/endpoints")
        .ok()
        .filter(|l| l != "[]");
    let Some(state) = with_session(cfg.zenoh, |session, shutdown| {
        let unlinked = links.map(|l| tokio::spawn(report_unlinked(session.clone(), l)));
        let scenario = world.scenario();
        info!(
            scenario = scenario.name,
            robots = scenario.robots.count,
            seed = scenario.seed,
            resumed,
            tick = world.tick(),
            "world up"
        );
        let run = nodswarm_world_bus::shell::run(world, store, resumed, session, opts, shutdown);
        async move {
            let state = run.await;
            if let Some(reporter) = unlinked {
                reporter.abort();
            }
            state
        }
    })
    .await?
    else {
        return Ok(());
    };
    let ran = match state {
        Err(nodswarm_world_bus::shell::WorldError::Interrupted) => {
            return Err(interrupted(
                "the world stopped at the tick it stood at, and logged it (interrupted before \
                 the run finished)",
            ));
        }
        other => other.context("world")?,
    };
    if let (Some(path), Some(lateness)) = (&report_to, &ran.lateness) {
        write_realtime_report(path, lateness)?;
    }
    info!(ticks = ran.state.tick, "world done");
    Ok(())
}

/// The realtime ticks' lateness, in `path` (`--realtime-report`).
fn write_realtime_report(
    path: &std::path::Path,
    lateness: &nodswarm_world_bus::shell::TickLateness,
) -> Result<()> {
    let report = crate::realtime_report::RealtimeReport::of(lateness);
    report
        .write(path)
        .with_context(|| format!("--realtime-report {}", path.display()))?;
    info!(
        ticks = report.ticks,
        late = report.late_ticks,
        p99_ms = report.lateness_p99_ms,
        "realtime ticks' lateness written"
    );
    Ok(())
}

/// Runs the agents of `cfg.ids` in this process, each its own task on one session
/// (`nodswarm_agent_bus::host`), until every one has ended. It fails if any agent failed,
/// naming each; a refusal by the world is bad input (exit 2) when it is every failure, and
/// an opinion that diverged is `Diverged` (exit 3), naming those agents only.
pub(crate) async fn agent(cfg: AgentConfig) -> Result<()> {
    let AgentConfig {
        ids,
        state_dir,
        null,
        keys,
        zenoh,
    } = cfg;
    let alone = ids.len() == 1;
    let options = move |id| AgentOptions {
        keys: keys.clone(),
        id,
        join_timeout: Duration::from_secs(2),
        // Short: asking a live world costs one query, and an agent continued after a hang
        // (SIGSTOP) learns within this long that it was declared dead.
        silence_before_rejoin: Duration::from_secs(1),
        state_dir: state_dir.clone(),
        null,
        express: alone,
        step_in_callback: alone,
    };
    if ids.len() > 1 {
        info!(agents = ?ids, "hosting {} agents", ids.len());
    }
    let Some(outcomes) = with_session(zenoh, |session, shutdown| async move {
        nodswarm_agent_bus::host::run_all(&session, ids, options, &shutdown).await
    })
    .await?
    else {
        return Ok(());
    };
    let mut failures = Vec::new();
    let mut diverged = Vec::new();
    let mut all_refused = true;
    for (id, outcome) in outcomes {
        match outcome {
            Outcome::Ended(exit) => info!(agent = id, ?exit, "agent done"),
            Outcome::Failed(e @ AgentError::Diverged { .. }) => diverged.push(e.to_string()),
            Outcome::Failed(e) => {
                all_refused &= matches!(e, AgentError::Refused { .. });
                failures.push(e.to_string());
            }
            Outcome::Aborted(why) => {
                all_refused = false;
                failures.push(format!("agent {id}: its task ended abnormally: {why}"));
            }
        }
    }
    if !diverged.is_empty() {
        // The scenario's failure, whatever else failed with it: the launcher reads it.
        return Err(crate::error::Diverged(diverged.join("; ")).into());
    }
    if failures.is_empty() {
        return Ok(());
    }
    let message = match failures.len() {
        1 => failures.swap_remove(0),
        n => format!("{n} agents failed: {}", failures.join("; ")),
    };
    if all_refused {
        return Err(UsageError(message).into());
    }
    Err(anyhow::anyhow!(message))
}

pub(crate) async fn monitor(cfg: MonitorConfig) -> Result<()> {
    let feed = cfg.http.as_ref().map(|_| nodswarm_monitor_web::Feed::new());
    let web = match (&cfg.http, &feed) {
        (Some(http), Some(feed)) => Some(
            crate::view::start(http.addr, nodswarm_monitor_web::Source::Live(feed.clone())).await?,
        ),
        _ => None,
    };
    let opts = MonitorOptions {
        keys: cfg.keys,
        out_dir: cfg.out,
        sample_every_s: cfg.sample_s,
        trajectory_every_ticks: cfg.trajectory_every,
        publish_every: Duration::from_secs(1),
        resume: cfg.resume,
        feed,
    };
    let Some(summary) = with_session(cfg.zenoh, |session, shutdown| {
        nodswarm_monitor_bus::shell::run(session, opts, shutdown)
    })
    .await?
    else {
        if let Some(web) = web {
            web.stop().await;
        }
        return Ok(());
    };
    let summary = summary.context("monitor")?;
    info!(finished = summary.finished, "monitor done");
    if let (Some(web), Some(http)) = (web, &cfg.http) {
        // The final frame and metrics stay up for a last look or scrape.
        if !http.linger.is_zero() {
            let shutdown = shutdown_on_signals()?;
            tokio::select! {
                _ = tokio::time::sleep(http.linger) => {}
                _ = shutdown.cancelled() => {}
            }
        }
        web.stop().await;
    }
    Ok(())
}
