//! NOD and the baselines as policies of `Env` under `Control::Velocity`: a `PolicyAgent`
//! is one robot's agent core, fed the observation vector (turned back into the message it
//! came from) and answering with the command the agent core would send, so that a learned
//! policy can be compared with them in the same environment.

use anyhow::{ensure, Context, Result};
use nalgebra::Vector2;
use nodswarm_agent_core::AgentCore;
use nodswarm_protocol::{JoinGrant, Observation, PatchId, Policy};

use super::spaces::{index, OBSERVATION_DIM};
use super::Env;

/// One robot's agent core as a policy from its observation vector to a velocity action.
#[derive(Debug, Clone)]
pub struct PolicyAgent {
    core: AgentCore,
    agent: u32,
    dt_s: f64,
}

impl PolicyAgent {
    /// The agent of `grant` under `policy` (the grant's own without one).
    pub fn new(grant: &JoinGrant, policy: Option<Policy>) -> Result<Self> {
        let mut grant = grant.clone();
        if let Some(p) = policy {
            grant.model.policy = p;
        }
        let core = AgentCore::new(&grant)
            .map_err(|e| anyhow::anyhow!("{e}"))
            .with_context(|| format!("robot {}'s grant", grant.agent))?;
        Ok(PolicyAgent {
            core,
            agent: grant.agent,
            dt_s: grant.dt_s,
        })
    }

    /// One agent per robot of `env`'s current episode, under `policy` (each robot's own
    /// in the scenario without one). Build them anew after every reset.
    pub fn for_every_robot(env: &Env, policy: Option<Policy>) -> Result<Vec<Self>> {
        (0..env.n_robots() as u32)
            .map(|id| {
                let grant = env.grant(id).context("no such robot")?;
                Self::new(grant, policy)
            })
            .collect()
    }

    /// The velocity command `[vx, vy]` for the tick of `observation` (one robot's vector,
    /// which must be one it received: observed), as the agent core sends it (the world
    /// clips it to the speed limit).
    pub fn act(&mut self, observation: &[f64]) -> Result<[f64; 2]> {
        let message = self.message_of(observation)?;
        let decision = self
            .core
            .step(&message)
            .map_err(|e| anyhow::anyhow!("robot {}: {e}", self.agent))?;
        let v: Vector2<f64> = decision.velocity;
        Ok([v.x, v.y])
    }

    /// The agent core's opinion z now (for a baseline, the sign of its commitment).
    pub fn z(&self) -> f64 {
        self.core.z()
    }

    /// The `Observation` message `observation` was written from. q is the agent core's
    /// own to compute, so it is not read back.
    fn message_of(&self, observation: &[f64]) -> Result<Observation> {
        ensure!(
            observation.len() == OBSERVATION_DIM,
            "an observation of {} values, not {OBSERVATION_DIM}",
            observation.len()
        );
        let count = |i: usize, name: &str| -> Result<u64> {
            let v = observation[i];
            ensure!(
                v >= 0.0 && v.fract() == 0.0 && v < 2f64.powi(53),
                "{name} = {v} is not a count"
            );
            Ok(v as u64)
        };
        let patch = match count(index::PATCH, "patch")? {
            0 => None,
            n => Some(
                u8::try_from(n)
                    .ok()
                    .and_then(PatchId::from_number)
                    .with_context(|| format!("patch = {n} is neither 0, 1 nor 2"))?,
            ),
        };
        let t_s = observation[index::T_S];
        let u = observation[index::U_SIGNAL];
        Ok(Observation {
            agent: self.agent,
            holder: 0,
            tick: (t_s / self.dt_s).round() as u64,
            t_s,
            dt_s: self.dt_s,
            position: Vector2::new(observation[index::X_M], observation[index::Y_M]),
            picked: u32::try_from(count(index::PICKED, "picked")?).context("picked past u32")?,
            picked_total: count(index::PICKED_TOTAL, "picked_total")?,
            patch,
            u_signal: (u > 0.0).then_some(u),
            finished: false,
        })
    }
}
