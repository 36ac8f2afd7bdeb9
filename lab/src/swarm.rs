//! The in-process swarm: the world core and every agent core in one process, no bus, and
//! the one tick loop that steps them. Agents join in id order, then each tick every agent
//! steps on its observation and the world steps on all commands, exactly as the lockstep
//! world does over Zenoh. What is done with each tick's events, telemetry and states is
//! the caller's, through `Hooks`: the one-process reference (`sim`) hands them to the
//! aggregator, the benchmarks time the phases and commit checkpoints. The hooks are
//! generic, so a hook that does nothing costs nothing in the loop.

use anyhow::{Context, Result};
use nalgebra::Vector2;
use nodswarm_agent_core::AgentCore;
use nodswarm_protocol::{Telemetry, WorldEvent};
use nodswarm_world_core::{Claimant, Scenario, World};

/// Agent `id` in the one-process swarm: pid 0 (no process of its own), and an instance
/// and claim that need not be secret.
pub fn in_process(id: u32) -> Claimant {
    Claimant {
        pid: 0,
        instance: u64::from(id),
        claim: u64::from(id),
    }
}

/// What the caller does at each phase of a tick. Every method but `on_event` does nothing
/// unless the caller says otherwise.
pub trait Hooks {
    /// Before the tick begins, with the world still at the last tick's end: the place to
    /// mark agents dead (their events go to `on_event` as the caller wishes).
    fn before_tick(&mut self, _world: &mut World) -> Result<()> {
        Ok(())
    }
    /// One event of the world core's log, in the order the world logs them.
    fn on_event(&mut self, event: WorldEvent) -> Result<()>;
    /// The telemetry of one agent's step, at the ticks the scenario sends it
    /// (`telemetry_every`).
    fn on_telemetry(&mut self, _telemetry: Telemetry) -> Result<()> {
        Ok(())
    }
    /// Right before the agents step, once the tick has begun.
    fn agents_stepping(&mut self) {}
    /// Once every agent has stepped: the world before its step, and the commands it will
    /// step on (`None` for an agent without an observation).
    fn agents_stepped(&mut self, _world: &World, _commands: &[Option<Vector2<f64>>]) -> Result<()> {
        Ok(())
    }
    /// The tick's end: the world after its step.
    fn after_tick(&mut self, _world: &World) -> Result<()> {
        Ok(())
    }
}

/// The world core and its agent cores, every agent joined.
#[derive(Debug)]
pub struct Swarm {
    world: World,
    agents: Vec<AgentCore>,
    commands: Vec<Option<Vector2<f64>>>,
    telemetry_every: u64,
}

impl Swarm {
    /// The world of `scenario` with every robot's agent joined, in id order; returns the
    /// swarm and the events the joins logged.
    pub fn join(scenario: &Scenario) -> Result<(Swarm, Vec<WorldEvent>)> {
        let mut world = World::new(scenario);
        let mut agents = Vec::with_capacity(scenario.robots.count as usize);
        let mut events = Vec::new();
        for id in 0..world.robot_count() {
            // One process: no pid per agent, and sessions need not be secret.
            let (grant, event) = world
                .join(id, in_process(id), u64::from(id) + 1, false)
                .map_err(|e| anyhow::anyhow!("{e}"))
                .with_context(|| format!("joining agent {id}"))?;
            events.extend(event);
            agents.push(AgentCore::new(&grant).with_context(|| format!("agent {id}'s grant"))?);
        }
        let commands = vec![None; agents.len()];
        Ok((
            Swarm {
                world,
                agents,
                commands,
                telemetry_every: u64::from(scenario.telemetry_every),
            },
            events,
        ))
    }

    pub fn world(&self) -> &World {
        &self.world
    }

    pub fn world_mut(&mut self) -> &mut World {
        &mut self.world
    }

    /// Steps the swarm until the world is finished or `max_ticks` ticks have been
    /// stepped, calling `hooks` at each phase of each tick.
    pub fn run(&mut self, max_ticks: u64, hooks: &mut impl Hooks) -> Result<()> {
        let mut stepped = 0;
        while stepped < max_ticks && !self.world.is_finished() {
            self.tick(hooks)?;
            stepped += 1;
        }
        Ok(())
    }

