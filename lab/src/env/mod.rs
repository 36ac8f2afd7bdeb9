//! The world of a scenario as a multi-agent environment, each robot an agent: the core a
//! Gymnasium or PettingZoo binding wraps, with no Python in it.
//!
//! - `Env`: one world. `reset` starts an episode (a seed, an optional kill share), `step`
//!   applies one action per robot and advances the world one tick. The world core steps
//!   exactly as in the one-process reference (`swarm`): kills due, `begin_tick`, the
//!   observations, `end_tick` on the commands.
//! - `spaces`: the observation and action vectors, their names and bounds.
//! - `vector`: `VecEnv`, many worlds stepped at once on every core, flat buffers.
//! - `policies`: NOD and the baselines as `PolicyAgent`s from an observation vector to a
//!   velocity action, the command the agent core would send.
//! - `measure`: robot-steps per second of the one-process loop and of these, for the
//!   benchmarks.
//!
//! An agent observes what its process receives over the bus, one `Observation` message a
//! tick, plus the efficiency q the agent core computes from those messages (`spaces`
//! lists the components). A robot whose observation the scenario's lossy links drop this
//! tick is not `observed`: its vector stays the last one it received, and its action is
//! ignored (its process would send no command), as a killed robot's is.

pub mod measure;
pub mod policies;
pub mod spaces;
pub mod vector;

#[cfg(test)]
mod tests;

use anyhow::{bail, ensure, Context, Result};
use nalgebra::Vector2;
use nodswarm_agent_core::AgentCore;
use nodswarm_protocol::{JoinGrant, Observation, PatchId, Policy};
use nodswarm_world_core::{Scenario, World};

pub use self::policies::PolicyAgent;
pub use self::spaces::{ActionSpace, ObservationSpace, OBSERVATION_DIM, OBSERVATION_NAMES};
pub use self::vector::VecEnv;
use crate::swarm::in_process;
use crate::sweep::spec::Kill;

/// What an agent's action sets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Control {
    /// The robot's planar velocity `[vx, vy]` in m/s. The world clips it to the robot's
    /// speed limit and, if the scenario enables it, filters it for safety, exactly as it
    /// does an agent's command.
    Velocity,
    /// The patch the robot works in, `1.0` or `2.0`. The robot moves as a baseline robot
    /// committed to that patch: the agent core of `Policy::Fixed` (NOD's committed motion
    /// toward waypoints drawn in the patch), switched by the choice
    /// (`AgentCore::commit_to`).
    Patch,
}

impl Control {
    /// The length of one robot's action.
    pub fn action_dim(self) -> usize {
        match self {
            Control::Velocity => 2,
            Control::Patch => 1,
        }
    }
}

/// Every robot's observation vector after a reset or a step.
#[derive(Debug, Clone, PartialEq)]
pub struct Observations {
    /// Row-major `(n_robots, OBSERVATION_DIM)`.
    pub values: Vec<f64>,
    /// Per robot: whether it received an observation this tick (false once killed, or
    /// when the lossy links dropped it; its row is then the last one it received).
    pub observed: Vec<bool>,
}

impl Observations {
    /// Robot `id`'s vector.
    pub fn of(&self, id: usize) -> &[f64] {
        &self.values[id * OBSERVATION_DIM..(id + 1) * OBSERVATION_DIM]
    }
}

/// What one step returns, one entry per robot.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    pub observations: Observations,
    /// The pieces each robot picked up in the step.
    pub rewards: Vec<f64>,
    /// Killed: true from the step after which the robot is dead, and at every step after.
    pub terminated: Vec<bool>,
    /// The scenario's duration is reached (every robot not terminated).
    pub truncated: Vec<bool>,
}

/// Where a step writes, one slot per robot (`observations`: `OBSERVATION_DIM` each).
#[derive(Debug)]
pub struct StepOut<'a> {
    pub observations: &'a mut [f64],
    pub observed: &'a mut [bool],
    pub rewards: &'a mut [f64],
    pub terminated: &'a mut [bool],
    pub truncated: &'a mut [bool],
}

