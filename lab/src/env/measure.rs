//! Robot-steps per second of the one-process loop and of the environment, for the
//! benchmarks (the lab's `env_bench` example and the Python package's `nodswarm.bench`):
//! the loops are here once so that both measure the same thing.
//!
//! - `sim_loop`: whole runs of the reference loop (`Swarm`, hooks that do nothing), one
//!   run per thread at a time, seeds 0, 1, ...;
//! - `env_with_agents`: whole episodes of `Env` under velocity control, each robot driven
//!   by its `PolicyAgent`, on the calling thread;
//! - `vec_env`: `VecEnv` stepped on one fixed action array (velocities drawn once in the
//!   speed limit, or patch choices), autoresets included, after `WARM_UP_STEPS`.

use std::time::Instant;

use anyhow::{Context, Result};
use nodswarm_protocol::{Policy, WorldEvent};
use nodswarm_world_core::Scenario;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::{Control, Env, PolicyAgent, VecEnv};
use crate::swarm::{Hooks, Swarm};

/// Steps of a new vector taken before the clock starts: its first steps also touch its
/// memory for the first time.
pub const WARM_UP_STEPS: u64 = 10;

/// What a measurement did and how long it took.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rate {
    /// Robot-steps done: robots times ticks, summed over worlds.
    pub robot_steps: u64,
    pub seconds: f64,
}

impl Rate {
    fn since(robot_steps: u64, started: Instant) -> Rate {
        Rate {
            robot_steps,
            seconds: started.elapsed().as_secs_f64(),
        }
    }

    pub fn per_second(&self) -> f64 {
        self.robot_steps as f64 / self.seconds
    }

    /// Microseconds per robot-step.
    pub fn us_per_robot_step(&self) -> f64 {
        1e6 * self.seconds / self.robot_steps as f64
    }
}

/// Hooks that do nothing: the loop's own cost.
struct Quiet;

impl Hooks for Quiet {
    fn on_event(&mut self, _event: WorldEvent) -> Result<()> {
        Ok(())
    }
}

/// One whole run of the reference loop on `scenario`; its robot-steps.
fn sim_run(scenario: &Scenario) -> Result<u64> {
    let (mut swarm, _) = Swarm::join(scenario)?;
    swarm.run(u64::MAX, &mut Quiet)?;
    Ok(swarm.world().tick() * u64::from(scenario.robots.count))
}

/// `runs` whole runs of the reference loop (seeds 0 .. runs) on a pool of `threads`
/// threads, each run on one thread.
pub fn sim_loop(scenario: &Scenario, runs: u64, threads: usize) -> Result<Rate> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .context("a thread pool for the sim loop")?;
    let started = Instant::now();
    let steps = pool.install(|| {
        (0..runs)
            .into_par_iter()
            .map(|seed| {
                sim_run(&Scenario {
                    seed,
                    ..scenario.clone()
                })
            })
            .sum::<Result<u64>>()
    })?;
    Ok(Rate::since(steps, started))
}

/// `runs` whole episodes (seeds 0 .. runs) of `Env` under velocity control, every robot
/// driven by its agent core under `policy` (the scenario's without one).
pub fn env_with_agents(scenario: &Scenario, runs: u64, policy: Option<Policy>) -> Result<Rate> {
    let mut env = Env::new(scenario, Control::Velocity)?;
    let n = env.n_robots();
    let mut actions = vec![0.0; 2 * n];
    let started = Instant::now();
    let mut steps = 0;
    for seed in 0..runs {
        let mut obs = env.reset(Some(seed), None)?;
        let mut agents = PolicyAgent::for_every_robot(&env, policy)?;
        while !env.is_over() {
            for (id, agent) in agents.iter_mut().enumerate() {
                if obs.observed[id] {
                    actions[2 * id..2 * id + 2].copy_from_slice(&agent.act(obs.of(id))?);
                }
            }
            obs = env.step(&actions)?.observations;
            steps += n as u64;
        }
    }
    Ok(Rate::since(steps, started))
}

/// `steps` steps of a `VecEnv` of `num_envs` worlds under `control` on one fixed action
/// array, drawn once from seed 1: velocities within the speed limit (the environment's
/// cost alone, as under a policy evaluated elsewhere), or patch choices (each robot then
/// driven by its committed agent core, in Rust).
pub fn vec_env(scenario: &Scenario, control: Control, num_envs: usize, steps: u64) -> Result<Rate> {
    let mut vec = VecEnv::new(scenario, control, num_envs, None)?;
    let n = vec.n_robots();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let v = scenario.robots.speed_max_mps;
    let actions: Vec<f64> = (0..num_envs * n * control.action_dim())
        .map(|_| match control {
            Control::Velocity => rng.random_range(-v..=v),
            Control::Patch => f64::from(rng.random_range(1u8..=2)),
        })
        .collect();
    for _ in 0..WARM_UP_STEPS {
        vec.step(&actions)?;
    }
    let started = Instant::now();
    for _ in 0..steps {
        vec.step(&actions)?;
    }
    Ok(Rate::since(steps * (num_envs * n) as u64, started))
}
