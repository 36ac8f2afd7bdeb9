//! The world's simulation core: trash, robots' positions, kinematics and accounting, one
//! lockstep tick at a time. A tick is `begin_tick` (scheduled trash and signals), the
//! observations, then `end_tick` with every robot's command, applied in robot-id order.
//! Nothing here reads a clock, touches the bus or draws from an RNG it does not own.

use nalgebra::Vector2;
use nodswarm_protocol::{
    ArenaGeometry, Command, Death, DropKind, EventKind, JoinGrant, Observation, PatchGeometry,
    PatchId, PatchTrash, RobotSnapshot, SafetyStats, WorldCounters, WorldEvent, WorldState,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::grid::Grid;
use crate::links::RobotLink;
use crate::scenario::{RobotPlacement, Safety, Scenario, TrashPlacement};

/// Who asks to join a robot: the process's pid (for the log), its public instance and its
/// secret claim (see `JoinRequest`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Claimant {
    pub pid: u32,
    pub instance: u64,
    pub claim: u64,
}

/// Why the world refused a join.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum JoinRefusal {
    /// The scenario has no such robot.
    NoSuchRobot { robots: u32 },
    /// Another agent process holds the robot and is alive: the asker may retry.
    Held { pid: Option<u32> },
    /// The run is over: nothing is granted, and nothing logged, any more.
    Over,
}

impl std::fmt::Display for JoinRefusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            JoinRefusal::NoSuchRobot { robots: 0 } => write!(f, "this run has no robots"),
            JoinRefusal::NoSuchRobot { robots } => {
                write!(f, "this run has robots 0 to {}", robots - 1)
            }
            JoinRefusal::Held { pid: Some(pid) } => {
                write!(f, "the robot is held by a live agent (pid {pid})")
            }
            JoinRefusal::Held { pid: None } => write!(f, "the robot is held by a live agent"),
            JoinRefusal::Over => write!(f, "the run is over"),
        }
    }
}

/// Why the world refused a command. Expected situations, not errors: the shell counts them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandRejection {
    UnknownAgent,
    WrongSession,
    StaleTick,
    FutureTick,
    NonFinite,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Robot {
    position: Vector2<f64>,
    velocity: Vector2<f64>,
    speed_max_mps: f64,
    /// Joined and not seen dead since.
    alive: bool,
    session: Option<u64>,
    pid: Option<u32>,
    /// The public instance and secret claim of the process holding the robot.
    instance: Option<u64>,
    claim: Option<u64>,
    ever_joined: bool,
    patch: Option<PatchId>,
    last_patch: Option<PatchId>,
    collected: u64,
    picked_since_join: u64,
    picked_last_step: u32,
    distance_m: f64,
    held_back_m: f64,
    switches: u64,
    time_in_patch_s: [f64; 2],
    u_signal: Option<f64>,
    /// Its link to its agent (`[links]`).
    #[serde(default)]
    link: RobotLink,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
enum Scheduled {
    Trash { patch: PatchId, count: u32 },
    Signal { robot: u32, u: f64 },
}

/// The whole simulated world. It serializes whole (RNG included), so that a world
/// restored from its bytes continues exactly as the original would have.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct World {
    scenario: Scenario,
    rng: ChaCha8Rng,
    tick: u64,
    ticks_total: u64,
    robots: Vec<Robot>,
    trash: [Vec<Vector2<f64>>; 2],
    accounting: [PatchTrash; 2],
    /// Sorted by tick; `next_scheduled` indexes the first not yet applied.
    schedule: Vec<(u64, Scheduled)>,
    next_scheduled: usize,
    deaths: Vec<Death>,
    counters: WorldCounters,
    safety: SafetyStats,
    /// The seq of the next event.
    next_event_seq: u64,
    /// See `JoinGrant::run_id`; 0 until the shell names the run.
    run_id: u64,
    /// The fates of the messages on the links (`links.rs`), drawn from nowhere else.
    links_rng: ChaCha8Rng,
    /// The neighbour grids over `trash`, kept from tick to tick while the pieces lie
    /// still: derived state, neither saved nor compared.
    #[serde(skip)]
    trash_grids: TrashGrids,
}

/// Per patch, the neighbour grid over its pieces (`trash_grid`), if built since the
/// pieces last changed. A grid is a function of the pieces alone, so a kept one is the
/// one a rebuild would give: keeping it changes nothing but the time a tick takes.
#[derive(Clone, Default)]
struct TrashGrids([Option<Grid>; 2]);

impl TrashGrids {
    /// The grid over `pieces`, the pieces of patch `k`, built if it is not kept.
    fn of(&mut self, k: usize, pieces: &[Vector2<f64>], reach: f64) -> &Grid {
        self.0[k].get_or_insert_with(|| trash_grid(pieces, reach))
    }

    /// Patch `k`'s pieces changed: its grid must be built again.
    fn forget(&mut self, k: usize) {
        self.0[k] = None;
    }
}

/// Two worlds with the same pieces have the same grids, kept or not.
impl PartialEq for TrashGrids {
    fn eq(&self, _other: &Self) -> bool {
        true
    }
}

/// Derived state: left out of a world's debug output, which shows the pieces.
impl std::fmt::Debug for TrashGrids {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("TrashGrids")
    }
}

/// The stream of the links' fates: the world's seed, a stream no agent or other part of
/// the world draws from (the world's own is 0, agent i's is i + 1).
fn links_rng(seed: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(u64::MAX - 1);
    rng
}

fn uniform_in_patch(rng: &mut ChaCha8Rng, g: &PatchGeometry, patch: PatchId) -> Vector2<f64> {
    let x = rng.random_range(g.inner_x_m..=g.outer_x_m);
    let y = rng.random_range(-g.half_height_m..=g.half_height_m);
    Vector2::new(patch.sign() * x, y)
}

