//! The trajectory store (`trajectories.csv`): every `every_ticks`-th tick (and the last),
//! the world's pose of every robot and each agent's telemetry of that tick, kept apart
//! and joined by tick when a tick's rows are handed out, because the two arrive on
//! different keys in any order. Only the ticks not yet handed out are kept: a recorded
//! tick is settled once a state `SETTLE_TICKS` later has been taken (its telemetry has
//! come by then), and `drain` hands out the settled ticks' rows to be appended to the
//! file, so what is held stays bounded however long the run.

use std::collections::BTreeMap;

use nodswarm_protocol::{PatchId, Telemetry, WorldState};
use serde::{Deserialize, Serialize};

use crate::tables::{Opinion, TrajectoryRow};

/// How many ticks after a recorded tick its rows are final: an agent's telemetry of tick
/// k is published before its command for tick k, so before the world can step past k; in
/// a lockstep run it has arrived long before the world's state of tick k + 32. Telemetry
/// of a tick already handed out is not joined any more, and telemetry further ahead of
/// the newest state than this is not kept (no real agent runs ahead of the world).
pub const SETTLE_TICKS: u64 = 32;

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
    /// The world's poses of every robot, by tick, for the ticks not yet handed out.
    positions: BTreeMap<u64, Vec<Pose>>,
    /// The agents' telemetry, by (tick, agent), for the ticks not yet handed out.
    opinions: BTreeMap<(u64, u32), Telemetry>,
    /// Ticks below this were handed out (`drain`).
    #[serde(default)]
    drained_below: u64,
    /// The newest state's tick.
    #[serde(default)]
    newest: u64,
    /// The newest tick whose state came on the bus (not from the world's ring): the
    /// agents' telemetry travels beside the bus's states, so after a stall the ticks the
    /// ring gave back settle only as the bus's own late copies of their states come in.
    #[serde(default)]
    live_newest: u64,
}

impl Trajectories {
    pub fn new(every_ticks: u64) -> Self {
        assert!(every_ticks > 0, "trajectory interval must be positive");
        Self {
            every_ticks,
            ..Self::default()
        }
    }

    /// Records the poses of a state on the tick grid, or of the final state, unless its
    /// tick was handed out already; `live`: it came on the bus.
    pub fn on_state(&mut self, state: &WorldState, live: bool) {
        self.newest = self.newest.max(state.tick);
        if live {
            self.note_live(state.tick);
        }
        if state.tick < self.drained_below {
            return;
        }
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

    pub fn every_ticks(&self) -> u64 {
        self.every_ticks
    }

    /// Continues after the rows of `tick`, handed out by an earlier monitor whose state
    /// is lost: no row of a tick up to it is handed out again.
    pub fn resume_after(&mut self, tick: u64) {
        self.drained_below = self.drained_below.max(tick + 1);
        self.newest = self.newest.max(tick);
    }

    /// Whether a tick of `from..=to` not handed out yet lies on the tick grid.
    pub fn is_due_within(&self, from: u64, to: u64) -> bool {
        let from = from.max(self.drained_below);
        from <= to
            && (from % self.every_ticks == 0 || from / self.every_ticks < to / self.every_ticks)
    }

    /// Records a telemetry on the tick grid, if its tick is neither handed out nor
    /// further ahead of the newest state than `SETTLE_TICKS`.
    pub fn on_telemetry(&mut self, t: &Telemetry) {
        let wanted = t.tick >= self.drained_below
            && t.tick <= self.newest.saturating_add(SETTLE_TICKS)
            && t.tick % self.every_ticks == 0;
        if wanted {
            self.opinions.insert((t.tick, t.agent), t.clone());
        }
    }

    /// A state of `tick` came on the bus (taken, or a late copy of one taken from the
    /// ring): the telemetry of the ticks before it has come too.
    pub fn note_live(&mut self, tick: u64) {
        self.live_newest = self.live_newest.max(tick);
    }

    /// Hands out the rows of the settled ticks (by tick, then agent; times are
    /// `tick * dt_s`) and forgets them.
    pub fn drain(&mut self, dt_s: f64) -> Vec<TrajectoryRow> {
        self.drain_below(self.settled_below(), dt_s)
    }

    /// The ticks before this are settled: the telemetry of each has come.
    pub fn settled_below(&self) -> u64 {
        self.newest
            .min(self.live_newest)
            .saturating_sub(SETTLE_TICKS)
    }

    /// Hands out every recorded row (the end of the run, or of this monitor) and forgets
    /// it.
    pub fn drain_all(&mut self, dt_s: f64) -> Vec<TrajectoryRow> {
        self.drain_below(u64::MAX, dt_s)
    }

    /// How many rows are held, not yet handed out.
    pub fn held_rows(&self) -> usize {
        self.positions.values().map(Vec::len).sum::<usize>() + self.opinions.len()
    }

    fn drain_below(&mut self, below: u64, dt_s: f64) -> Vec<TrajectoryRow> {
        if below <= self.drained_below {
            return Vec::new();
        }
        let kept_positions = self.positions.split_off(&below);
        let positions = std::mem::replace(&mut self.positions, kept_positions);
        let kept_opinions = self.opinions.split_off(&(below, 0));
        let opinions = std::mem::replace(&mut self.opinions, kept_opinions);
        self.drained_below = below;
        let mut rows = Vec::new();
        for (tick, robots) in positions {
            for (agent, pose) in robots.into_iter().enumerate() {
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
                    opinion: opinions.get(&(tick, agent)).map(|t| Opinion {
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