    /// One tick: `before_tick`, the world begins it, every agent steps on its
    /// observation, the world steps on all commands, `after_tick`.
    fn tick(&mut self, hooks: &mut impl Hooks) -> Result<()> {
        hooks.before_tick(&mut self.world)?;
        for e in self.world.begin_tick() {
            hooks.on_event(e)?;
        }
        hooks.agents_stepping();
        for (id, agent) in self.agents.iter_mut().enumerate() {
            self.commands[id] = match self.world.observation(id as u32) {
                Some(obs) => {
                    let decision = agent
                        .step(&obs)
                        .with_context(|| format!("agent {id} at tick {}", obs.tick))?;
                    if obs.tick % self.telemetry_every == 0 {
                        hooks.on_telemetry(decision.telemetry)?;
                    }
                    Some(decision.velocity)
                }
                None => None,
            };
        }
        hooks.agents_stepped(&self.world, &self.commands)?;
        for e in self.world.end_tick(&self.commands) {
            hooks.on_event(e)?;
        }
        hooks.after_tick(&self.world)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;

    /// Hooks that record what a caller sees: the phases of each tick in order, the
    /// telemetry per tick, and every robot's position after each tick.
    #[derive(Default)]
    struct Recorder {
        phases: Vec<&'static str>,
        telemetry: BTreeMap<u64, u32>,
        positions: BTreeMap<(u64, u32), (f64, f64)>,
    }

    impl Hooks for Recorder {
        fn before_tick(&mut self, _world: &mut World) -> Result<()> {
            self.phases.push("before");
            Ok(())
        }
        fn on_event(&mut self, _event: WorldEvent) -> Result<()> {
            Ok(())
        }
        fn on_telemetry(&mut self, telemetry: Telemetry) -> Result<()> {
            *self.telemetry.entry(telemetry.tick).or_default() += 1;
            Ok(())
        }
        fn agents_stepping(&mut self) {
            self.phases.push("stepping");
        }
        fn agents_stepped(&mut self, _w: &World, commands: &[Option<Vector2<f64>>]) -> Result<()> {
            assert!(commands.iter().all(Option::is_some), "every agent observed");
            self.phases.push("stepped");
            Ok(())
        }
        fn after_tick(&mut self, world: &World) -> Result<()> {
            self.phases.push("after");
            let state = world.snapshot();
            for r in &state.robots {
                let at = (r.position.x, r.position.y);
                self.positions.insert((state.tick, r.id), at);
            }
            Ok(())
        }
    }

    #[test]
    fn the_swarm_stepped_in_two_runs_with_hooks_of_its_own_moves_every_robot_as_the_reference_does()
    {
        // What the benchmarks rely on: their hooks step the same swarm as `sim`, so what
        // they time is the reference's tick, whether run at once or stopped and resumed.
        let mut s = Scenario::default_scenario().with_duration(2.0);
        s.robots.count = 5;
        s.telemetry_every = 3;
        s.validate().expect("valid");
        let (mut swarm, joined) = Swarm::join(&s).expect("joins");
        assert_eq!(swarm.world().robot_count(), 5);
        assert!(joined.len() <= 5);
        let mut rec = Recorder::default();
        swarm.run(7, &mut rec).expect("runs");
        assert_eq!(swarm.world().tick(), 7, "stops at max_ticks");
        swarm.run(u64::MAX, &mut rec).expect("runs on");
        assert_eq!(swarm.world().tick(), s.ticks(), "stops at the world's end");
        assert!(swarm.world().is_finished());
        // Each tick's phases in order, once each.
        let tick = ["before", "stepping", "stepped", "after"];
        assert_eq!(rec.phases.len() as u64, 4 * s.ticks());
        assert!(rec.phases.chunks(4).all(|c| c == tick));
        // Telemetry from every agent at every third tick, none between.
        let due: BTreeMap<u64, u32> = (0..s.ticks())
            .filter(|t| t % 3 == 0)
            .map(|t| (t, 5))
            .collect();
        assert_eq!(rec.telemetry, due);
        // Every robot where the reference's trajectory has it, tick by tick.
        let (_, _, rows) = crate::sim::simulate(&s, 1.0, 1).expect("the reference runs");
        let reference: BTreeMap<(u64, u32), (f64, f64)> = rows
            .trajectories
            .iter()
            .filter(|r| r.tick > 0)
            .map(|r| ((r.tick, r.agent), (r.x, r.y)))
            .collect();
        assert_eq!(reference.len() as u64, 5 * s.ticks());
        assert_eq!(rec.positions, reference);
    }
}