/// One world of a scenario as a multi-agent environment (see the module).
#[derive(Debug, Clone)]
pub struct Env {
    scenario: Scenario,
    control: Control,
    kill_at_s: f64,
    next_seed: u64,
    seed: u64,
    world: World,
    grants: Vec<JoinGrant>,
    /// Per robot, an agent core that only senses: its telemetry's q is the observation's.
    sensors: Vec<AgentCore>,
    /// Per robot under `Control::Patch`: the committed agent core that drives it.
    drivers: Vec<AgentCore>,
    /// This tick's observation messages (`None`: not observed).
    messages: Vec<Option<Observation>>,
    values: Vec<f64>,
    commands: Vec<Option<Vector2<f64>>>,
    kill: Option<Kill>,
    over: bool,
}

impl Env {
    /// The world of `scenario` (checked), reset with the scenario's own seed and no kill;
    /// a kill drawn at a reset happens at half the duration unless `with_kill_at_s` says
    /// otherwise.
    pub fn new(scenario: &Scenario, control: Control) -> Result<Env> {
        scenario
            .validate()
            .map_err(|e| anyhow::anyhow!("{e}"))
            .context("the environment's scenario")?;
        let n = scenario.robots.count as usize;
        let mut env = Env {
            scenario: scenario.clone(),
            control,
            kill_at_s: scenario.duration_s / 2.0,
            next_seed: scenario.seed,
            seed: scenario.seed,
            world: World::new(scenario),
            grants: Vec::with_capacity(n),
            sensors: Vec::with_capacity(n),
            drivers: Vec::with_capacity(n),
            messages: vec![None; n],
            values: vec![0.0; n * OBSERVATION_DIM],
            commands: vec![None; n],
            kill: None,
            over: false,
        };
        env.start(scenario.seed, None)?;
        // The first reset without a seed starts this same episode again.
        env.next_seed = scenario.seed;
        Ok(env)
    }

    /// Kills drawn at later resets happen at `kill_at_s` (the sweep's `sweep.kill_at_s`),
    /// which must lie within the run.
    pub fn with_kill_at_s(mut self, kill_at_s: f64) -> Result<Env> {
        ensure!(
            kill_at_s.is_finite() && (0.0..self.scenario.duration_s).contains(&kill_at_s),
            "kill_at_s = {kill_at_s} lies outside the run, [0, {}) s",
            self.scenario.duration_s
        );
        self.kill_at_s = kill_at_s;
        Ok(self)
    }

    /// Starts an episode: the scenario's world with `seed` (without one: the scenario's
    /// seed at the first reset, then one more than the last episode's), and, with
    /// `kill_share`, round(share n) robots drawn from the seed removed at `kill_at_s`, as
    /// a sweep's `sweep.kill_share` removes them. Returns the first observations.
    pub fn reset(&mut self, seed: Option<u64>, kill_share: Option<f64>) -> Result<Observations> {
        self.start(seed.unwrap_or(self.next_seed), kill_share)?;
        Ok(self.observations())
    }

    /// `reset`, writing the observations into `observations` and `observed`.
    pub fn reset_into(
        &mut self,
        seed: u64,
        kill_share: Option<f64>,
        observations: &mut [f64],
        observed: &mut [bool],
    ) -> Result<()> {
        self.start(seed, kill_share)?;
        observations.copy_from_slice(&self.values);
        for (o, m) in observed.iter_mut().zip(&self.messages) {
            *o = m.is_some();
        }
        Ok(())
    }