/// `n` points on a regular grid filling the patch, row-major from the inner bottom corner.
fn grid_in_patch(g: &PatchGeometry, patch: PatchId, n: u32) -> Vec<Vector2<f64>> {
    if n == 0 {
        return Vec::new();
    }
    let w = g.outer_x_m - g.inner_x_m;
    let h = 2.0 * g.half_height_m;
    let cols = ((f64::from(n) * w / h).sqrt().ceil() as u32).max(1);
    let rows = n.div_ceil(cols);
    (0..n)
        .map(|i| {
            let (c, r) = (i % cols, i / cols);
            let x = g.inner_x_m + w * (f64::from(c) + 0.5) / f64::from(cols);
            let y = -g.half_height_m + h * (f64::from(r) + 0.5) / f64::from(rows);
            Vector2::new(patch.sign() * x, y)
        })
        .collect()
}

impl World {
    /// The world at t = 0: trash placed, robots at their initial poses, no agent joined.
    pub fn new(scenario: &Scenario) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(scenario.seed);
        rng.set_stream(0);
        let g = scenario.patches;
        let mut trash: [Vec<Vector2<f64>>; 2] = [Vec::new(), Vec::new()];
        let mut accounting = [PatchTrash::default(); 2];
        for patch in PatchId::ALL {
            let n = scenario.trash.initial[patch.index()];
            trash[patch.index()] = place(&mut rng, scenario.trash.placement, &g, patch, n);
            accounting[patch.index()].initial = u64::from(n);
            accounting[patch.index()].remaining = u64::from(n);
        }
        let robots = (0..scenario.robots.count)
            .map(|id| {
                let home = match scenario.robots.placement {
                    RobotPlacement::Alternate if id % 2 == 1 => PatchId::Two,
                    RobotPlacement::Alternate | RobotPlacement::Patch1 => PatchId::One,
                    RobotPlacement::Patch2 => PatchId::Two,
                };
                let mut position = uniform_in_patch(&mut rng, &g, home);
                if let Some(o) = scenario.override_for(id) {
                    position.x = o.x_m.unwrap_or(position.x);
                    position.y = o.y_m.unwrap_or(position.y);
                }
                let patch = g.patch_at(position);
                Robot {
                    position,
                    velocity: Vector2::zeros(),
                    speed_max_mps: scenario.speed_max_for(id),
                    alive: false,
                    session: None,
                    pid: None,
                    instance: None,
                    claim: None,
                    ever_joined: false,
                    patch,
                    last_patch: patch,
                    collected: 0,
                    picked_since_join: 0,
                    picked_last_step: 0,
                    distance_m: 0.0,
                    held_back_m: 0.0,
                    switches: 0,
                    time_in_patch_s: [0.0; 2],
                    u_signal: None,
                    link: RobotLink::default(),
                }
            })
            .collect();
        let mut schedule: Vec<(u64, Scheduled)> = scenario
            .trash
            .events
            .iter()
            .map(|e| {
                let patch = PatchId::from_number(e.patch).expect("validated patch number");
                (
                    scenario.tick_at(e.t_s),
                    Scheduled::Trash {
                        patch,
                        count: e.count,
                    },
                )
            })
            .chain(scenario.signals.iter().map(|s| {
                (
                    scenario.tick_at(s.t_s),
                    Scheduled::Signal {
                        robot: s.robot,
                        u: s.u,
                    },
                )
            }))
            .collect();
        // Stable: events of the same tick keep their order in the file.
        schedule.sort_by_key(|(tick, _)| *tick);
        Self {
            scenario: scenario.clone(),
            rng,
            tick: 0,
            ticks_total: scenario.ticks(),
            robots,
            trash,
            accounting,
            schedule,
            next_scheduled: 0,
            deaths: Vec::new(),
            counters: WorldCounters::default(),
            safety: SafetyStats::default(),
            next_event_seq: 0,
            run_id: 0,
            links_rng: links_rng(scenario.seed),
            trash_grids: TrashGrids::default(),
        }
    }

    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }
    /// Names the run (the shell draws it once; a resumed world keeps it). Not part of the
    /// simulation: only agents' saved state is checked against it.
    pub fn set_run_id(&mut self, run_id: u64) {
        self.run_id = run_id;
    }

    /// The run's id (`set_run_id`).
    pub fn run_id(&self) -> u64 {
        self.run_id
    }

    /// The tick about to run (equal to the number of ticks completed).
    pub fn tick(&self) -> u64 {
        self.tick
    }
    pub fn t_s(&self) -> f64 {
        self.tick as f64 * self.scenario.dt_s
    }
    pub fn is_finished(&self) -> bool {
        self.tick >= self.ticks_total
    }
    pub fn robot_count(&self) -> u32 {
        self.robots.len() as u32
    }
    /// Counts an input the shell dropped, under its kind.
    pub fn count_drop(&mut self, kind: DropKind) {
        self.counters.count_drops(kind, 1);
    }
    /// Counts `n` inputs the shell dropped, under their kind.
    pub fn count_drops(&mut self, kind: DropKind, n: u64) {
        self.counters.count_drops(kind, n);
    }
    /// Counts `missed` live agents whose command for this tick did not arrive in time.
    pub fn count_missed_commands(&mut self, missed: u64) {
        self.counters.missed_commands += missed;
    }
    pub fn is_alive(&self, id: u32) -> bool {
        self.robot(id).is_some_and(|r| r.alive)
    }
    /// Ids of robots whose agent has joined and has not been seen dead since.
    pub fn live_agents(&self) -> impl Iterator<Item = u32> + '_ {
        self.robots
            .iter()
            .enumerate()
            .filter(|(_, r)| r.alive)
            .map(|(i, _)| i as u32)
    }

    /// The live agents whose observation of this tick reaches them: those the lockstep
    /// world sends one to and waits for.
    pub fn observed_agents(&self) -> impl Iterator<Item = u32> + '_ {
        self.live_agents()
            .filter(|id| !self.robots[*id as usize].link.observation_lost)
    }

    /// The pid of the process that last joined robot `id` (None before any join).
    pub fn pid_of(&self, id: u32) -> Option<u32> {
        self.robot(id)?.pid
    }

    fn robot(&self, id: u32) -> Option<&Robot> {
        self.robots.get(id as usize)
    }

    /// Logs an event at the current tick: it takes the next seq.
    pub fn event(&mut self, kind: EventKind) -> WorldEvent {
        let seq = self.next_event_seq;
        self.next_event_seq += 1;
        WorldEvent {
            seq,
            tick: self.tick,
            t_s: self.t_s(),
            wall_ms: 0,
            kind,
        }
    }

    /// The instance of the agent process holding robot `id`, while it is live.
    pub fn holder(&self, id: u32) -> Option<u64> {
        self.robot(id).filter(|r| r.alive).and_then(|r| r.instance)
    }

    /// An agent process asks to drive robot `id`, with the session token the shell drew
    /// for it. A repeated request from the process holding the robot (same instance and
    /// claim) keeps its session. Another process is refused while the holder is alive
    /// (`holder_live`: its liveliness token is present), so that no client can take a
    /// robot from a running agent; once the holder is gone (its token vanished, even if
    /// its death is not processed yet) the asker takes the robot with a new session.
    pub fn join(
        &mut self,
        id: u32,
        who: Claimant,
        session: u64,
        holder_live: bool,
    ) -> Result<(JoinGrant, Option<WorldEvent>), JoinRefusal> {
        let robots = self.robot_count();
        if self.is_finished() {
            // Nothing happens after the end: an agent declared dead while hung and
            // continued just before it would otherwise rejoin after `finished`.
            return Err(JoinRefusal::Over);
        }
        let Some(robot) = self.robots.get_mut(id as usize) else {
            return Err(JoinRefusal::NoSuchRobot { robots });
        };
        let same_process = robot.instance == Some(who.instance) && robot.claim == Some(who.claim);
        let mut event = None;
        let session = match (robot.alive, robot.session) {
            (true, Some(s)) if same_process => s,
            (true, Some(_)) if holder_live => return Err(JoinRefusal::Held { pid: robot.pid }),
            _ => {
                let rejoin = robot.ever_joined;
                robot.alive = true;
                robot.ever_joined = true;
                robot.session = Some(session);
                robot.pid = Some(who.pid);
                robot.instance = Some(who.instance);
                robot.claim = Some(who.claim);
                robot.picked_since_join = 0;
                robot.picked_last_step = 0;
                robot.link.reset();
                event = Some(EventKind::Joined {
                    agent: id,
                    pid: who.pid,
                    rejoin,
                });
                if rejoin {
                    self.counters.rejoins += 1;
                }
                session
            }
        };
        let robot = &self.robots[id as usize];
        let grant = JoinGrant {
            agent: id,
            session,
            run_id: self.run_id,
            seed: self.scenario.seed,
            dt_s: self.scenario.dt_s,
            tick: self.tick,
            position: robot.position,
            patches: self.scenario.patches,
            model: self.scenario.model_for(id),
            telemetry_every: self.scenario.telemetry_every,
        };
        Ok((grant, event.map(|k| self.event(k))))
    }

    /// The agent of robot `id` is gone: its robot stops where it is.
    pub fn mark_dead(&mut self, id: u32) -> Option<WorldEvent> {
        let tick = self.tick;
        let t_s = self.t_s();
        let robot = self.robots.get_mut(id as usize)?;
        if !robot.alive {
            return None;
        }
        robot.alive = false;
        robot.session = None;
        robot.velocity = Vector2::zeros();
        robot.link.reset();
        self.deaths.push(Death {
            agent: id,
            t_s,
            tick,
        });
        Some(self.event(EventKind::Died { agent: id }))
    }

    /// Applies the trash events and environment signals scheduled for this tick, and draws
    /// the fates of this tick's messages on the links (`[links]`), robot by robot.
    pub fn begin_tick(&mut self) -> Vec<WorldEvent> {
        let links = self.scenario.links;
        if links.active() {
            for robot in &mut self.robots {
                robot.link.draw(&links, &mut self.links_rng);
            }
        }
        let mut events = Vec::new();
        while let Some(&(tick, what)) = self.schedule.get(self.next_scheduled) {
            if tick > self.tick {
                break;
            }
            self.next_scheduled += 1;
            match what {
                Scheduled::Trash { patch, count } => {
                    let placed = place(
                        &mut self.rng,
                        self.scenario.trash.placement,
                        &self.scenario.patches,
                        patch,
                        count,
                    );
                    self.trash[patch.index()].extend(placed.iter().copied());
                    self.trash_grids.forget(patch.index());
                    let acc = &mut self.accounting[patch.index()];
                    acc.added += u64::from(count);
                    acc.remaining += u64::from(count);
                    events.push(self.event(EventKind::TrashPlaced {
                        patch,
                        initial: false,
                        pieces: placed,
                    }));
                }
                Scheduled::Signal { robot, u } => {
                    self.robots[robot as usize].u_signal = Some(u);
                    events.push(self.event(EventKind::Signal { agent: robot, u }));
                }
            }
        }
        events
    }

    /// What robot `id` senses at the start of this tick, if its agent is live and the link
    /// does not lose it this tick.
    pub fn observation(&self, id: u32) -> Option<Observation> {
        if self.robot(id)?.link.observation_lost {
            return None;
        }
        self.observation_saying(id, self.is_finished())
    }

    /// Robot `id`'s observation saying that the run is over (`finished`), before its last
    /// tick: what a world stopped by a signal sends its agents so that they leave. Not
    /// subject to the lossy links: it is no tick's message.
    pub fn over_observation(&self, id: u32) -> Option<Observation> {
        self.observation_saying(id, true)
    }

    /// The pieces robot `id` picked up in the last tick, as its observation says them
    /// (`Observation::picked`, lossy links aside), without building the observation: None
    /// when it would have none (no live agent holds the robot).
    pub fn picked_last_tick(&self, id: u32) -> Option<u32> {
        let r = self.robot(id)?;
        r.instance.filter(|_| r.session.is_some())?;
        Some(r.picked_last_step)
    }

    /// Robot `id`'s observation, `finished` as given.
    fn observation_saying(&self, id: u32, finished: bool) -> Option<Observation> {
        let r = self.robot(id)?;
        Some(Observation {
            agent: id,
            holder: r.instance.filter(|_| r.session.is_some())?,
            tick: self.tick,
            t_s: self.t_s(),
            dt_s: self.scenario.dt_s,
            position: r.position,
            picked: r.picked_last_step,
            picked_total: r.picked_since_join,
            patch: r.patch,
            u_signal: r.u_signal,
            finished,
        })
    }

    /// Whether `cmd` may drive its robot in this tick.
    pub fn check_command(&self, cmd: &Command) -> Result<(), CommandRejection> {
        let robot = self
            .robot(cmd.agent)
            .ok_or(CommandRejection::UnknownAgent)?;
        if !(cmd.velocity.x.is_finite() && cmd.velocity.y.is_finite()) {
            return Err(CommandRejection::NonFinite);
        }
        if robot.session != Some(cmd.session) {
            return Err(CommandRejection::WrongSession);
        }
        if cmd.tick < self.tick {
            return Err(CommandRejection::StaleTick);
        }
        if cmd.tick > self.tick {
            return Err(CommandRejection::FutureTick);
        }
        Ok(())
    }

    /// Moves every robot by its command (`None`: stand still), in robot-id order, then
    /// lets each pick up the trash within reach, and advances the clock by one tick. The
    /// phases run in this order, each over the state it is handed: clip the commands to
    /// the speed limits, filter them for safety (if on), integrate, track patch visits,
    /// pick up, measure the closest pair, log the pickups.
    pub fn end_tick(&mut self, commands: &[Option<Vector2<f64>>]) -> Vec<WorldEvent> {
        assert_eq!(
            commands.len(),
            self.robots.len(),
            "one command slot per robot"
        );
        let step = StepParams::of(&self.scenario);
        let safety = self.scenario.safety;
        let links = self.scenario.links;
        let delivered: Vec<Option<Vector2<f64>>>;
        let commands = if links.active() {
            delivered = self
                .robots
                .iter_mut()
                .zip(commands)
                .map(|(r, c)| r.link.deliver(&links, r.alive, *c))
                .collect();
            &delivered[..]
        } else {
            commands
        };
        let mut velocities = clip_commands(&self.robots, commands);
        if safety.enabled {
            velocities = filter_for_safety(
                &step,
                &safety,
                &mut self.robots,
                commands,
                velocities,
                &mut self.safety,
            );
        }
        integrate(&step, &mut self.robots, &velocities);
        track_patches(&step, &mut self.robots);
        let pickups = pick_up(
            &step,
            &mut self.robots,
            &mut self.trash,
            &mut self.trash_grids,
            &mut self.accounting,
        );
        measure_closest_pair(&safety, &self.robots, &mut self.safety);
        let events = self.log_pickups(pickups);
        self.tick += 1;
        events
    }

    /// One `Pickup` event per robot that picked something up, in robot-id order.
    fn log_pickups(&mut self, pickups: Vec<Pickup>) -> Vec<WorldEvent> {
        pickups
            .into_iter()
            .map(|p| {
                self.event(EventKind::Pickup {
                    agent: p.agent,
                    patch: p.patch,
                    pieces: p.pieces,
                })
            })
            .collect()
    }

    /// The authoritative snapshot after the last completed tick.
    pub fn snapshot(&self) -> WorldState {
        WorldState {
            tick: self.tick,
            t_s: self.t_s(),
            ticks_total: self.ticks_total,
            dt_s: self.scenario.dt_s,
            finished: self.is_finished(),
            arena: ArenaGeometry {
                half_width_m: self.scenario.arena.half_width_m,
                half_height_m: self.scenario.arena.half_height_m,
                patches: self.scenario.patches,
            },
            patches: self.accounting,
            robots: self
                .robots
                .iter()
                .enumerate()
                .map(|(id, r)| RobotSnapshot {
                    id: id as u32,
                    position: r.position,
                    velocity: r.velocity,
                    alive: r.alive,
                    pid: r.pid,
                    patch: r.patch,
                    collected: r.collected,
                    distance_m: r.distance_m,
                    held_back_m: r.held_back_m,
                    switches: r.switches,
                    time_in_patch_s: r.time_in_patch_s,
                    observations_lost: r.link.observations_lost,
                    commands_lost: r.link.commands_lost,
                })
                .collect(),
            deaths: self.deaths.clone(),
            counters: self.counters,
            safety: self.safety,
            run_id: self.run_id,
        }
    }

    /// Events that describe the trash placed at t = 0, so that a listener can follow every
    /// piece from these, `TrashPlaced` and `Pickup` events alone.
    pub fn initial_trash_events(&mut self) -> Vec<WorldEvent> {
        PatchId::ALL
            .iter()
            .map(|&patch| {
                let pieces = self.trash[patch.index()].clone();
                self.event(EventKind::TrashPlaced {
                    patch,
                    initial: true,
                    pieces,
                })
            })
            .collect()
    }

    /// The seq the next event will take: the length of the event log.
    pub fn events_logged(&self) -> u64 {
        self.next_event_seq
    }

    /// Pieces still lying in `patch`, in placement order.
    pub fn trash(&self, patch: PatchId) -> &[Vector2<f64>] {
        &self.trash[patch.index()]
    }
}

