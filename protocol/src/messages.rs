//! Message types. Positions and velocities are `nalgebra::Vector2<f64>` in metres and
//! metres per second, world frame: patch 1 lies at x > 0, patch 2 at x < 0.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

/// Which patch: 1 (x > 0, favoured by z > 0) or 2 (x < 0, favoured by z < 0).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum PatchId {
    One,
    Two,
}

impl PatchId {
    pub const ALL: [PatchId; 2] = [PatchId::One, PatchId::Two];

    /// The sign `s` of the paper: +1 for patch 1, -1 for patch 2.
    pub fn sign(self) -> f64 {
        match self {
            PatchId::One => 1.0,
            PatchId::Two => -1.0,
        }
    }
    /// 0 for patch 1, 1 for patch 2: an index into per-patch arrays.
    pub fn index(self) -> usize {
        match self {
            PatchId::One => 0,
            PatchId::Two => 1,
        }
    }
    /// The patch's number as users write it (1 or 2).
    pub fn number(self) -> u8 {
        self.index() as u8 + 1
    }
    pub fn from_number(n: u8) -> Option<Self> {
        match n {
            1 => Some(PatchId::One),
            2 => Some(PatchId::Two),
            _ => None,
        }
    }
    /// The patch an opinion favours; `None` for the neutral z = 0.
    pub fn favoured_by(z: f64) -> Option<Self> {
        if z > 0.0 {
            Some(PatchId::One)
        } else if z < 0.0 {
            Some(PatchId::Two)
        } else {
            None
        }
    }
}

/// The two patches: mirror-image rectangles about x = 0, as the model assumes.
/// Patch 1 spans x in [inner_x_m, outer_x_m], patch 2 the mirror; both span
/// y in [-half_height_m, half_height_m]. `outer_x_m` is the paper's `l`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PatchGeometry {
    pub inner_x_m: f64,
    pub outer_x_m: f64,
    pub half_height_m: f64,
}

impl PatchGeometry {
    /// The patch containing `p` (edges included), if any.
    pub fn patch_at(&self, p: Vector2<f64>) -> Option<PatchId> {
        let ax = p.x.abs();
        if p.y.abs() > self.half_height_m || ax < self.inner_x_m || ax > self.outer_x_m {
            return None;
        }
        if p.x > 0.0 {
            Some(PatchId::One)
        } else {
            Some(PatchId::Two)
        }
    }
}

/// The parameters of one agent's decision model (see `docs/model.md`). Per-robot overrides
/// are already applied when the world hands these to an agent.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelParams {
    /// Damping d > 0.
    pub d: f64,
    /// Attention u > 0 (an environment signal may change it during a run).
    pub u: f64,
    /// Waypoint gain k > 0 of x_bar(z) = (rho / l) tanh(k z).
    pub k: f64,
    /// Width sigma > 0 of the switch eta(z) = exp(-z^2 / (2 sigma^2)).
    pub sigma: f64,
    pub kx: f64,
    pub ky: f64,
    pub kz: f64,
    /// Efficiency offset q0 (q0 >> eps > 0).
    pub q0: f64,
    pub eps: f64,
    pub q_min: f64,
    /// |z(0)|; sign(z(0)) = sign(x(0)).
    pub z0_abs: f64,
    /// A waypoint counts as reached within this distance.
    pub arrive_radius_m: f64,
    /// RK4 sub-steps of z per tick.
    pub substeps: u32,
    /// A waypoint the robot has not come 1 cm closer to for this long is redrawn (ours: a
    /// waypoint inside another robot's safety zone would otherwise hold a collision-avoiding
    /// robot forever).
    #[serde(default = "default_stall_s")]
    pub stall_s: f64,
    /// The decision rule that moves the robot between patches (`docs/model.md`, "Policies
    /// beside NOD"): the paper's opinion dynamics unless the scenario picks a baseline.
    #[serde(default)]
    pub policy: Policy,
    /// `response-threshold`: the stimulus at which the switching rate is half its most.
    #[serde(default = "default_response_theta")]
    pub response_theta: f64,
    /// `response-threshold`: the most switches per second, reached as the stimulus grows.
    #[serde(default = "default_response_rate_per_s")]
    pub response_rate_per_s: f64,
    /// `random`: switches per second, at any time.
    #[serde(default = "default_random_rate_per_s")]
    pub random_rate_per_s: f64,
}

