//! `VecEnv`: `num_envs` independent worlds of one scenario stepped in one call, on every
//! core (rayon), with flat row-major buffers: observations `(num_envs, n_robots,
//! OBSERVATION_DIM)`, actions `(num_envs, n_robots, action_dim)`, and one value per robot
//! `(num_envs, n_robots)` for the rest.
//!
//! Autoreset follows Gymnasium's `NEXT_STEP` mode: the step at which a world's episode
//! ends (its duration reached, or every robot killed) returns that episode's last
//! observations, rewards and flags; the next `step` call resets that world instead of
//! stepping it, ignoring its actions, and returns its first observations with rewards 0,
//! no flag set, and `autoreset` true for it. Episode `e` of world `i` has the seed
//! `episode_seed(base_seed, i, e)`, so a run of the vector is a function of its base seed
//! and its actions.

use anyhow::{ensure, Result};
use nodswarm_world_core::Scenario;
use rayon::prelude::*;

use super::spaces::OBSERVATION_DIM;
use super::{Control, Env, StepOut};

/// The seed of episode `episode` of world `env` in a vector with `base_seed`: a
/// SplitMix64 hash of the three, so that no two (world, episode) pairs share a stream by
/// construction, and the same on every platform.
pub fn episode_seed(base_seed: u64, env: usize, episode: u64) -> u64 {
    let mut h = splitmix64(base_seed);
    h = splitmix64(h ^ env as u64);
    splitmix64(h ^ episode)
}

fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The buffers one step (or reset) of a `VecEnv` fills.
#[derive(Debug, Clone, PartialEq)]
pub struct VecBuffers {
    /// `(num_envs, n_robots, OBSERVATION_DIM)`.
    pub observations: Vec<f64>,
    /// `(num_envs, n_robots)`: whether the robot received its observation this tick.
    pub observed: Vec<bool>,
    /// `(num_envs, n_robots)`: pieces picked up in the step.
    pub rewards: Vec<f64>,
    /// `(num_envs, n_robots)`.
    pub terminated: Vec<bool>,
    /// `(num_envs, n_robots)`.
    pub truncated: Vec<bool>,
    /// `(num_envs,)`: the world was reset by this step (its actions ignored).
    pub autoreset: Vec<bool>,
}

/// Many independent worlds of one scenario (see the module).
#[derive(Debug)]
pub struct VecEnv {
    envs: Vec<Env>,
    base_seed: u64,
    kill_share: Option<f64>,
    episodes: Vec<u64>,
    /// Per world: its episode ended at the last step, so the next one resets it.
    pending_reset: Vec<bool>,
    n_robots: usize,
    action_dim: usize,
    buffers: VecBuffers,
}

impl VecEnv {
    /// `num_envs` worlds of `scenario` under `control`, each killing `kill_share` of its
    /// robots (if given) at half the duration, reset with seeds from the scenario's seed.
    pub fn new(
        scenario: &Scenario,
        control: Control,
        num_envs: usize,
        kill_share: Option<f64>,
    ) -> Result<Self> {
        ensure!(num_envs > 0, "a vector of no worlds");
        let first = Env::new(scenario, control)?;
        let n_robots = first.n_robots();
        let envs = vec![first; num_envs];
        let mut vec = VecEnv {
            envs,
            base_seed: scenario.seed,
            kill_share,
            episodes: vec![0; num_envs],
            pending_reset: vec![false; num_envs],
            n_robots,
            action_dim: control.action_dim(),
            buffers: VecBuffers {
                observations: vec![0.0; num_envs * n_robots * OBSERVATION_DIM],
                observed: vec![false; num_envs * n_robots],
                rewards: vec![0.0; num_envs * n_robots],
                terminated: vec![false; num_envs * n_robots],
                truncated: vec![false; num_envs * n_robots],
                autoreset: vec![false; num_envs],
            },
        };
        vec.reset(None)?;
        Ok(vec)
    }

    /// Resets every world to episode 0 of `seed` (the last base seed without one);
    /// returns the buffers with the first observations, rewards 0 and no flag set.
    pub fn reset(&mut self, seed: Option<u64>) -> Result<&VecBuffers> {
        if let Some(s) = seed {
            self.base_seed = s;
        }
        self.episodes.fill(0);
        self.pending_reset.fill(true);
        self.for_each_world(&[], true)?;
        self.buffers.autoreset.fill(false);
        Ok(&self.buffers)
    }

    /// Steps every world on its slice of `actions` (`(num_envs, n_robots, action_dim)`),
    /// resetting those whose episode ended at the last step instead (see the module).
    pub fn step(&mut self, actions: &[f64]) -> Result<&VecBuffers> {
        let expected = self.envs.len() * self.n_robots * self.action_dim;
        ensure!(
            actions.len() == expected,
            "{} action values, expected {} worlds x {} robots x {}",
            actions.len(),
            self.envs.len(),
            self.n_robots,
            self.action_dim
        );
        self.for_each_world(actions, false)?;
        Ok(&self.buffers)
    }

    /// Each world in parallel: reset if pending (from episode 0 if `restart`, else the
    /// next), else stepped on its actions.
    fn for_each_world(&mut self, actions: &[f64], restart: bool) -> Result<()> {
        let (n, a) = (self.n_robots, self.action_dim);
        let (base_seed, kill_share) = (self.base_seed, self.kill_share);
        let b = &mut self.buffers;
        self.envs
            .par_iter_mut()
            .enumerate()
            .zip(self.episodes.par_iter_mut())
            .zip(self.pending_reset.par_iter_mut())
            .zip(b.observations.par_chunks_mut(n * OBSERVATION_DIM))
            .zip(b.observed.par_chunks_mut(n))
            .zip(b.rewards.par_chunks_mut(n))
            .zip(b.terminated.par_chunks_mut(n))
            .zip(b.truncated.par_chunks_mut(n))
            .zip(b.autoreset.par_iter_mut())
            .try_for_each(
                |(((((((((i, env), episode), pending), obs), seen), rew), term), trunc), auto)| {
                    if *pending {
                        if !restart {
                            *episode += 1;
                        }
                        let seed = episode_seed(base_seed, i, *episode);
                        env.reset_into(seed, kill_share, obs, seen)?;
                        rew.fill(0.0);
                        term.fill(false);
                        trunc.fill(false);
                        *auto = true;
                        *pending = false;
                    } else {
                        let out = StepOut {
                            observations: obs,
                            observed: seen,
                            rewards: rew,
                            terminated: term,
                            truncated: trunc,
                        };
                        env.step_into(&actions[i * n * a..(i + 1) * n * a], out)?;
                        *auto = false;
                        *pending = env.is_over();
                    }
                    Ok(())
                },
            )
    }

    pub fn num_envs(&self) -> usize {
        self.envs.len()
    }

    pub fn n_robots(&self) -> usize {
        self.n_robots
    }

    /// The buffers of the last reset or step.
    pub fn buffers(&self) -> &VecBuffers {
        &self.buffers
    }

    /// World `i` as it stands.
    pub fn env(&self, i: usize) -> Option<&Env> {
        self.envs.get(i)
    }

    /// The episode world `i` is in (0 after a reset).
    pub fn episode(&self, i: usize) -> Option<u64> {
        self.episodes.get(i).copied()
    }
}