fn place(
    rng: &mut ChaCha8Rng,
    placement: TrashPlacement,
    g: &PatchGeometry,
    patch: PatchId,
    n: u32,
) -> Vec<Vector2<f64>> {
    match placement {
        TrashPlacement::Uniform => (0..n).map(|_| uniform_in_patch(rng, g, patch)).collect(),
        TrashPlacement::Grid => grid_in_patch(g, patch, n),
    }
}

/// What one tick's phases need from the scenario.
struct StepParams {
    dt_s: f64,
    patches: PatchGeometry,
    /// Half width and half height of the arena.
    arena_m: (f64, f64),
    pickup_radius2_m2: f64,
}

impl StepParams {
    fn of(scenario: &Scenario) -> Self {
        Self {
            dt_s: scenario.dt_s,
            patches: scenario.patches,
            arena_m: (scenario.arena.half_width_m, scenario.arena.half_height_m),
            pickup_radius2_m2: scenario.trash.pickup_radius_m.powi(2),
        }
    }
}

/// The pieces robot `agent` picked up in `patch` this tick.
struct Pickup {
    agent: u32,
    patch: PatchId,
    pieces: Vec<Vector2<f64>>,
}

/// Commanded velocities within each robot's speed limit; a robot without a live agent or
/// without a command this tick stands still.
fn clip_commands(robots: &[Robot], commands: &[Option<Vector2<f64>>]) -> Vec<Vector2<f64>> {
    robots
        .iter()
        .zip(commands)
        .map(|(robot, cmd)| {
            let mut v = if robot.alive { *cmd } else { None }.unwrap_or_else(Vector2::zeros);
            let speed = v.norm();
            if speed > robot.speed_max_mps {
                v *= robot.speed_max_mps / speed;
            }
            v
        })
        .collect()
}