    /// Applies `actions` (row-major `(n_robots, control.action_dim())`) for this tick and
    /// steps the world; see `Step`. The action of a robot not observed is ignored. An
    /// action that is not finite, or not a patch number under `Control::Patch`, is an
    /// error naming the robot.
    pub fn step(&mut self, actions: &[f64]) -> Result<Step> {
        let n = self.n_robots();
        let mut observations = vec![0.0; n * OBSERVATION_DIM];
        let mut observed = vec![false; n];
        let mut rewards = vec![0.0; n];
        let mut terminated = vec![false; n];
        let mut truncated = vec![false; n];
        self.step_into(
            actions,
            StepOut {
                observations: &mut observations,
                observed: &mut observed,
                rewards: &mut rewards,
                terminated: &mut terminated,
                truncated: &mut truncated,
            },
        )?;
        Ok(Step {
            observations: Observations {
                values: observations,
                observed,
            },
            rewards,
            terminated,
            truncated,
        })
    }

    /// `step`, writing into `out` (every slice one entry per robot).
    pub fn step_into(&mut self, actions: &[f64], out: StepOut<'_>) -> Result<()> {
        ensure!(
            !self.over,
            "the episode is over (seed {}): reset before stepping",
            self.seed
        );
        let dim = self.control.action_dim();
        ensure!(
            actions.len() == self.n_robots() * dim,
            "{} action values for {} robots of {dim} each",
            actions.len(),
            self.n_robots()
        );
        self.commands_of(actions)?;
        self.world.end_tick(&self.commands);
        for (id, reward) in out.rewards.iter_mut().enumerate() {
            // Not subject to the lossy links: the world's own count of the step.
            let picked = self.world.picked_last_tick(id as u32).unwrap_or(0);
            *reward = f64::from(picked);
        }
        let finished = self.world.is_finished();
        if !finished {
            self.begin_tick();
        }
        self.observe()?;
        let mut all_dead = true;
        for id in 0..self.n_robots() {
            let alive = self.world.is_alive(id as u32);
            all_dead &= !alive;
            out.terminated[id] = !alive;
            out.truncated[id] = finished && alive;
            out.observed[id] = self.messages[id].is_some();
        }
        out.observations.copy_from_slice(&self.values);
        self.over = finished || all_dead;
        Ok(())
    }

    /// The commands of this tick from `actions`: none for a robot not observed. Every
    /// observed robot's action is checked before any drives it, so that an error leaves
    /// the episode as it was.
    fn commands_of(&mut self, actions: &[f64]) -> Result<()> {
        let dim = self.control.action_dim();
        let observed = |id: usize| self.messages[id].is_some();
        for (id, action) in actions.chunks_exact(dim).enumerate() {
            if !observed(id) {
                continue;
            }
            ensure!(
                action.iter().all(|a| a.is_finite()),
                "robot {id}'s action {action:?} is not finite"
            );
            if self.control == Control::Patch {
                patch_of(action[0]).with_context(|| format!("robot {id}'s action"))?;
            }
        }
        for (id, action) in actions.chunks_exact(dim).enumerate() {
            let Some(message) = &self.messages[id] else {
                self.commands[id] = None;
                continue;
            };
            self.commands[id] = Some(match self.control {
                Control::Velocity => Vector2::new(action[0], action[1]),
                Control::Patch => {
                    let driver = &mut self.drivers[id];
                    driver
                        .commit_to(patch_of(action[0])?, message.t_s)
                        .map_err(|p| anyhow::anyhow!("a {p:?} driver cannot be committed"))?;
                    driver
                        .step(message)
                        .map_err(|e| anyhow::anyhow!("robot {id}'s driver: {e}"))?
                        .velocity
                }
            });
        }
        Ok(())
    }

