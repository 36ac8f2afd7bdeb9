//! Each role's entry point (`world`, `agent`, `monitor`): a validated configuration in, a
//! Zenoh session opened, the role's shell run until it finishes or a signal arrives, the
//! session closed. No flag is checked here (`config.rs` did that) and no role logic lives
//! here (the shells own it).

use std::future::Future;
use std::time::Duration;

use anyhow::{Context, Result};
use nodswarm_agent_bus::host::Outcome;
use nodswarm_agent_bus::shell::{AgentError, AgentOptions};
use nodswarm_monitor_bus::shell::MonitorOptions;
use nodswarm_world_bus::persist::Store;
use nodswarm_world_bus::shell::WorldOptions;
use nodswarm_world_core::World;
use tokio_util::sync::CancellationToken;
use tracing::info;

use crate::config::{AgentConfig, MonitorConfig, WorldConfig, WorldStart};
use crate::error::UsageError;

/// The process's one token cancelled by SIGINT or SIGTERM. Installing a handler takes the
/// signals' default action away for the rest of the process, so every caller (a command
/// that runs several swarms, `bench scale`) shares the first one: once cancelled, it stays
/// cancelled.
pub(crate) fn shutdown_on_signals() -> Result<CancellationToken> {
    use tokio::signal::unix::{signal, SignalKind};
    static TOKEN: std::sync::OnceLock<CancellationToken> = std::sync::OnceLock::new();
    if let Some(token) = TOKEN.get() {
        return Ok(token.clone());
    }
    let token = CancellationToken::new();
    let mut term = signal(SignalKind::terminate()).context("installing the SIGTERM handler")?;
    let mut int = signal(SignalKind::interrupt()).context("installing the SIGINT handler")?;
    let t = token.clone();
    tokio::spawn(async move {
        tokio::select! {
            _ = term.recv() => {}
            _ = int.recv() => {}
        }
        t.cancel();
    });
    Ok(TOKEN.get_or_init(|| token).clone())
}

/// Installs the signal handlers, opens a session on `config`, runs `shell` on it and
/// closes the session, whatever `shell` returned.
async fn with_session<T, F, Fut>(config: zenoh::Config, shell: F) -> Result<T>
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
    let session = zenoh::open(config)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))
        .context("opening the Zenoh session")?;
    let result = shell(session.clone(), shutdown).await;
    let _ = session.close().await;
    Ok(result)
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
            let store = match state_dir {
                Some(dir) => Store::create(dir, cfg.durable)
                    .map_err(|e| UsageError(format!("--state-dir: {e}")))?,
                None => Store::in_memory(),
            };
            let mut world = World::new(scenario);
            world.set_run_id(nodswarm_protocol::wall::session_token());
            Ok((world, store, false))
        }
    }
}

pub(crate) async fn world(cfg: WorldConfig) -> Result<()> {
    let (world, store, resumed) = open_world(&cfg)?;
    let opts = WorldOptions {
        keys: cfg.keys,
        clock: cfg.clock.world_clock(),
        join_timeout: Duration::from_secs_f64(cfg.clock.join_timeout_s),
        wait_for_monitor: cfg.wait_monitor,
        state_every: 1,
        linger: Duration::from_secs(5),
        resume_grace: Duration::from_secs_f64(cfg.resume_grace_s),
        inbox: cfg.inbox,
    };
    let state = with_session(cfg.zenoh, |session, shutdown| {
        let scenario = world.scenario();
        info!(
            scenario = scenario.name,
            robots = scenario.robots.count,
            seed = scenario.seed,
            resumed,
            tick = world.tick(),
            "world up"
        );
        nodswarm_world_bus::shell::run(world, store, resumed, session, opts, shutdown)
    })
    .await?
    .context("world")?;
    info!(ticks = state.tick, "world done");
    Ok(())
}

/// Runs the agents of `cfg.ids` in this process, each its own task on one session
/// (`nodswarm_agent_bus::host`), until every one has ended. It fails if any agent failed,
/// naming each; a refusal by the world is bad input (exit 2) when it is every failure.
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
    };
    if ids.len() > 1 {
        info!(agents = ?ids, "hosting {} agents", ids.len());
    }
    let outcomes = with_session(zenoh, |session, shutdown| async move {
        nodswarm_agent_bus::host::run_all(&session, ids, options, &shutdown).await
    })
    .await?;
    let mut failures = Vec::new();
    let mut all_refused = true;
    for (id, outcome) in outcomes {
        match outcome {
            Outcome::Ended(exit) => info!(agent = id, ?exit, "agent done"),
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
    let summary = with_session(cfg.zenoh, |session, shutdown| {
        nodswarm_monitor_bus::shell::run(session, opts, shutdown)
    })
    .await?
    .context("monitor")?;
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
