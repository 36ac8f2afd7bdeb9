//! `nodswarm bench ...`, two benchmarks that print figures: `filter`, how the
//! collision-avoidance filter's cost grows with the number of robots at a fixed density
//! (filter steps per second, median of repeats), and `checkpoint`, what the world's
//! per-tick commit (event log and checkpoint) costs against the tick itself. Both run the
//! cores in this process, with no bus; the flags are in `cli/bench.rs`.

use std::time::Instant;

use anyhow::Result;
use nalgebra::Vector2;
use nodswarm_world_core::safety::{filter, ClassK, SafetyParams};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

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

fn filter_bench(a: &FilterBenchArgs) -> Result<()> {
    if a.robots.iter().any(|n| *n == 0 || *n > 1_000_000) || a.repeats == 0 {
        return Err(UsageError("--robots: 1 to 1000000 each; --repeats: at least 1".into()).into());
    }
    if !(a.spacing_m.is_finite() && a.spacing_m > 0.15) {
        return Err(UsageError("--spacing-m: must exceed the 0.15 m safety radius".into()).into());
    }
    let p = SafetyParams {
        safety_radius_m: 0.15,
        barrier_gain: 100.0,
        class_k: ClassK::Cubic,
        sensing_radius_m: 0.5,
        arena: None,
    };
    println!(
        "{:>8} {:>14} {:>18} {:>14}",
        "robots", "steps/s", "robot-steps/s", "us/robot"
    );
    let mut base: Option<f64> = None;
    for &n in &a.robots {
        let mut rng = ChaCha8Rng::seed_from_u64(n as u64);
        let side = (n as f64).sqrt().ceil() as usize;
        let jitter = (a.spacing_m - 0.15) * 0.4;
        let pos: Vec<_> = (0..n)
            .map(|k| {
                Vector2::new(
                    (k % side) as f64 * a.spacing_m + rng.random_range(-jitter..=jitter),
                    (k / side) as f64 * a.spacing_m + rng.random_range(-jitter..=jitter),
                )
            })
            .collect();
        let cmd: Vec<_> = (0..n)
            .map(|_| Vector2::new(rng.random_range(-0.2..0.2), rng.random_range(-0.2..0.2)))
            .collect();
        let speed = vec![0.2; n];
        let active = vec![true; n];
        // Enough steps per repeat for a measurable time at every size.
        let steps = (200_000 / n).clamp(1, 2000);
        let mut rates = Vec::with_capacity(a.repeats);
        for _ in 0..a.repeats {
            let t0 = Instant::now();
            for _ in 0..steps {
                std::hint::black_box(filter(&p, &pos, &cmd, &speed, &active));
            }
            rates.push(steps as f64 / t0.elapsed().as_secs_f64());
        }
        let rate = median(rates);
        let per_robot_us = 1e6 / (rate * n as f64);
        let ratio = base.map_or(String::new(), |b| {
            format!("  (x{:.2} per robot vs the first size)", per_robot_us / b)
        });
        base.get_or_insert(per_robot_us);
        println!(
            "{n:>8} {rate:>14.1} {:>18.0} {per_robot_us:>14.3}{ratio}",
            rate * n as f64
        );
    }
    Ok(())
}
