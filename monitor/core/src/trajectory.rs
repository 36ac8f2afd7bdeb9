//! The trajectory store (`trajectories.csv`): every `every_ticks`-th tick (and the last),
//! the world's pose of every robot and each agent's telemetry of that tick, kept apart
//! and joined by tick when read, because the two arrive on different keys in any order.

use std::collections::BTreeMap;

use nodswarm_protocol::{PatchId, Telemetry, WorldState};
use serde::{Deserialize, Serialize};

use crate::tables::{Opinion, TrajectoryRow};

/// Where a robot was at a recorded tick.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct Pose {
    x: f64,
    y: f64,
    patch: Option<PatchId>,
    alive: bool,
    held_back_m: f64,
}

#[derive(Debug, Default, Clone, Serialize, Deserialize)]
pub struct Trajectories {
    every_ticks: u64,
    /// The world's poses of every robot, by tick.
    positions: BTreeMap<u64, Vec<Pose>>,
    /// The agents' telemetry, by (tick, agent).
    opinions: BTreeMap<(u64, u32), Telemetry>,
}

impl Trajectories {
    pub fn new(every_ticks: u64) -> Self {
        assert!(every_ticks > 0, "trajectory interval must be positive");
        Self {
            every_ticks,
            ..Self::default()
        }
    }

    /// Records the poses of a state on the tick grid, or of the final state.
    pub fn on_state(&mut self, state: &WorldState) {
        if state.tick % self.every_ticks == 0 || state.finished {
            self.positions.insert(
                state.tick,
                state
                    .robots
                    .iter()
                    .map(|r| Pose {
                        x: r.position.x,
                        y: r.position.y,
                        patch: r.patch,
                        alive: r.alive,
                        held_back_m: r.held_back_m,
                    })
                    .collect(),
            );
        }
    }

    /// Records a telemetry on the tick grid.
    pub fn on_telemetry(&mut self, t: &Telemetry) {
        if t.tick % self.every_ticks == 0 {
            self.opinions.insert((t.tick, t.agent), t.clone());
        }
    }

    /// The recorded rows, by tick then agent; times are `tick * dt_s`.
    pub fn rows(&self, dt_s: f64) -> Vec<TrajectoryRow> {
        let mut rows = Vec::new();
        for (&tick, robots) in &self.positions {
            for (agent, pose) in robots.iter().enumerate() {
                let agent = agent as u32;
                rows.push(TrajectoryRow {
                    tick,
                    t_s: tick as f64 * dt_s,
                    agent,
                    x: pose.x,
                    y: pose.y,
                    patch: pose.patch,
                    alive: pose.alive,
                    held_back_m: pose.held_back_m,
                    opinion: self.opinions.get(&(tick, agent)).map(|t| Opinion {
                        z: t.z,
                        b: t.b,
                        u: t.u,
                        q: t.q,
                        s: t.s,
                    }),
                });
            }
        }
        rows
    }
}