fn default_stall_s() -> f64 {
    10.0
}

fn default_response_theta() -> f64 {
    0.1
}

fn default_response_rate_per_s() -> f64 {
    0.2
}

fn default_random_rate_per_s() -> f64 {
    0.01
}

/// How a robot decides which patch to work in. Every policy senses the same things (its
/// own position, patch and pickups), computes the same efficiency q, and drives to
/// waypoints drawn the same way; they differ only in when the robot changes patch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Policy {
    /// The paper's nonlinear opinion dynamics coupled to the robot's motion.
    #[default]
    Nod,
    /// Switch the moment q in the patch worked in falls below q_min.
    Threshold,
    /// Switch at a rate that grows with the stimulus tanh(q_min) - tanh(q).
    ResponseThreshold,
    /// Never switch: the initial allocation.
    Fixed,
    /// Switch at a constant rate, whatever the robot senses.
    Random,
}

impl Policy {
    pub const ALL: [Policy; 5] = [
        Policy::Nod,
        Policy::Threshold,
        Policy::ResponseThreshold,
        Policy::Fixed,
        Policy::Random,
    ];

    /// The name the scenario and the tables use.
    pub fn name(self) -> &'static str {
        match self {
            Policy::Nod => "nod",
            Policy::Threshold => "threshold",
            Policy::ResponseThreshold => "response-threshold",
            Policy::Fixed => "fixed",
            Policy::Random => "random",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|p| p.name() == name)
    }
}

impl std::fmt::Display for Policy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Query payload of an agent asking to join.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JoinRequest {
    pub agent: u32,
    pub pid: u32,
    pub host: String,
    /// The agent process's public name, drawn at random when it starts: its liveliness
    /// token carries it (`Keys::alive_agent`), and so do the observations of the robot it
    /// holds.
    pub instance: u64,
    /// The process's secret, drawn with `instance` and sent only in join requests: a
    /// repeated join with the same instance and claim is the same process asking again
    /// and keeps its session; anyone else asking for a robot whose agent is alive is
    /// refused.
    pub claim: u64,
}

/// The world's answer to a join: everything the agent needs, since the scenario file
/// lives with the world only.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum JoinReply {
    Accepted(JoinGrant),
    /// The robot is held by another agent process whose liveliness token is present.
    /// Not final: a killed agent's token vanishes within milliseconds, a hung one's after
    /// its lease, and the asker is accepted once it has.
    Held {
        pid: Option<u32>,
    },
    /// Final: the request can never be granted (no such robot, the wrong key).
    Refused {
        reason: String,
    },
    /// The run is over: nothing is granted any more, and the asker should leave.
    Over,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JoinGrant {
    pub agent: u32,
    /// Handed to this agent only; the world drops commands that do not carry it.
    pub session: u64,
    /// Names this run (drawn when the world first started, kept across its restarts): an
    /// agent's saved state is only used in the run that saved it.
    pub run_id: u64,
    pub seed: u64,
    pub dt_s: f64,
    /// The tick the world will run next.
    pub tick: u64,
    pub position: Vector2<f64>,
    pub patches: PatchGeometry,
    pub model: ModelParams,
    /// Publish telemetry every n-th tick (n >= 1).
    pub telemetry_every: u32,
}

/// World to one agent, each tick. Everything an agent senses; nothing about other robots.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Observation {
    pub agent: u32,
    /// The `instance` of the agent process the robot is granted to (public, like its
    /// liveliness token; the session token travels only in the join reply).
    pub holder: u64,
    pub tick: u64,
    pub t_s: f64,
    pub dt_s: f64,
    /// The robot's measured position.
    pub position: Vector2<f64>,
    /// Pieces this robot picked up during the previous step.
    pub picked: u32,
    /// Pieces this robot has picked up since it joined (so a lost observation loses nothing).
    pub picked_total: u64,
    /// The patch the robot is in, if any.
    pub patch: Option<PatchId>,
    /// The attention the environment currently signals to this robot, if any.
    pub u_signal: Option<f64>,
    /// The run is over: the agent should stop.
    pub finished: bool,
}

