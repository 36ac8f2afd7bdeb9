//! `nodswarm bench ...`, two benchmarks that print figures: `filter`, how the world step
//! with collision avoidance, the filter and the closest pair grow with the number of
//! robots at the default scenario's density (per-tick medians), and `checkpoint`, what the world's
//! per-tick commit (event log and checkpoint) costs against the tick itself. Both run the
//! cores in this process, with no bus; the flags are in `cli/bench.rs`.

use std::time::Instant;

use anyhow::Result;
use nalgebra::Vector2;
use nodswarm_world_core::safety::{closest_pair, filter, SafetyParams};

use crate::cli::bench::{BenchCommand, CheckpointBenchArgs, FilterBenchArgs};
use crate::error::UsageError;

pub fn run(cmd: BenchCommand) -> Result<()> {
    match cmd {
        BenchCommand::Filter(a) => filter_bench(&a),
        BenchCommand::Checkpoint(a) => checkpoint_bench(&a),
    }
}

/// The upper median of a non-empty sample.
fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn checkpoint_bench(a: &CheckpointBenchArgs) -> Result<()> {
    use nodswarm_agent_core::AgentCore;
    use nodswarm_world_bus::persist::Store;
    use nodswarm_world_core::{Scenario, World};
    if a.robots
        .iter()
        .any(|n| *n == 0 || *n > nodswarm_world_core::scenario::MAX_ROBOTS)
        || a.ticks == 0
    {
        return Err(UsageError("--robots: 1 to 10000 each; --ticks: at least 1".into()).into());
    }
    let base = a.dir.clone().unwrap_or_else(|| {
        std::env::temp_dir().join(format!("nodswarm-bench-{}", std::process::id()))
    });
    println!(
        "{:>8} {:>14} {:>14} {:>16} {:>8}",
        "robots", "tick us", "commit us", "checkpoint KiB", "ratio"
    );
    for &n in &a.robots {
        let mut scenario = Scenario::default_scenario();
        scenario.robots.count = n;
        let mut world = World::new(&scenario);
        let dir = base.join(format!("robots-{n}"));
        let _ = std::fs::remove_dir_all(&dir);
        let mut store = Store::create(&dir, a.durable).map_err(anyhow::Error::msg)?;
        let mut agents: Vec<AgentCore> = (0..n)
            .map(|id| {
                let (grant, _) = world
                    .join(id, crate::sim::in_process(id), u64::from(id) + 1, false)
                    .map_err(|e| anyhow::anyhow!("{e}"))?;
                Ok(AgentCore::new(&grant)?)
            })
            .collect::<Result<_>>()?;
        let (mut tick_us, mut commit_us) = (Vec::new(), Vec::new());
        for _ in 0..a.ticks.min(scenario.ticks()) {
            let t0 = Instant::now();
            let mut events = world.begin_tick();
            let commands = agents
                .iter_mut()
                .enumerate()
                .map(|(id, agent)| {
                    world
                        .observation(id as u32)
                        .map(|o| Ok(agent.step(&o)?.velocity))
                        .transpose()
                })
                .collect::<Result<Vec<_>>>()?;
            events.extend(world.end_tick(&commands));
            let t1 = Instant::now();
            store.commit(&world, &events).map_err(anyhow::Error::msg)?;
            let t2 = Instant::now();
            tick_us.push((t1 - t0).as_secs_f64() * 1e6);
            commit_us.push((t2 - t1).as_secs_f64() * 1e6);
        }
        let size = std::fs::metadata(dir.join("world-a.snap")).map_or(0, |m| m.len());
        let (t, c) = (median(tick_us), median(commit_us));
        println!(
            "{n:>8} {t:>14.1} {c:>14.1} {:>16.1} {:>8.2}",
            size as f64 / 1024.0,
            c / t
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
    let _ = std::fs::remove_dir_all(&base);
    Ok(())
}

/// Per size: the default scenario with the filter on, at its own density; after the
/// warm-up, each measured tick times the closest pair and the filter on the tick's
/// positions and commands (as the world would call them), then the world's whole step
/// (`end_tick`: clip, filter, integrate, pickups, closest pair), and the agents' steps.
fn filter_bench(a: &FilterBenchArgs) -> Result<()> {
    use nodswarm_agent_core::AgentCore;
    use nodswarm_world_core::{Scenario, World};
    let mut base = Scenario::default_scenario();
    base.safety.enabled = true;
    if a.robots.is_empty()
        || a.robots
            .iter()
            .any(|n| *n == 0 || *n > nodswarm_world_core::scenario::MAX_ROBOTS)
        || a.ticks == 0
        || a.warmup.saturating_add(a.ticks) > base.ticks()
    {
        return Err(UsageError(format!(
            "--robots: 1 to 10000 each; --ticks: at least 1; --warmup + --ticks: at most {}",
            base.ticks()
        ))
        .into());
    }
    println!(
        "{:>8} {:>10} {:>16} {:>12} {:>14} {:>16} {:>12}",
        "robots",
        "arena m",
        "closest pair us",
        "filter us",
        "world step us",
        "world steps/s",
        "agents us"
    );
    for &n in &a.robots {
        let scenario = base
            .at_density(n)
            .map_err(|e| UsageError(format!("scenario at {n} robots: {e}")))?;
        let mut world = World::new(&scenario);
        let mut agents: Vec<AgentCore> = (0..n)
            .map(|id| {
                let (grant, _) = world
                    .join(id, crate::sim::in_process(id), u64::from(id) + 1, false)
                    .map_err(|e| anyhow::anyhow!("{e}"))?;
                Ok(AgentCore::new(&grant)?)
            })
            .collect::<Result<_>>()?;
        let s = scenario.safety;
        let params = SafetyParams {
            safety_radius_m: s.safety_radius_m,
            barrier_gain: s.barrier_gain,
            class_k: s.class_k,
            sensing_radius_m: s.sensing_radius_m,
            arena: Some((scenario.arena.half_width_m, scenario.arena.half_height_m)),
        };
        let speeds: Vec<f64> = (0..n).map(|id| scenario.speed_max_for(id)).collect();
        let (mut pair_us, mut filter_us, mut step_us, mut agents_us) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for tick in 0..a.warmup + a.ticks {
            world.begin_tick();
            let t0 = Instant::now();
            let commands = agents
                .iter_mut()
                .enumerate()
                .map(|(id, agent)| {
                    world
                        .observation(id as u32)
                        .map(|o| Ok(agent.step(&o)?.velocity))
                        .transpose()
                })
                .collect::<Result<Vec<_>>>()?;
            let agents_s = t0.elapsed().as_secs_f64();
            let measured = tick >= a.warmup;
            if measured {
                let state = world.snapshot();
                let pos: Vec<Vector2<f64>> = state.robots.iter().map(|r| r.position).collect();
                let cmd: Vec<_> = commands.iter().map(|c| c.unwrap_or_default()).collect();
                let active: Vec<bool> = commands.iter().map(Option::is_some).collect();
                let t1 = Instant::now();
                std::hint::black_box(closest_pair(&pos, params.sensing_radius_m));
                let t2 = Instant::now();
                std::hint::black_box(filter(&params, &pos, &cmd, &speeds, &active));
                let t3 = Instant::now();
                pair_us.push((t2 - t1).as_secs_f64() * 1e6);
                filter_us.push((t3 - t2).as_secs_f64() * 1e6);
                agents_us.push(agents_s * 1e6);
            }
            let t4 = Instant::now();
            world.end_tick(&commands);
            if measured {
                step_us.push(t4.elapsed().as_secs_f64() * 1e6);
            }
        }
        let step = median(step_us);
        println!(
            "{n:>8} {:>10} {:>16.1} {:>12.1} {step:>14.1} {:>16.1} {:>12.1}",
            format!(
                "{:.1}x{:.1}",
                2.0 * scenario.arena.half_width_m,
                2.0 * scenario.arena.half_height_m
            ),
            median(pair_us),
            median(filter_us),
            1e6 / step,
            median(agents_us)
        );
    }
    Ok(())
}