/// The collision-avoidance filter over the clipped velocities: returns the safe ones, and
/// adds to each robot's distance held back and to the count of infeasible solves.
fn filter_for_safety(
    step: &StepParams,
    safety: &Safety,
    robots: &mut [Robot],
    commands: &[Option<Vector2<f64>>],
    velocities: Vec<Vector2<f64>>,
    stats: &mut SafetyStats,
) -> Vec<Vector2<f64>> {
    let positions: Vec<_> = robots.iter().map(|r| r.position).collect();
    let speeds: Vec<_> = robots.iter().map(|r| r.speed_max_mps).collect();
    let active: Vec<bool> = robots
        .iter()
        .zip(commands)
        .map(|(r, c)| r.alive && c.is_some())
        .collect();
    let params = crate::safety::SafetyParams {
        safety_radius_m: safety.safety_radius_m,
        barrier_gain: safety.barrier_gain,
        class_k: safety.class_k,
        sensing_radius_m: safety.sensing_radius_m,
        arena: Some(step.arena_m),
    };
    let filtered = crate::safety::filter(&params, &positions, &velocities, &speeds, &active);
    stats.infeasible_solves += u64::from(filtered.infeasible);
    for ((robot, before), after) in robots.iter_mut().zip(&velocities).zip(&filtered.velocities) {
        robot.held_back_m += (before.norm() - after.norm()).max(0.0) * step.dt_s;
    }
    filtered.velocities
}