    /// A new world with `seed`, every robot's agent joined, the kill drawn, the first
    /// tick begun and observed.
    fn start(&mut self, seed: u64, kill_share: Option<f64>) -> Result<()> {
        self.scenario.seed = seed;
        self.seed = seed;
        self.next_seed = seed.wrapping_add(1);
        self.kill = kill_share
            .map(|share| kill_of(&self.scenario, share, self.kill_at_s))
            .transpose()?;
        self.world = World::new(&self.scenario);
        self.grants.clear();
        self.sensors.clear();
        self.drivers.clear();
        for id in 0..self.world.robot_count() {
            let (grant, _) = self
                .world
                .join(id, in_process(id), u64::from(id) + 1, false)
                .map_err(|e| anyhow::anyhow!("joining robot {id}: {e}"))?;
            let committed = JoinGrant {
                model: nodswarm_protocol::ModelParams {
                    policy: Policy::Fixed,
                    ..grant.model
                },
                ..grant.clone()
            };
            let core = || {
                AgentCore::new(&committed).map_err(|e| anyhow::anyhow!("robot {id}'s grant: {e}"))
            };
            self.sensors.push(core()?);
            if self.control == Control::Patch {
                self.drivers.push(core()?);
            }
            self.grants.push(grant);
        }
        self.values.fill(0.0);
        self.over = false;
        self.begin_tick();
        self.observe()
    }

    /// The kills due at this tick, then the world's tick begun (as `swarm`'s tick).
    fn begin_tick(&mut self) {
        if let Some(kill) = &self.kill {
            if kill.tick <= self.world.tick() {
                for &id in &kill.ids {
                    self.world.mark_dead(id);
                }
            }
        }
        self.world.begin_tick();
    }

    /// This tick's observation messages, each sensed by its robot's sensor (for q) and
    /// written into its row; the row of a robot not observed stays.
    fn observe(&mut self) -> Result<()> {
        for id in 0..self.n_robots() {
            let message = self.world.observation(id as u32);
            if let Some(m) = &message {
                let q = self.sensors[id]
                    .step(m)
                    .map_err(|e| anyhow::anyhow!("robot {id}'s sensor: {e}"))?
                    .telemetry
                    .q;
                spaces::write_observation(
                    m,
                    q,
                    &mut self.values[id * OBSERVATION_DIM..(id + 1) * OBSERVATION_DIM],
                );
            }
            self.messages[id] = message;
        }
        Ok(())
    }

    /// The current observations (those of the last reset or step).
    pub fn observations(&self) -> Observations {
        Observations {
            values: self.values.clone(),
            observed: self.messages.iter().map(Option::is_some).collect(),
        }
    }

    /// The bounds and names of every robot's observation vector.
    pub fn observation_space(&self) -> ObservationSpace {
        ObservationSpace::of(&self.scenario)
    }

    /// The bounds and names of robot `id`'s action.
    pub fn action_space(&self, id: u32) -> ActionSpace {
        ActionSpace::of(&self.scenario, self.control, id)
    }

    pub fn n_robots(&self) -> usize {
        self.grants.len()
    }

    pub fn control(&self) -> Control {
        self.control
    }

    /// The scenario, with the seed of the current episode.
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// The seed of the current episode.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// The world core as it stands.
    pub fn world(&self) -> &World {
        &self.world
    }

    /// Robot `id`'s join grant in the current episode (for a `PolicyAgent`).
    pub fn grant(&self, id: u32) -> Option<&JoinGrant> {
        self.grants.get(id as usize)
    }

    /// Whether the episode has ended: the duration reached, or every robot killed.
    pub fn is_over(&self) -> bool {
        self.over
    }

    /// The robots the current episode's kill removes, and the tick it does.
    pub fn kill(&self) -> Option<(u64, &[u32])> {
        self.kill.as_ref().map(|k| (k.tick, &k.ids[..]))
    }
}

/// The patch an action names: 1.0 or 2.0 exactly.
fn patch_of(action: f64) -> Result<PatchId> {
    if action == 1.0 {
        Ok(PatchId::One)
    } else if action == 2.0 {
        Ok(PatchId::Two)
    } else {
        bail!("patch {action} is neither 1 nor 2")
    }
}

/// The robots a kill of `share` removes, drawn as a sweep's `sweep.kill_share` draws
/// them (`sweep::spec::kill_of`), after the share is checked.
fn kill_of(scenario: &Scenario, share: f64, at_s: f64) -> Result<Kill> {
    ensure!(
        (0.0..=1.0).contains(&share),
        "kill share {share} is not a share in [0, 1]"
    );
    Ok(crate::sweep::spec::kill_of(scenario, share, at_s))
}