/// One agent's velocity command for one tick.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Command {
    pub agent: u32,
    pub session: u64,
    pub tick: u64,
    pub velocity: Vector2<f64>,
}

/// Agent to monitor: the agent's decision state after a tick.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Telemetry {
    pub agent: u32,
    pub tick: u64,
    pub t_s: f64,
    pub z: f64,
    pub b: f64,
    pub u: f64,
    pub q: f64,
    pub s: f64,
    pub target: Option<PatchId>,
    pub waypoint: Vector2<f64>,
    pub position: Vector2<f64>,
    /// Sign changes of z since this agent process started.
    pub opinion_switches: u64,
}

/// Trash accounting of one patch. `initial + added = collected + remaining` always.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct PatchTrash {
    pub initial: u64,
    pub added: u64,
    pub collected: u64,
    pub remaining: u64,
}

/// One robot in the world's snapshot. Counters are cumulative over the run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotSnapshot {
    pub id: u32,
    pub position: Vector2<f64>,
    /// Velocity applied in the last step (after clipping).
    pub velocity: Vector2<f64>,
    pub alive: bool,
    /// OS process id of the agent that last joined as this robot.
    pub pid: Option<u32>,
    pub patch: Option<PatchId>,
    pub collected: u64,
    pub distance_m: f64,
    /// Distance the safety filter took away: the sum over steps of (speed commanded,
    /// within the limit) minus (speed applied), times dt.
    pub held_back_m: f64,
    /// Entries into a patch other than the last one visited.
    pub switches: u64,
    pub time_in_patch_s: [f64; 2],
    /// Observations and commands the scenario's lossy links dropped (`[links]`).
    pub observations_lost: u64,
    pub commands_lost: u64,
}

/// Where the robots move: the arena [-half_width_m, half_width_m] x [-half_height_m,
/// half_height_m] and the two patches in it; for a listener that draws the run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ArenaGeometry {
    pub half_width_m: f64,
    pub half_height_m: f64,
    pub patches: PatchGeometry,
}

/// The world's authoritative state after a step (or before tick 0).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorldState {
    /// Ticks completed.
    pub tick: u64,
    pub t_s: f64,
    pub ticks_total: u64,
    pub dt_s: f64,
    pub finished: bool,
    pub arena: ArenaGeometry,
    pub patches: [PatchTrash; 2],
    pub robots: Vec<RobotSnapshot>,
    pub deaths: Vec<Death>,
    pub counters: WorldCounters,
    pub safety: SafetyStats,
    /// The run this state belongs to (`JoinGrant::run_id`): a listener drops a state of
    /// another run.
    pub run_id: u64,
}

/// Physical safety over the run so far, cumulative.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct SafetyStats {
    /// The smallest distance between two robots seen so far among pairs within the
    /// neighbour range (None: no two robots were ever that close).
    pub min_pair_distance_m: Option<f64>,
    /// Ticks after which some pair was closer than the safety radius.
    pub violation_ticks: u64,
    /// Robot-steps whose safety QP had no feasible point.
    pub infeasible_solves: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Death {
    pub agent: u32,
    pub t_s: f64,
    pub tick: u64,
}

/// What the world dropped or waited for, by kind. Cumulative.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct WorldCounters {
    /// (agent, tick) pairs where a live agent's command missed the deadline.
    pub missed_commands: u64,
    pub malformed: u64,
    pub non_finite: u64,
    pub unknown_agent: u64,
    pub wrong_session: u64,
    pub stale_tick: u64,
    /// Commands and joins whose agent field is not the robot of the key they came on.
    pub wrong_key: u64,
    /// Joins refused because another live agent process holds the robot.
    pub join_held: u64,
    /// Inputs shed because the world's inbox was full.
    pub shed: u64,
    pub rejoins: u64,
}

impl WorldCounters {
    /// Counts one dropped input of a kind the world counts; other kinds are not the
    /// world's and leave the counters as they are.
    pub fn count_drop(&mut self, kind: crate::DropKind) {
        self.count_drops(kind, 1);
    }