/// Moves each robot by `velocity * dt_s`, clamped to the arena; its velocity becomes the
/// one it actually moved at, and its patch the one it is in now.
fn integrate(step: &StepParams, robots: &mut [Robot], velocities: &[Vector2<f64>]) {
    let (wx, wy) = step.arena_m;
    for (robot, v) in robots.iter_mut().zip(velocities) {
        let v = *v;
        let before = robot.position;
        let mut after = before + v * step.dt_s;
        after.x = after.x.clamp(-wx, wx);
        after.y = after.y.clamp(-wy, wy);
        robot.velocity = (after - before) / step.dt_s;
        robot.position = after;
        robot.distance_m += (after - before).norm();
        robot.patch = step.patches.patch_at(after);
    }
}

/// Counts a switch for each robot now in another patch than the last one it was in, and
/// the tick's time in the patch it is in.
fn track_patches(step: &StepParams, robots: &mut [Robot]) {
    for robot in robots.iter_mut() {
        if let Some(p) = robot.patch {
            if robot.last_patch.is_some_and(|last| last != p) {
                robot.switches += 1;
            }
            robot.last_patch = Some(p);
            robot.time_in_patch_s[p.index()] += step.dt_s;
        }
    }
}

/// Each live robot in a patch takes the pieces within reach, in robot-id order: of two
/// robots within reach of one piece, the lower id gets it. The candidates come from a
/// neighbour grid over each patch's pieces (cells of about one piece each, at least the
/// pickup radius; kept while the pieces lie still), so the phase is O(robots + pieces)
/// rather than their product; a robot's pieces are taken in the order they are stored,
/// and the rest keep theirs.
fn pick_up(
    step: &StepParams,
    robots: &mut [Robot],
    trash: &mut [Vec<Vector2<f64>>; 2],
    grids: &mut TrashGrids,
    accounting: &mut [PatchTrash; 2],
) -> Vec<Pickup> {
    let reach = step.pickup_radius2_m2.sqrt();
    // Per patch, which pieces are taken this tick: empty until one is.
    let mut taken_flags: [Vec<bool>; 2] = [Vec::new(), Vec::new()];
    let mut pickups = Vec::new();
    let mut near = Vec::new();
    for (id, robot) in robots.iter_mut().enumerate() {
        robot.picked_last_step = 0;
        let Some(p) = robot.patch else { continue };
        if !robot.alive {
            continue;
        }
        let at = robot.position;
        let (pieces, flags) = (&trash[p.index()], &mut taken_flags[p.index()]);
        near.clear();
        for &k in grids
            .of(p.index(), pieces, reach)
            .around(at)
            .into_iter()
            .flatten()
        {
            let k = k as usize;
            // Positions and pieces are finite, so this is the old scan's "not out of reach".
            let taken = flags.get(k).copied().unwrap_or(false);
            if !taken && (pieces[k] - at).norm_squared() <= step.pickup_radius2_m2 {
                near.push(k);
            }
        }
        if near.is_empty() {
            continue;
        }
        near.sort_unstable();
        if flags.is_empty() {
            flags.resize(pieces.len(), false);
        }
        let taken: Vec<_> = near
            .iter()
            .map(|&k| {
                flags[k] = true;
                pieces[k]
            })
            .collect();
        let got = taken.len() as u32;
        robot.picked_last_step = got;
        robot.picked_since_join += u64::from(got);
        robot.collected += u64::from(got);
        let acc = &mut accounting[p.index()];
        acc.collected += u64::from(got);
        acc.remaining -= u64::from(got);
        pickups.push(Pickup {
            agent: id as u32,
            patch: p,
            pieces: taken,
        });
    }
    for (patch, (pieces, flags)) in trash.iter_mut().zip(&taken_flags).enumerate() {
        if flags.is_empty() {
            continue;
        }
        let mut k = 0;
        pieces.retain(|_| {
            k += 1;
            !flags[k - 1]
        });
        grids.forget(patch);
    }
    pickups
}

