//! Robot-steps per second of the environment against the one-process loop, on the
//! default scenario (12 robots): the sim loop (`Swarm` with hooks that do nothing) on one
//! core and on every core, `Env` stepped by NOD's `PolicyAgent`s on one core, and
//! `VecEnv` at 1, 64 and 1 024 worlds on fixed actions (the environment's cost alone, as
//! under a learned policy evaluated elsewhere). Run it in release:
//! `cargo run --release -p nodswarm-lab --example env_bench`.

use std::time::Instant;

use anyhow::Result;
use nodswarm_lab::env::{Control, Env, Observations, PolicyAgent, VecEnv};
use nodswarm_lab::swarm::{Hooks, Swarm};
use nodswarm_protocol::WorldEvent;
use nodswarm_world_core::Scenario;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

/// Hooks that do nothing: the loop's own cost.
struct Quiet;

impl Hooks for Quiet {
    fn on_event(&mut self, _event: WorldEvent) -> Result<()> {
        Ok(())
    }
}

/// One whole run of the sim loop (runs with seeds 0, 1, ... in every case); returns its
/// robot-steps.
fn sim_run(s: &Scenario) -> Result<u64> {
    let (mut swarm, _) = Swarm::join(s)?;
    swarm.run(u64::MAX, &mut Quiet)?;
    Ok(swarm.world().tick() * u64::from(s.robots.count))
}

/// One whole episode of `Env` with `seed` under NOD's agents; returns its robot-steps.
fn env_run(env: &mut Env, seed: u64) -> Result<u64> {
    let mut obs: Observations = env.reset(Some(seed), None)?;
    let mut agents = PolicyAgent::for_every_robot(env, None)?;
    let n = env.n_robots();
    let mut actions = vec![0.0; 2 * n];
    let mut steps = 0;
    while !env.is_over() {
        for (id, agent) in agents.iter_mut().enumerate() {
            if obs.observed[id] {
                actions[2 * id..2 * id + 2].copy_from_slice(&agent.act(obs.of(id))?);
            }
        }
        obs = env.step(&actions)?.observations;
        steps += n as u64;
    }
    Ok(steps)
}

fn report(what: &str, robot_steps: u64, started: Instant) {
    let s = started.elapsed().as_secs_f64();
    println!(
        "{what:<44} {:>12.0} robot-steps/s  ({:.3} us per robot-step, {robot_steps} in {s:.2} s)",
        robot_steps as f64 / s,
        1e6 * s / robot_steps as f64
    );
}

fn main() -> Result<()> {
    let s = Scenario::default_scenario();
    let threads = rayon::current_num_threads();
    println!(
        "scenario {:?}: {} robots, {} ticks; {threads} threads",
        s.name,
        s.robots.count,
        s.ticks()
    );

    let runs = 10;
    let started = Instant::now();
    let mut total = 0;
    for seed in 0..runs {
        total += sim_run(&Scenario { seed, ..s.clone() })?;
    }
    report("sim loop, 1 core", total, started);

    let started = Instant::now();
    let total: u64 = (0..runs * threads as u64)
        .into_par_iter()
        .map(|seed| {
            let mut t = s.clone();
            t.seed = seed;
            sim_run(&t)
        })
        .sum::<Result<u64>>()?;
    report(
        &format!("sim loop, {threads} worlds at once"),
        total,
        started,
    );

    let mut env = Env::new(&s, Control::Velocity)?;
    let started = Instant::now();
    let mut total = 0;
    for seed in 0..runs {
        total += env_run(&mut env, seed)?;
    }
    report("Env + NOD PolicyAgents, 1 core", total, started);

    for num_envs in [1usize, 64, 1024] {
        let mut vec = VecEnv::new(&s, Control::Velocity, num_envs, None)?;
        let n = vec.n_robots();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let v = s.robots.speed_max_mps;
        let actions: Vec<f64> = (0..num_envs * n * 2)
            .map(|_| rng.random_range(-v..=v))
            .collect();
        // About 3 million robot-steps each (autoresets included where episodes end).
        let steps = 3_000_000 / (num_envs * n);
        let started = Instant::now();
        for _ in 0..steps {
            vec.step(&actions)?;
        }
        report(
            &format!("VecEnv, {num_envs} worlds, fixed actions"),
            (steps * num_envs * n) as u64,
            started,
        );
    }
    Ok(())
}
