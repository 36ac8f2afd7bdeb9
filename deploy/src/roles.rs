//! Each role's entry point: validated flags in, a Zenoh session opened, the role's shell
//! run until it finishes or a signal arrives, the session closed.

use std::time::Duration;

use anyhow::{Context, Result};
use tokio_util::sync::CancellationToken;
use tracing::info;

use crate::cli::{check_lease, AgentArgs, MonitorArgs, WorldArgs};
use crate::zenoh_cfg::Role;
use crate::UsageError;

/// A token cancelled by SIGINT or SIGTERM.
pub fn shutdown_on_signals() -> Result<CancellationToken> {
    use tokio::signal::unix::{signal, SignalKind};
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
    Ok(token)
}

async fn open(config: zenoh::Config) -> Result<zenoh::Session> {
    zenoh::open(config)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))
        .context("opening the Zenoh session")
}

pub async fn world(args: WorldArgs) -> Result<()> {
    args.clock.validate()?;
    crate::cli::check_resume_grace(args.resume_grace_s)?;
    let (world, store, resumed) = match &args.resume {
        Some(dir) => {
            let (world, store) = nodswarm_world_bus::persist::Store::resume(dir, args.durable)
                .map_err(|e| UsageError(format!("--resume: {e}")))?;
            (world, store, true)
        }
        None => {
            let scenario = args.scenario.resolve()?;
            let store = match &args.state_dir {
                Some(dir) => nodswarm_world_bus::persist::Store::create(dir, args.durable)
                    .map_err(|e| UsageError(format!("--state-dir: {e}")))?,
                None => nodswarm_world_bus::persist::Store::in_memory(),
            };
            let mut world = nodswarm_world_core::World::new(&scenario);
            world.set_run_id(nodswarm_protocol::wall::session_token());
            (world, store, false)
        }
    };
    let scenario = world.scenario().clone();
    let keys = args.zenoh.keys()?;
    let config = args.zenoh.config(Role::World)?;
    let clock = if args.clock.realtime {
        nodswarm_world_bus::shell::Clock::Realtime { max_age_ticks: 5 }
    } else {
        let deadline = Duration::from_millis(args.clock.deadline_ms);
        nodswarm_world_bus::shell::Clock::Lockstep {
            deadline,
            resend: (deadline / 4).max(Duration::from_millis(50)),
        }
    };
    let opts = nodswarm_world_bus::shell::WorldOptions {
        keys,
        clock,
        join_timeout: Duration::from_secs_f64(args.clock.join_timeout_s),
        wait_for_monitor: args.wait_monitor,
        state_every: 1,
        linger: Duration::from_secs(5),
        resume_grace: Duration::from_secs_f64(args.resume_grace_s),
    };
    let shutdown = shutdown_on_signals()?;
    let session = open(config).await?;
    info!(
        scenario = scenario.name,
        robots = scenario.robots.count,
        seed = scenario.seed,
        resumed,
        tick = world.tick(),
        "world up"
    );
    let result =
        nodswarm_world_bus::shell::run(world, store, resumed, session.clone(), opts, shutdown)
            .await;
    let _ = session.close().await;
    let state = result.context("world")?;
    info!(ticks = state.tick, "world done");
    Ok(())
}

pub async fn agent(args: AgentArgs) -> Result<()> {
    check_lease(args.lease_ms)?;
    let keys = args.zenoh.keys()?;
    let config = args.zenoh.config(Role::Agent {
        lease_ms: args.lease_ms,
    })?;
    let opts = nodswarm_agent_bus::shell::AgentOptions {
        keys,
        id: args.id,
        join_timeout: Duration::from_secs(2),
        // Short: asking a live world costs one query, and an agent continued after a hang
        // (SIGSTOP) learns within this long that it was declared dead.
        silence_before_rejoin: Duration::from_secs(1),
        state_dir: args.state_dir,
    };
    let shutdown = shutdown_on_signals()?;
    let session = open(config).await?;
    let result = nodswarm_agent_bus::shell::run(session.clone(), opts, shutdown).await;
    let _ = session.close().await;
    match result {
        Ok(exit) => {
            info!(agent = args.id, ?exit, "agent done");
            Ok(())
        }
        Err(e @ nodswarm_agent_bus::shell::AgentError::Refused { .. }) => {
            Err(UsageError(e.to_string()).into())
        }
        Err(e) => Err(e.into()),
    }
}

pub async fn monitor(args: MonitorArgs) -> Result<()> {
    if !(args.sample_s.is_finite() && args.sample_s > 0.0) {
        return Err(UsageError("--sample-s: must be a number > 0".into()).into());
    }
    let keys = args.zenoh.keys()?;
    let config = args.zenoh.config(Role::Client)?;
    let opts = nodswarm_monitor_bus::shell::MonitorOptions {
        keys,
        out_dir: args.out,
        sample_every_s: args.sample_s,
        trajectory_every_ticks: args.trajectory_every,
        publish_every: Duration::from_secs(1),
        resume: args.resume,
    };
    let shutdown = shutdown_on_signals()?;
    let session = open(config).await?;
    let result = nodswarm_monitor_bus::shell::run(session.clone(), opts, shutdown).await;
    let _ = session.close().await;
    let summary = result.context("monitor")?;
    info!(finished = summary.finished, "monitor done");
    Ok(())
}