    /// Counts `n` dropped inputs of one kind, like `count_drop`.
    pub fn count_drops(&mut self, kind: crate::DropKind, n: u64) {
        if let Some(count) = self.drop_count_mut(kind) {
            *count = count.saturating_add(n);
        }
    }

    /// How many inputs of `kind` the world dropped (0 for kinds it does not count).
    pub fn drops(&self, kind: crate::DropKind) -> u64 {
        let mut c = *self;
        c.drop_count_mut(kind).map_or(0, |n| *n)
    }

    fn drop_count_mut(&mut self, kind: crate::DropKind) -> Option<&mut u64> {
        use crate::DropKind as K;
        match kind {
            K::Malformed => Some(&mut self.malformed),
            K::NonFinite => Some(&mut self.non_finite),
            K::UnknownAgent => Some(&mut self.unknown_agent),
            K::WrongSession => Some(&mut self.wrong_session),
            K::StaleTick => Some(&mut self.stale_tick),
            K::WrongKey => Some(&mut self.wrong_key),
            K::JoinHeld => Some(&mut self.join_held),
            K::Shed => Some(&mut self.shed),
            _ => None,
        }
    }
}

/// Something that happened in the world.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorldEvent {
    /// Position in the world's event log, from 0 without gaps: a listener that sees a
    /// jump asks the log for what it missed, and one that sees a number again drops it.
    pub seq: u64,
    pub tick: u64,
    pub t_s: f64,
    /// Wall-clock time (ms since the Unix epoch) at which the world logged it; 0 inside
    /// the core, stamped by the shell. The only field that differs between identical runs.
    pub wall_ms: u64,
    pub kind: EventKind,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum EventKind {
    Joined {
        agent: u32,
        pid: u32,
        rejoin: bool,
    },
    Died {
        agent: u32,
    },
    /// `pieces` are the positions of the pieces picked up (their count is the length).
    Pickup {
        agent: u32,
        patch: PatchId,
        pieces: Vec<Vector2<f64>>,
    },
    /// Pieces placed at t = 0 (`initial`) or by a scheduled trash event.
    TrashPlaced {
        patch: PatchId,
        initial: bool,
        pieces: Vec<Vector2<f64>>,
    },
    Signal {
        agent: u32,
        u: f64,
    },
    Started {
        agents: u32,
    },
    Finished,
    /// A fault injected from outside (`nodswarm run --chaos`), as reported by the injector:
    /// `what` is the action as done ("kill world", "restart agent 3", ...), `agents` the
    /// agents it hit, `wall_ms` when it was done.
    Fault {
        /// The injector's id for the report (a retried report is logged once).
        id: u64,
        what: String,
        agents: Vec<u32>,
        wall_ms: u64,
    },
    /// A restarted world resumed from its persisted state after `ticks` completed ticks.
    Resumed {
        ticks: u64,
    },
    /// The world was stopped by a signal (SIGINT, SIGTERM, SIGHUP) before its last tick:
    /// it stands at the event's tick, steps no further and logs nothing after this.
    Interrupted,
}

/// A fault report from an injector to the world, which logs it as an event and answers
/// with `FaultAck`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FaultReport {
    /// Unique per injector and report: the world logs a retried report once.
    pub id: u64,
    pub what: String,
    pub agents: Vec<u32>,
    pub wall_ms: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FaultAck {
    /// The event's position in the log.
    pub seq: u64,
}

/// A slice of the world's event log, answering a query for events from some `seq` on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EventLogChunk {
    pub events: Vec<WorldEvent>,
    /// The log's length when the chunk was cut: the caller has everything when its next
    /// wanted seq reaches it.
    pub log_len: u64,
}

/// Consecutive states from the world's ring of recent states, answering a query for the
/// ticks `from..to` (`Keys::world_state_ring`): what a stalled or restarted monitor missed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StateChunk {
    /// States in tick order, each tick once, starting at the first asked tick the ring
    /// still holds.
    pub states: Vec<WorldState>,
    /// The oldest tick the ring held when the chunk was cut (`None`: empty ring): an asked
    /// tick below it is gone for good.
    pub oldest_kept: Option<u64>,
    /// The newest tick the ring held when the chunk was cut.
    pub newest_kept: Option<u64>,
}
