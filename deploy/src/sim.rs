//! `nodswarm sim`: the world core and every agent core in one process, no bus. Agents
//! join in id order, then each tick every agent steps on its observation and the world
//! steps on all commands, exactly as the lockstep world does over Zenoh; the same
//! aggregator writes the same files. It is the reference that `run` must equal.

use std::time::Instant;

use anyhow::{Context, Result};
use nodswarm_agent::AgentCore;
use nodswarm_monitor::aggregate::WallClock;
use nodswarm_monitor::Aggregator;
use nodswarm_world::{Scenario, World};

use crate::cli::SimArgs;

/// Runs `scenario` to its end; returns the aggregate and the wall-clock figures.
pub fn simulate(
    scenario: &Scenario,
    sample_every_s: f64,
    trajectory_every_ticks: u64,
) -> Result<(Aggregator, WallClock)> {
    let mut world = World::new(scenario);
    let mut agg = Aggregator::new(sample_every_s, trajectory_every_ticks);
    let mut agents = Vec::with_capacity(scenario.robots.count as usize);
    for id in 0..world.robot_count() {
        // One process: no pid per agent, and sessions need not be secret.
        let (grant, event) = world
            .join(id, 0, u64::from(id) + 1)
            .map_err(anyhow::Error::msg)
            .with_context(|| format!("joining agent {id}"))?;
        if let Some(e) = event {
            agg.on_event(e);
        }
        agents.push(AgentCore::new(&grant));
    }
    for e in world.initial_trash_events() {
        agg.on_event(e);
    }
    agg.on_state(world.snapshot());
    let started = Instant::now();
    let mut commands = vec![None; agents.len()];
    while !world.is_finished() {
        for e in world.begin_tick() {
            agg.on_event(e);
        }
        for (id, agent) in agents.iter_mut().enumerate() {
            commands[id] = world.observation(id as u32).map(|obs| {
                let decision = agent.step(&obs);
                if obs.tick % u64::from(scenario.telemetry_every) == 0 {
                    agg.on_telemetry(decision.telemetry);
                }
                decision.velocity
            });
        }
        for e in world.end_tick(&commands) {
            agg.on_event(e);
        }
        agg.on_state(world.snapshot());
    }
    let elapsed_s = started.elapsed().as_secs_f64();
    let ticks = world.tick() as f64;
    Ok((
        agg,
        WallClock {
            elapsed_s,
            ticks_per_s: if elapsed_s > 0.0 {
                ticks / elapsed_s
            } else {
                0.0
            },
        },
    ))
}

pub fn run(args: SimArgs) -> Result<()> {
    let scenario = args.scenario.resolve()?;
    let out = crate::cli::out_dir(args.out.as_ref(), &scenario, "-sim");
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    std::fs::write(
        out.join("scenario.toml"),
        toml::to_string(&scenario).context("serializing the scenario")?,
    )
    .context("writing scenario.toml")?;
    let (agg, wall) = simulate(&scenario, 1.0, args.trajectory_every)?;
    let summary = agg.summary(wall).context("no state")?;
    nodswarm_monitor::shell::write_outputs(&out, &agg, &summary)?;
    crate::report::write(&out, &scenario, &summary).context("writing the report")?;
    crate::launcher::print_summary(&summary, &out);
    Ok(())
}