/// The grid over one patch's pieces: cells of at least the pickup radius, and about one
/// piece per cell when the pieces are denser than that.
fn trash_grid(pieces: &[Vector2<f64>], reach: f64) -> Grid {
    let (lo, hi) = pieces.iter().fold(
        (
            Vector2::repeat(f64::INFINITY),
            Vector2::repeat(f64::NEG_INFINITY),
        ),
        |(lo, hi), p| (lo.inf(p), hi.sup(p)),
    );
    let area = ((hi.x - lo.x) * (hi.y - lo.y)).max(0.0);
    let per_piece = (area / pieces.len().max(1) as f64).sqrt();
    Grid::with_cell(
        pieces,
        reach,
        if per_piece.is_finite() {
            per_piece
        } else {
            0.0
        },
    )
}

/// The closest pair within sensing range after the move: the smallest distance so far, and
/// a violation tick if it is inside the safety radius.
fn measure_closest_pair(safety: &Safety, robots: &[Robot], stats: &mut SafetyStats) {
    let positions: Vec<_> = robots.iter().map(|r| r.position).collect();
    if let Some(d) = crate::safety::closest_pair(&positions, safety.sensing_radius_m) {
        let m = &mut stats.min_pair_distance_m;
        *m = Some(m.map_or(d, |old: f64| old.min(d)));
        if d < safety.safety_radius_m {
            stats.violation_ticks += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scenario() -> Scenario {
        Scenario::default_scenario()
    }

    /// The process of agent `id` in these tests.
    fn claimant(id: u32) -> Claimant {
        Claimant {
            pid: 1000 + id,
            instance: 500 + u64::from(id),
            claim: 900 + u64::from(id),
        }
    }

    #[test]
    fn a_robot_held_by_a_live_agent_cannot_be_taken_by_another_process() {
        let mut w = joined_world(&scenario());
        let intruder = Claimant {
            pid: 66,
            instance: 1,
            claim: 2,
        };
        assert_eq!(
            w.join(3, intruder, 12345, true).map(|_| ()),
            Err(JoinRefusal::Held { pid: Some(1003) })
        );
        // Knowing the holder's public instance is not enough: the claim is the proof.
        let impostor = Claimant {
            claim: 2,
            ..claimant(3)
        };
        assert!(matches!(
            w.join(3, impostor, 12345, true),
            Err(JoinRefusal::Held { .. })
        ));
        // The robot still answers to its own agent's session and publishes its instance.
        let obs = w.observation(3).expect("live");
        assert_eq!(obs.holder, claimant(3).instance);
        let cmd = Command {
            agent: 3,
            session: 3 + 77,
            tick: 0,
            velocity: Vector2::zeros(),
        };
        assert_eq!(w.check_command(&cmd), Ok(()));
        assert_eq!(w.snapshot().counters.rejoins, 0);
    }

    #[test]
    fn the_holder_asking_again_keeps_its_session_without_a_new_join_event() {
        let mut w = joined_world(&scenario());
        let (grant, event) = w.join(3, claimant(3), 999, true).expect("joins");
        assert_eq!(grant.session, 3 + 77);
        assert!(event.is_none());
    }

    #[test]
    fn once_the_holder_is_gone_another_process_takes_the_robot_with_a_new_session() {
        let mut w = joined_world(&scenario());
        let next = Claimant {
            pid: 77,
            instance: 8,
            claim: 9,
        };
        // Its token vanished but its death is not processed yet: taken over at once.
        let (grant, event) = w.join(3, next, 4242, false).expect("joins");
        assert_eq!(grant.session, 4242);
        assert!(matches!(
            event.map(|e| e.kind),
            Some(EventKind::Joined {
                agent: 3,
                pid: 77,
                rejoin: true
            })
        ));
        assert_eq!(w.holder(3), Some(8));
        assert_eq!(w.observation(3).map(|o| o.holder), Some(8));
        // A dead robot is free whatever its last holder's token says.
        assert!(w.mark_dead(4).is_some());
        assert_eq!(w.holder(4), None);
        assert!(w.join(4, next, 4243, true).is_ok());
    }

    /// What one tick did to one robot: whether its observation reached its agent, its
    /// count of lost commands after the tick, and the velocity it moved on.
    #[derive(Debug, Clone, Copy, PartialEq)]
    struct TickOf {
        observed: bool,
        commands_lost: u64,
        velocity: Vector2<f64>,
    }

    /// Runs `w` for `ticks` ticks with every live agent commanding `v(k)` at tick k
    /// whenever its observation reaches it; returns, per tick, what each robot saw and did.
    fn drive(w: &mut World, ticks: u64, v: impl Fn(u64) -> Vector2<f64>) -> Vec<Vec<TickOf>> {
        let mut seen = Vec::new();
        for k in 0..ticks {
            w.begin_tick();
            let observed: Vec<bool> = (0..w.robot_count())
                .map(|id| w.observation(id).is_some())
                .collect();
            let commands: Vec<_> = observed.iter().map(|o| o.then_some(v(k))).collect();
            w.end_tick(&commands);
            let robots = w.snapshot().robots;
            seen.push(
                observed
                    .iter()
                    .zip(&robots)
                    .map(|(&observed, r)| TickOf {
                        observed,
                        commands_lost: r.commands_lost,
                        velocity: r.velocity,
                    })
                    .collect(),
            );
        }
        seen
    }

    #[test]
    fn lossy_links_drop_the_same_messages_for_the_same_seed_and_hold_the_last_command() {
        let mut s = scenario();
        s.links.observations = crate::links::Loss::Bernoulli { loss: 0.3 };
        s.links.commands = crate::links::Loss::Bernoulli { loss: 0.3 };
        // A command that differs at every tick, so that holding the last one delivered
        // shows as that one and not as any other.
        let v = |k: u64| Vector2::new(0.01 + 1e-5 * k as f64, 0.0);
        let mut a = joined_world(&s);
        let mut b = joined_world(&s);
        let seen_a = drive(&mut a, 200, v);
        assert_eq!(
            seen_a,
            drive(&mut b, 200, v),
            "the same seed, another pattern"
        );
        assert_eq!(a.snapshot(), b.snapshot());
        let lost: u64 = a
            .snapshot()
            .robots
            .iter()
            .map(|r| r.observations_lost)
            .sum();
        let unseen = seen_a.iter().flatten().filter(|o| !o.observed).count() as u64;
        assert_eq!(lost, unseen);
        let n = 200.0 * f64::from(a.robot_count());
        assert!((lost as f64 / n - 0.3).abs() < 0.05, "{lost} of {n}");
        let mut c = joined_world(&Scenario {
            seed: s.seed + 1,
            ..s.clone()
        });
        let observed = |seen: &[Vec<TickOf>]| -> Vec<Vec<bool>> {
            seen.iter()
                .map(|t| t.iter().map(|o| o.observed).collect())
                .collect()
        };
        assert_ne!(
            observed(&seen_a),
            observed(&drive(&mut c, 200, v)),
            "another seed, the same pattern"
        );
        // Every robot, at every tick, moved on the last command that reached the world (a
        // tick whose observation was lost sends none; a lost command raises the count),
        // and stood still before the first one: a lost message holds the command in effect.
        for id in 0..a.robot_count() as usize {
            let mut held: Option<Vector2<f64>> = None;
            let mut lost_before = 0;
            let mut holds = 0;
            for (k, tick) in seen_a.iter().map(|t| t[id]).enumerate() {
                let command_lost = tick.commands_lost > lost_before;
                lost_before = tick.commands_lost;
                assert!(!command_lost || tick.observed, "robot {id} tick {k}");
                if tick.observed && !command_lost {
                    held = Some(v(k as u64));
                } else if held.is_some() {
                    holds += 1;
                }
                // The velocity the world reports is the displacement over dt: the command
                // to rounding (1e-12; two ticks' commands differ by 1e-5).
                let expected = held.unwrap_or_else(Vector2::zeros);
                assert!(
                    (tick.velocity - expected).norm() < 1e-12,
                    "robot {id} at tick {k}: {:?}, expected {expected:?}",
                    tick.velocity
                );
            }
            assert!(
                lost_before > 0 && holds > 20,
                "robot {id}: {holds} held ticks"
            );
        }
        // Without links: a robot without a command stands still.
        let mut p = joined_world(&scenario());
        p.begin_tick();
        p.end_tick(&vec![None; p.robot_count() as usize]);
        assert!(p
            .snapshot()
            .robots
            .iter()
            .all(|r| r.velocity == Vector2::zeros()));
    }

    #[test]
    fn after_the_last_tick_no_join_is_granted_or_logged() {
        let mut s = scenario();
        s.duration_s = 3.0 * s.dt_s;
        let mut w = joined_world(&s);
        assert!(w.mark_dead(2).is_some());
        let idle = vec![None; w.robot_count() as usize];
        while !w.is_finished() {
            w.begin_tick();
            w.end_tick(&idle);
        }
        let before = w.snapshot();
        let next_seq = |w: &World| w.clone().event(EventKind::Finished).seq;
        let seq_before = next_seq(&w);
        // The dead agent's process comes back (a hang that ended), and a new one asks.
        assert_eq!(
            w.join(2, claimant(2), 1, false).map(|_| ()),
            Err(JoinRefusal::Over)
        );
        assert_eq!(
            w.join(5, claimant(9), 2, false).map(|_| ()),
            Err(JoinRefusal::Over)
        );
        let after = w.snapshot();
        assert_eq!(after.counters.rejoins, before.counters.rejoins);
        assert!(!after.robots[2].alive);
        assert_eq!(
            next_seq(&w),
            seq_before,
            "an event was logged after the end"
        );
    }

    #[test]
    fn a_join_for_a_robot_the_run_does_not_have_names_the_range() {
        let mut w = joined_world(&scenario());
        let n = w.robot_count();
        let err = w.join(n, claimant(0), 1, false).map(|_| ());
        assert_eq!(err, Err(JoinRefusal::NoSuchRobot { robots: n }));
        assert_eq!(
            JoinRefusal::NoSuchRobot { robots: n }.to_string(),
            format!("this run has robots 0 to {}", n - 1)
        );
    }

    fn joined_world(s: &Scenario) -> World {
        let mut w = World::new(s);
        for id in 0..w.robot_count() {
            w.join(id, claimant(id), u64::from(id) + 77, false)
                .expect("joins");
        }
        w
    }

    fn conserved(state: &WorldState) -> bool {
        state
            .patches
            .iter()
            .all(|p| p.initial + p.added == p.collected + p.remaining)
    }

    #[test]
    fn a_world_that_keeps_its_trash_grids_steps_as_one_that_rebuilds_them_every_tick() {
        // The grids are derived state: a world that keeps them across ticks (as `end_tick`
        // does) and one made to forget them before every tick (as a world restored from
        // its bytes starts) pick up the same pieces and log the same events, through the
        // pickups and the trash added at 60 s.
        let s = scenario();
        let (mut kept, mut rebuilt) = (joined_world(&s), joined_world(&s));
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let mut pickups = 0;
        while !kept.is_finished() {
            rebuilt.trash_grids = TrashGrids::default();
            assert_eq!(kept.begin_tick(), rebuilt.begin_tick());
            let cmds: Vec<_> = (0..kept.robot_count())
                .map(|_| {
                    Some(Vector2::new(
                        rng.random_range(-0.3..0.3),
                        rng.random_range(-0.3..0.3),
                    ))
                })
                .collect();
            let events = kept.end_tick(&cmds);
            pickups += events.len();
            assert_eq!(events, rebuilt.end_tick(&cmds), "tick {}", kept.tick());
            assert_eq!(kept.trash, rebuilt.trash);
        }
        assert!(pickups > 0, "random motion over 120 s picked nothing");
        assert_eq!(kept.snapshot(), rebuilt.snapshot());
    }

    #[test]
    fn trash_is_conserved_and_counted_once_under_random_motion() {
        let s = scenario();
        let mut w = joined_world(&s);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut picked_events = 0u64;
        while !w.is_finished() {
            w.begin_tick();
            let cmds: Vec<_> = (0..w.robot_count())
                .map(|_| {
                    Some(Vector2::new(
                        rng.random_range(-0.3..0.3),
                        rng.random_range(-0.3..0.3),
                    ))
                })
                .collect();
            for e in w.end_tick(&cmds) {
                if let EventKind::Pickup { pieces, .. } = e.kind {
                    picked_events += pieces.len() as u64;
                }
            }
            assert!(conserved(&w.snapshot()), "tick {}", w.tick());
        }
        let state = w.snapshot();
        let by_patch: u64 = state.patches.iter().map(|p| p.collected).sum();
        let by_robot: u64 = state.robots.iter().map(|r| r.collected).sum();
        assert!(by_patch > 0, "random motion over 120 s picked nothing");
        assert_eq!(by_patch, by_robot);
        assert_eq!(by_patch, picked_events);
        assert_eq!(state.patches[1].added, 30);
        let left: usize = PatchId::ALL.iter().map(|p| w.trash(*p).len()).sum();
        assert_eq!(
            left as u64,
            state.patches.iter().map(|p| p.remaining).sum::<u64>()
        );
    }

    #[test]
    fn commands_are_clipped_to_the_speed_limit_and_the_arena() {
        let s = scenario();
        let mut w = joined_world(&s);
        let mut cmds = vec![None; w.robot_count() as usize];
        cmds[0] = Some(Vector2::new(100.0, 0.0));
        for _ in 0..400 {
            w.begin_tick();
            w.end_tick(&cmds);
            let r = &w.snapshot().robots[0];
            assert!(r.velocity.norm() <= s.robots.speed_max_mps + 1e-12);
        }
        let r = &w.snapshot().robots[0];
        assert_eq!(r.position.x, s.arena.half_width_m);
        // Robots without a command did not move.
        assert_eq!(w.snapshot().robots[1].distance_m, 0.0);
    }

    #[test]
    fn a_piece_within_reach_of_two_robots_goes_to_the_lower_id() {
        let mut s = scenario();
        s.trash.initial = [1, 0];
        s.trash.events.clear();
        s.trash.placement = TrashPlacement::Grid;
        s.robots.count = 2;
        let mut w = joined_world(&s);
        let piece = w.trash(PatchId::One)[0];
        w.robots[0].position = piece + Vector2::new(0.01, 0.0);
        w.robots[1].position = piece - Vector2::new(0.01, 0.0);
        w.begin_tick();
        w.end_tick(&[None, None]);
        let state = w.snapshot();
        assert_eq!(state.robots[0].collected, 1);
        assert_eq!(state.robots[1].collected, 0);
    }

    #[test]
    fn a_dead_agent_stops_its_robot_and_its_commands_are_refused() {
        let s = scenario();
        let mut w = joined_world(&s);
        let cmd = Command {
            agent: 3,
            session: 3 + 77,
            tick: 0,
            velocity: Vector2::new(0.1, 0.0),
        };
        assert_eq!(w.check_command(&cmd), Ok(()));
        assert!(w.mark_dead(3).is_some());
        assert!(w.mark_dead(3).is_none(), "a death is recorded once");
        assert_eq!(w.check_command(&cmd), Err(CommandRejection::WrongSession));
        assert!(w.observation(3).is_none());
        assert_eq!(w.snapshot().deaths.len(), 1);
        let p = w.snapshot().robots[3].position;
        let mut cmds = vec![None; w.robot_count() as usize];
        cmds[3] = Some(Vector2::new(0.1, 0.0));
        w.begin_tick();
        w.end_tick(&cmds);
        assert_eq!(w.snapshot().robots[3].position, p);
    }

    #[test]
    fn commands_for_other_ticks_sessions_or_non_finite_are_refused() {
        let s = scenario();
        let mut w = joined_world(&s);
        let ok = Command {
            agent: 1,
            session: 78,
            tick: 0,
            velocity: Vector2::new(0.0, 0.1),
        };
        let reject = |c: Command| w.check_command(&c).expect_err("accepted");
        assert_eq!(
            reject(Command {
                agent: 99,
                ..ok.clone()
            }),
            CommandRejection::UnknownAgent
        );
        assert_eq!(
            reject(Command {
                session: 1,
                ..ok.clone()
            }),
            CommandRejection::WrongSession
        );
        assert_eq!(
            reject(Command {
                tick: 1,
                ..ok.clone()
            }),
            CommandRejection::FutureTick
        );
        assert_eq!(
            reject(Command {
                velocity: Vector2::new(f64::NAN, 0.0),
                ..ok.clone()
            }),
            CommandRejection::NonFinite
        );
        w.begin_tick();
        w.end_tick(&vec![None; w.robot_count() as usize]);
        assert_eq!(w.check_command(&ok), Err(CommandRejection::StaleTick));
    }

    #[test]
    fn the_same_seed_places_the_same_world_and_another_seed_does_not() {
        let s = scenario();
        let a = World::new(&s).snapshot();
        let b = World::new(&s).snapshot();
        assert_eq!(a, b);
        let c = World::new(&Scenario { seed: 2, ..s }).snapshot();
        assert_ne!(a.robots[0].position, c.robots[0].position);
    }

    #[test]
    fn scheduled_signals_reach_the_observation_from_their_tick_on() {
        let mut s = scenario();
        s.signals.push(crate::scenario::Signal {
            t_s: 0.1,
            robot: 0,
            u: 1.05,
        });
        let mut w = joined_world(&s);
        let none = vec![None; w.robot_count() as usize];
        for expected in [None, None, Some(1.05), Some(1.05)] {
            w.begin_tick();
            assert_eq!(w.observation(0).expect("live").u_signal, expected);
            w.end_tick(&none);
        }
    }
}
