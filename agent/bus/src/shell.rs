//! The agent's Zenoh shell: joins the world, then answers each observation of its own robot
//! with one command. It subscribes to nothing but its own observation key: no peer
//! communication. What arrives there is filtered in Zenoh's callback, before it can take
//! the place of the latest observation: it must decode, be for this robot and this process
//! (the observation names the process holding the robot), and be plausible; anything else
//! is dropped and counted, so a flood of garbage on the key cannot push out the world's
//! observation. When the world goes quiet it holds still (it sends nothing) and keeps its
//! liveliness token, and it re-joins if the world no longer knows it. One loop (`Agent`)
//! owns the state, with one method per input (observation, silence, shutdown); the
//! decision itself is the pure core's (`nodswarm-agent-core`), and the core's state file
//! (`--state-dir`) is the only file it writes.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use nodswarm_protocol::keys::Keys;
use nodswarm_protocol::wall::session_token;
use nodswarm_protocol::{
    codec, Command, DropCounter, DropKind, JoinGrant, JoinReply, JoinRequest, Observation,
};
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;
use tracing::{debug, info, warn};
use zenoh::key_expr::KeyExpr;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Subscriber;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::{Session, Wait};

use nodswarm_protocol::slots::Slots;
use nodswarm_protocol::snapshot::SnapshotKind;

use nodswarm_agent_core::decision::{check_grant, check_observation};
use nodswarm_agent_core::AgentCore;

#[derive(Debug, Clone)]
pub struct AgentOptions {
    pub keys: Keys,
    pub id: u32,
    /// Each join query waits this long for the world's answer.
    pub join_timeout: Duration,
    /// After this long without an observation the agent asks the world whether it still
    /// knows it (a re-join by the same process keeps the session when it does); after four
    /// of the world's ticks if those are longer.
    pub silence_before_rejoin: Duration,
    /// The robot's own disk: the agent saves its decision state here after every step and
    /// resumes from it when restarted. Without it, a restarted agent starts afresh from its
    /// position (sign z(0) = sign x(0)).
    pub state_dir: Option<std::path::PathBuf>,
    /// A null agent, the bus's floor for `bench scale`: it joins and answers each
    /// observation with a command to stand still, and does nothing else (no decision, no
    /// telemetry, no saved state).
    pub null: bool,
    /// Send each command at once (`express`), as its own TCP write. Right for an agent
    /// alone in its process; agents hosted many to a process leave it off, so that their
    /// commands of one tick share batches (Zenoh sends a batch when it is full or after
    /// about a millisecond) instead of costing the router one read and one wake-up each.
    pub express: bool,
    /// Step in Zenoh's callback, on the thread that received the observation, and publish
    /// from there: no hand-off to a task, one wake-up and one context switch less per
    /// step. Right for an agent alone in its process, which sends at most a command and a
    /// telemetry per observation. Agents hosted many to a process leave it off: their
    /// commands of one tick, put back to back from Zenoh's one receiving thread, fill the
    /// link's sending queue, which only Zenoh's transmission (handed over to that same
    /// thread) would empty, and the put blocks until Zenoh closes the link (measured: 1 000
    /// agents in a process all lost at the first tick). Their steps run in the agent's task.
    pub step_in_callback: bool,
}

const STATE_KIND: SnapshotKind = SnapshotKind::AgentState;

/// Silences in a row are noticed after 1, 2, 4 and then 8 times the first one (which is
/// `silence_before_rejoin`, or longer for a slow world: `SILENCE_PACES`).
const MAX_SILENCE_FACTOR: u32 = 8;

/// Before the world's first observation (it waits for every robot's agent to join), up to
/// 64 times: each of thousands of agents that have joined asking every 8 s whether it is
/// still known kept a world busy starting 5 000 processes at hundreds of answers a second.
/// A world that lost a joined agent meanwhile (its session dropped) only starts once that
/// agent has asked again, so this delays such a start; it changes nothing after it.
const MAX_SILENCE_FACTOR_BEFORE_START: u32 = 64;

/// A silence is counted from this many times the world's pace (the median of the last
/// `PACE_WINDOW` gaps between observations) when that is longer than
/// `silence_before_rejoin`: a world that ticks once every 2 s, as one carrying 10 000 robots
/// on two cores can, is slow, not silent, and thousands of agents asking it whether it still
/// knows them at every tick slowed it further.
const SILENCE_PACES: u32 = 4;

/// Gaps between observations the pace is the median of: one long gap (a world restarted)
/// does not move it.
const PACE_WINDOW: usize = 8;

/// The world's pace as this agent sees it: the last `PACE_WINDOW` gaps between
/// observations.
#[derive(Debug, Default)]
struct Pace {
    gaps: std::collections::VecDeque<Duration>,
    last: Option<Instant>,
}

impl Pace {
    /// An observation arrived at `at`.
    fn observed(&mut self, at: Instant) {
        if let Some(last) = self.last.replace(at) {
            if self.gaps.len() == PACE_WINDOW {
                self.gaps.pop_front();
            }
            self.gaps.push_back(at.saturating_duration_since(last));
        }
    }

    /// How long without an observation is a silence: `base`, or `SILENCE_PACES` times the
    /// median gap if that is longer. Until `PACE_WINDOW` gaps are known, the lower median
    /// of those known, and no more than `MAX_SILENCE_FACTOR` times `base` (the longest
    /// silence of the doubling): a world ticking every 5 s (5 000 agent processes on two
    /// cores) had every agent asking it at every one of its first ticks, which slowed it
    /// until sessions expired; and one long gap early on stretches the silence no further.
    fn silence(&self, base: Duration) -> Duration {
        if self.gaps.is_empty() {
            return base;
        }
        let mut gaps: Vec<Duration> = self.gaps.iter().copied().collect();
        gaps.sort_unstable();
        let paced = gaps[(gaps.len() - 1) / 2] * SILENCE_PACES;
        if self.gaps.len() < PACE_WINDOW {
            return base.max(paced.min(base * MAX_SILENCE_FACTOR));
        }
        base.max(paced)
    }

    /// The silence to wait for after a silence of `silence` (none observed meanwhile):
    /// twice as long, up to `MAX_SILENCE_FACTOR` times the first (more before the first
    /// observation): a world that is slow to start (thousands of agents joining) is asked
    /// less and less often, not flooded. After an observation the wait is the first
    /// silence again (`Pace::silence`).
    fn after_silence(&self, silence: Duration, base: Duration) -> Duration {
        let cap = if self.last.is_some() {
            MAX_SILENCE_FACTOR
        } else {
            MAX_SILENCE_FACTOR_BEFORE_START
        };
        (silence * 2).min(self.silence(base) * cap)
    }
}

/// A join query that timed out is asked again with twice the wait, up to this many times
/// `join_timeout`: a world busy with a storm of joins answers in its own time, and a
/// query asked again while the first waits in its queue only adds to the queue.
const MAX_JOIN_WAIT_FACTOR: u32 = 16;

/// The saved state if one fits the grant, else a fresh core; and where to save from now
/// on (two files rewritten in turn, `agent-N-a.snap` and `agent-N-b.snap`).
fn initial_core(
    opts: &AgentOptions,
    grant: &JoinGrant,
) -> Result<(AgentCore, Option<Slots>), AgentError> {
    let id = opts.id;
    let fresh = || AgentCore::new(grant).map_err(|source| AgentError::Implausible { id, source });
    let Some(dir) = &opts.state_dir else {
        return Ok((fresh()?, None));
    };
    let stem = format!("agent-{id}");
    if let Err(e) = std::fs::create_dir_all(dir) {
        warn!(agent = id, dir = %dir.display(), "cannot create the state folder: {e}");
    }
    let (saved, damaged) = Slots::load::<AgentCore>(dir, &stem, STATE_KIND);
    for d in damaged {
        warn!(agent = id, "unusable saved state: {d}");
    }
    let next_commit = saved.first().map_or(0, |(c, _)| c + 1);
    let core = match saved.into_iter().next() {
        Some((_, mut core)) if core.fits(grant) => {
            info!(agent = id, z = core.z(), "resumed from its saved state");
            core.rebind(grant);
            core
        }
        Some(_) => {
            warn!(
                agent = id,
                "saved state is for another robot or run: starting afresh"
            );
            fresh()?
        }
        None => fresh()?,
    };
    let slots = match Slots::open(dir, &stem, STATE_KIND, next_commit, false) {
        Ok(s) => Some(s),
        Err(e) => {
            warn!(agent = id, "cannot save its state: {e}");
            None
        }
    };
    Ok((core, slots))
}

#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    #[error("agent {id}: zenoh failed to {what}: {source}")]
    Zenoh {
        id: u32,
        what: &'static str,
        source: zenoh::Error,
    },
    #[error("agent {id}: the world refused the join: {reason}")]
    Refused { id: u32, reason: String },
    #[error("agent {id}: encoding failed: {source}")]
    Encode { id: u32, source: codec::CodecError },
    /// The opinion went out of the model's domain (not finite) at `tick`: worded as
    /// `sim` words the same failure.
    #[error("agent {id} at tick {tick}: {source}")]
    Diverged {
        id: u32,
        tick: u64,
        source: nodswarm_agent_core::decision::Implausible,
    },
    /// Cannot happen with a grant `join` accepted: it checks every grant first.
    #[error("agent {id}: the grant cannot drive the model: {source}")]
    Implausible {
        id: u32,
        source: nodswarm_agent_core::decision::Implausible,
    },
}

/// How an agent's run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AgentExit {
    /// The world said the run is over.
    Finished,
    /// Shut down from outside (signal) before the end.
    Interrupted,
}

/// This agent: its robot, and its public instance and secret claim (see `JoinRequest`),
/// drawn when it starts; each agent draws its own, also when one process hosts several
/// (`host`), so to the world each is a holder of its own.
#[derive(Debug, Clone, Copy)]
struct Me {
    id: u32,
    instance: u64,
    claim: u64,
}

/// The drops of every kind the agent counts, shared with Zenoh's callback.
#[derive(Debug, Clone, Default)]
struct Drops(Arc<Mutex<DropCounter>>);

impl Drops {
    /// Counts a dropped input; the first of each kind is logged.
    fn record(&self, id: u32, kind: DropKind, why: &dyn std::fmt::Display) {
        let first = self
            .0
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .record(kind);
        if first {
            warn!(
                agent = id,
                kind = kind.log_name(),
                "dropped input (logged once per kind, counted always): {why}"
            );
        }
    }
}

impl Drops {
    /// Logs what was dropped over the whole run, by kind, if anything was.
    fn log_tally(&self, id: u32) {
        let tally = self
            .0
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .tally();
        if !tally.is_empty() {
            info!(agent = id, "dropped inputs: {tally}");
        }
    }
}

/// What may take the place of the latest observation: the world's observation of this
/// agent's robot while this process holds it, or the end of the run whoever holds it.
fn accept_observation(me: Me, bytes: &[u8], drops: &Drops) -> Option<Observation> {
    let obs = match codec::decode::<Observation>(bytes) {
        Ok(obs) => obs,
        Err(e) => {
            drops.record(me.id, DropKind::MalformedObservation, &e);
            return None;
        }
    };
    if obs.agent != me.id || (obs.holder != me.instance && !obs.finished) {
        let why = format!(
            "observation for agent {} held by {:016x}",
            obs.agent, obs.holder
        );
        drops.record(me.id, DropKind::ForeignObservation, &why);
        return None;
    }
    if let Err(e) = check_observation(&obs) {
        // Well-formed and addressed to this process, but not from a world: a NaN or
        // out-of-range value would drive the model out of its domain. Wait for the real
        // one.
        drops.record(me.id, DropKind::ImplausibleObservation, &e);
        return None;
    }
    Some(obs)
}

/// Runs agent `opts.id` until the world finishes the run or `shutdown` fires.
///
/// With `step_in_callback`, the agent steps in Zenoh's callback: an observation that
/// passes the filter is answered there, on the thread that received it, with no hand-off
/// to a task (a wake-up and a context switch per step saved), and this task only joins,
/// watches for silences (a timer, not woken by observations) and re-joins. Without it,
/// the callback keeps the newest observation and wakes this task, which steps it. While
/// the task asks the world, the agent is away, and the newest observation waits for it,
/// as one loop did.
pub async fn run(
    session: Session,
    opts: AgentOptions,
    shutdown: CancellationToken,
) -> Result<AgentExit, AgentError> {
    let id = opts.id;
    let me = Me {
        id,
        instance: session_token(),
        claim: session_token(),
    };
    let shared = Arc::new(Shared::new(opts.step_in_callback));
    let Wires {
        _token,
        observations,
        commands,
        telemetry,
        drops,
    } = declare(&session, &opts.keys, me, &shared).await?;
    let grant = match join(&session, &opts, me, &shutdown).await? {
        Joined::Granted(grant) => *grant,
        Joined::Ended(exit) => return Ok(exit),
    };
    let (core, save_to) = initial_core(&opts, &grant)?;
    let agent = Agent {
        session,
        opts,
        commands,
        telemetry,
        grant,
        core,
        save_to,
        rolled_back_warned: false,
        last: None,
        me,
        drops: drops.clone(),
        last_seen: Instant::now(),
    };
    let base = agent.opts.silence_before_rejoin;
    shared.attend(agent);
    let exit = watch(&shared, base, &shutdown).await;
    shared.close();
    drop(observations);
    drops.log_tally(id);
    exit
}

/// Until the run ends: the end the callback reports, a shutdown, or a silence of the
/// world, which it asks whether it still knows this agent (`Agent::on_silence`). The
/// first silence is noticed `Pace::silence` after the last observation; each further one
/// in a row waits `Pace::after_silence`.
async fn watch(
    shared: &Shared,
    base: Duration,
    shutdown: &CancellationToken,
) -> Result<AgentExit, AgentError> {
    let mut silence = base;
    let mut seen = shared.seen();
    let mut deadline = Instant::now() + silence;
    loop {
        tokio::select! {
            biased;
            _ = shutdown.cancelled() => return Ok(AgentExit::Interrupted),
            _ = shared.wake.notified() => {
                if let Some(end) = shared.step_pending() {
                    return end;
                }
                continue;
            }
            _ = tokio::time::sleep_until(deadline) => {}
        }
        let (now_seen, first, last) = shared.pace(base);
        if now_seen != seen {
            seen = now_seen;
            silence = first;
            deadline = last.unwrap_or_else(Instant::now) + silence;
            if deadline > Instant::now() {
                continue;
            }
        }
        silence = shared.after_silence(silence, base);
        let Some(mut agent) = shared.away() else {
            // Only this task takes the agent away: it ended meanwhile.
            continue;
        };
        match agent.on_silence(shutdown).await {
            Ok(None) => shared.attend(agent),
            Ok(Some(exit)) => return Ok(exit),
            Err(e) => return Err(e),
        }
        deadline = Instant::now() + silence;
    }
}

/// What the callback and the agent's task share: the agent itself while it attends to
/// observations, the newest observation not stepped yet, and how its run ended if a step
/// saw the end.
struct Shared {
    state: Mutex<Stepping>,
    /// Woken when an observation waits for the task, or a step set `Stepping::end`.
    wake: tokio::sync::Notify,
    /// `AgentOptions::step_in_callback`.
    in_callback: bool,
}

#[derive(Default)]
struct Stepping {
    /// The joined agent; `None` before the join and while it asks the world again.
    agent: Option<Agent>,
    /// The newest observation that arrived while the agent was away.
    pending: Option<Observation>,
    /// Observations accepted so far.
    seen: u64,
    pace: Pace,
    /// How the run ended, seen in the callback (the world finished it, or a step failed).
    end: Option<Result<AgentExit, AgentError>>,
    /// The task is done: nothing more is stepped.
    closed: bool,
}

impl Shared {
    fn new(in_callback: bool) -> Self {
        Self {
            state: Mutex::default(),
            wake: tokio::sync::Notify::new(),
            in_callback,
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Stepping> {
        self.state
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// An observation that passed the filter, in Zenoh's callback: stepped at once if the
    /// agent attends and steps in the callback; else kept (the newest only), and the task
    /// woken if the agent attends.
    fn observe(&self, obs: Observation) {
        let mut s = self.lock();
        if s.closed || s.end.is_some() {
            return;
        }
        s.seen += 1;
        s.pace.observed(Instant::now());
        match s.agent.as_mut() {
            Some(agent) if self.in_callback => {
                let stepped = agent.on_observation(&obs);
                self.settle(&mut s, stepped);
            }
            Some(_) => {
                s.pending = Some(obs);
                self.wake.notify_one();
            }
            None => s.pending = Some(obs),
        }
    }

    /// In the task: steps the observation waiting, if the agent attends; how the run
    /// ended, if it has.
    fn step_pending(&self) -> Option<Result<AgentExit, AgentError>> {
        let mut s = self.lock();
        if s.end.is_none() && s.agent.is_some() {
            if let Some(obs) = s.pending.take() {
                let stepped = s.agent.as_mut().map(|agent| agent.on_observation(&obs));
                if let Some(stepped) = stepped {
                    self.settle(&mut s, stepped);
                }
            }
        }
        s.end.take()
    }

    /// The agent attends to observations (again): the one kept meanwhile first.
    fn attend(&self, mut agent: Agent) {
        let mut s = self.lock();
        if let Some(obs) = s.pending.take() {
            let stepped = agent.on_observation(&obs);
            self.settle(&mut s, stepped);
        }
        s.agent = Some(agent);
    }

    /// The agent leaves the callback (to ask the world); `None` once the run has ended.
    fn away(&self) -> Option<Agent> {
        let mut s = self.lock();
        if s.end.is_some() {
            return None;
        }
        s.agent.take()
    }

    /// A step's outcome: the end of the run, if it is one, for the task.
    fn settle(&self, s: &mut Stepping, stepped: Result<Option<AgentExit>, AgentError>) {
        let end = match stepped {
            Ok(None) => return,
            Ok(Some(exit)) => Ok(exit),
            Err(e) => Err(e),
        };
        s.end = Some(end);
        self.wake.notify_one();
    }

    fn seen(&self) -> u64 {
        self.lock().seen
    }

    /// Observations so far, the first silence after one, and when the last arrived.
    fn pace(&self, base: Duration) -> (u64, Duration, Option<Instant>) {
        let s = self.lock();
        (s.seen, s.pace.silence(base), s.pace.last)
    }

    fn after_silence(&self, silence: Duration, base: Duration) -> Duration {
        self.lock().pace.after_silence(silence, base)
    }

    /// The task is done: the callback steps nothing more.
    fn close(&self) {
        let mut s = self.lock();
        s.closed = true;
        s.agent = None;
    }

    /// The subscriber ended (its session closed) before the task was done.
    fn subscriber_closed(&self, id: u32) {
        let mut s = self.lock();
        if s.closed || s.end.is_some() {
            return;
        }
        warn!(agent = id, "observation channel closed");
        s.end = Some(Ok(AgentExit::Interrupted));
        self.wake.notify_one();
    }
}

/// Held by the observation callback: when Zenoh drops the callback (the subscriber or its
/// session closed), the task learns that no observation will come.
struct OnClose {
    shared: Arc<Shared>,
    id: u32,
}

impl Drop for OnClose {
    fn drop(&mut self) {
        self.shared.subscriber_closed(self.id);
    }
}

/// What an agent declares on the bus before it joins, held for as long as it runs.
struct Wires {
    /// Its liveliness token: the world sees it alive while this is held.
    _token: LivelinessToken,
    /// The subscriber to its own observations, which steps the agent in `shared`.
    observations: Subscriber<()>,
    commands: KeyExpr<'static>,
    telemetry: KeyExpr<'static>,
    drops: Drops,
}

/// Declares agent `me`'s liveliness token, its observation subscriber (feeding `shared`)
/// and its command and telemetry keys.
async fn declare(
    session: &Session,
    keys: &Keys,
    me: Me,
    shared: &Arc<Shared>,
) -> Result<Wires, AgentError> {
    let id = me.id;
    let zerr = |what: &'static str| move |source| AgentError::Zenoh { id, what, source };
    let _token = session
        .liveliness()
        .declare_token(keys.alive_agent(id, me.instance))
        .await
        .map_err(zerr("declare its liveliness token"))?;
    // Latest-wins: what passes the filter is stepped at once, or kept as the newest
    // while the agent is away. The callback never waits for the task.
    let drops = Drops::default();
    let filter_drops = drops.clone();
    let on_close = OnClose {
        shared: shared.clone(),
        id,
    };
    let observations = session
        .declare_subscriber(keys.observation(id))
        .callback(move |sample| {
            let bytes = sample.payload().to_bytes();
            if let Some(obs) = accept_observation(me, &bytes, &filter_drops) {
                on_close.shared.observe(obs);
            }
        })
        .await
        .map_err(zerr("subscribe to its observations"))?;
    // Keys declared once (the wire then carries a number), not publishers: a publisher
    // announces an interest in matching subscribers, which the router weighs against
    // every face it serves each time anything is declared, so that a storm of thousands
    // of agents starting at once stalled it past their leases.
    let commands = session
        .declare_keyexpr(keys.command(id))
        .await
        .map_err(zerr("declare its command key"))?;
    let telemetry = session
        .declare_keyexpr(keys.telemetry(id))
        .await
        .map_err(zerr("declare its telemetry key"))?;
    Ok(Wires {
        _token,
        observations,
        commands,
        telemetry,
        drops,
    })
}

/// The agent's state: its grant, its decision core and what it last answered.
struct Agent {
    session: Session,
    opts: AgentOptions,
    commands: KeyExpr<'static>,
    telemetry: KeyExpr<'static>,
    grant: JoinGrant,
    core: AgentCore,
    save_to: Option<Slots>,
    rolled_back_warned: bool,
    /// The last command sent: a repeated observation of the same tick gets the same bytes.
    last: Option<(u64, Vec<u8>)>,
    me: Me,
    drops: Drops,
    last_seen: Instant,
}

impl Agent {
    /// One observation (filtered already) in, one command out; `Some` when the world says
    /// the run is over.
    /// Runs in Zenoh's callback with `step_in_callback`: nothing in it waits (a put only
    /// queues the bytes for Zenoh's transmission, whose queue one command and one
    /// telemetry cannot fill, and the state file is written without fsync).
    fn on_observation(&mut self, obs: &Observation) -> Result<Option<AgentExit>, AgentError> {
        let id = self.opts.id;
        self.last_seen = Instant::now();
        if obs.finished {
            info!(agent = id, tick = obs.tick, "the world finished the run");
            return Ok(Some(AgentExit::Finished));
        }
        let Some(bytes) = self.command_for(obs)? else {
            return Ok(None);
        };
        self.session
            .put(&self.commands, bytes)
            .congestion_control(CongestionControl::Block)
            .priority(Priority::InteractiveHigh)
            .express(self.opts.express)
            .wait()
            .map_err(|source| AgentError::Zenoh {
                id,
                what: "publish its command",
                source,
            })?;
        Ok(None)
    }

    /// The command bytes for `obs`: the ones already sent for its tick, or a new step of
    /// the core (saved, and its telemetry published on the telemetry grid).
    fn command_for(&mut self, obs: &Observation) -> Result<Option<Vec<u8>>, AgentError> {
        let id = self.opts.id;
        if let Some((tick, bytes)) = &self.last {
            // Asked again for a tick it answered (a resend, or a world resumed from its
            // checkpoint of that tick): the same command, without stepping twice.
            if *tick == obs.tick {
                return Ok(Some(bytes.clone()));
            }
            if *tick > obs.tick && !self.rolled_back_warned && !self.opts.null {
                // Only a world resumed from an older checkpoint (its state lost in a power
                // cut) asks for an earlier tick: the opinion cannot rewind, so the agent
                // steps on, and the run is no longer reproducible.
                warn!(
                    agent = id,
                    answered = *tick,
                    asked = obs.tick,
                    "the world went back in time"
                );
                self.rolled_back_warned = true;
            }
        }
        if self.opts.null {
            return self.null_command(obs).map(Some);
        }
        let decision = match self.core.step(obs) {
            Ok(decision) => decision,
            // The observation passed the same check on its way in: what the core refused
            // is its own opinion, driven out of the model's domain by the scenario's
            // values. No later tick can repair it; the agent ends as `sim` does.
            Err(source) if source.field == "z" => {
                return Err(AgentError::Diverged {
                    id,
                    tick: obs.tick,
                    source,
                })
            }
            Err(e) => {
                self.drop_input(DropKind::ImplausibleObservation, &e);
                return Ok(None);
            }
        };
        if let Some(slots) = &mut self.save_to {
            if let Err(e) = slots.save(&self.core) {
                warn!(agent = id, "state not saved: {e}");
            }
        }
        let cmd = Command {
            agent: id,
            session: self.grant.session,
            tick: obs.tick,
            velocity: decision.velocity,
        };
        let bytes = codec::encode(&cmd).map_err(|source| AgentError::Encode { id, source })?;
        if obs.tick % u64::from(self.grant.telemetry_every.max(1)) == 0 {
            let t = codec::encode(&decision.telemetry)
                .map_err(|source| AgentError::Encode { id, source })?;
            // Block: the monitor records the opinion trajectories from telemetry.
            let sent = self
                .session
                .put(&self.telemetry, t)
                .congestion_control(CongestionControl::Block)
                .wait();
            if let Err(e) = sent {
                debug!(agent = id, "telemetry not sent: {e}");
            }
        }
        self.last = Some((obs.tick, bytes.clone()));
        Ok(Some(bytes))
    }

    /// A null agent's answer: stand still, for this tick and this session.
    fn null_command(&mut self, obs: &Observation) -> Result<Vec<u8>, AgentError> {
        let id = self.opts.id;
        let cmd = Command {
            agent: id,
            session: self.grant.session,
            tick: obs.tick,
            velocity: [0.0, 0.0].into(),
        };
        let bytes = codec::encode(&cmd).map_err(|source| AgentError::Encode { id, source })?;
        self.last = Some((obs.tick, bytes.clone()));
        Ok(bytes)
    }

    /// Counts a dropped input; the first of each kind is logged.
    fn drop_input(&self, kind: DropKind, why: &dyn std::fmt::Display) {
        self.drops.record(self.opts.id, kind, why);
    }

    /// The world is quiet: hold still (send nothing), keep the token, and check that the
    /// world still counts this agent as live; a new session means it had dropped it.
    async fn on_silence(
        &mut self,
        shutdown: &CancellationToken,
    ) -> Result<Option<AgentExit>, AgentError> {
        let id = self.opts.id;
        info!(
            agent = id,
            silent_s = self.last_seen.elapsed().as_secs_f64(),
            "no observation; asking the world"
        );
        let g = match join(&self.session, &self.opts, self.me, shutdown).await? {
            Joined::Granted(g) => *g,
            Joined::Ended(exit) => return Ok(Some(exit)),
        };
        if g.session != self.grant.session {
            info!(agent = id, tick = g.tick, "re-joined with a new session");
            // With its own saved state the robot keeps its opinion; without, it starts
            // afresh from where it stands.
            if self.opts.state_dir.is_none() {
                self.core =
                    AgentCore::new(&g).map_err(|source| AgentError::Implausible { id, source })?;
            } else {
                self.core.rebind(&g);
            }
            self.last = None;
            self.grant = g;
        }
        Ok(None)
    }
}

/// How asking to join ended.
enum Joined {
    Granted(Box<JoinGrant>),
    /// The world said the run is over, or `shutdown` fired.
    Ended(AgentExit),
}

/// Asks the world to join until it accepts, says the run is over, or refuses for good (or
/// `shutdown` fires). The number of attempts is not bounded: a robot waits for its world as long as
/// it runs, and for a previous agent of its robot to be gone (`JoinReply::Held`). Each
/// attempt waits for its answer at most `join_timeout`, twice that after one that timed out,
/// and so on up to `MAX_JOIN_WAIT_FACTOR` times; the pause between two is at most 1 s.
async fn join(
    session: &Session,
    opts: &AgentOptions,
    me: Me,
    shutdown: &CancellationToken,
) -> Result<Joined, AgentError> {
    let id = opts.id;
    let request = JoinRequest {
        agent: id,
        pid: std::process::id(),
        host: hostname(),
        instance: me.instance,
        claim: me.claim,
    };
    let payload = codec::encode(&request).map_err(|source| AgentError::Encode { id, source })?;
    let started = Instant::now();
    let mut attempt = 0u32;
    let mut wait = opts.join_timeout;
    loop {
        attempt += 1;
        let asked_at = Instant::now();
        let replies = session
            .get(opts.keys.join(id))
            .payload(payload.clone())
            .timeout(wait)
            .await
            .map_err(|source| AgentError::Zenoh {
                id,
                what: "query the world",
                source,
            })?;
        let answer = tokio::select! {
            _ = shutdown.cancelled() => return Ok(Joined::Ended(AgentExit::Interrupted)),
            r = replies.recv_async() => r,
        };
        if let Ok(reply) = answer {
            match reply.result() {
                Ok(sample) => match codec::decode::<JoinReply>(&sample.payload().to_bytes()) {
                    Ok(JoinReply::Accepted(grant)) if grant.agent == id => {
                        match check_grant(&grant) {
                            Ok(()) => {
                                info!(agent = id, tick = grant.tick, attempt, "joined the world");
                                return Ok(Joined::Granted(Box::new(grant)));
                            }
                            // Not from a world (the world validated its scenario): keep
                            // asking, a real answer may follow.
                            Err(e) => warn!(
                                agent = id,
                                kind = DropKind::ImplausibleGrant.log_name(),
                                "dropped a join grant: {e}"
                            ),
                        }
                    }
                    Ok(JoinReply::Accepted(grant)) => {
                        warn!(
                            agent = id,
                            "the world granted agent {} instead", grant.agent
                        )
                    }
                    Ok(JoinReply::Over) => {
                        info!(agent = id, "the world finished the run");
                        return Ok(Joined::Ended(AgentExit::Finished));
                    }
                    Ok(JoinReply::Held { pid }) => {
                        if attempt % 10 == 1 {
                            info!(
                                agent = id,
                                holder_pid = ?pid,
                                "the robot is still held by a live agent; waiting for it to go"
                            );
                        }
                    }
                    Ok(JoinReply::Refused { reason }) => {
                        return Err(AgentError::Refused { id, reason })
                    }
                    Err(e) => warn!(agent = id, "undecodable join reply: {e}"),
                },
                Err(e) => warn!(agent = id, "join query failed: {e:?}"),
            }
        }
        if attempt % 10 == 1 {
            info!(
                agent = id,
                waited_s = started.elapsed().as_secs(),
                "no world answered yet; retrying"
            );
        }
        // Unanswered for the whole wait: the world is there but busy; wait longer next
        // time. (With no world at all the query ends at once, unanswered.)
        if asked_at.elapsed() >= wait {
            wait = (wait * 2).min(opts.join_timeout * MAX_JOIN_WAIT_FACTOR);
        }
        // No world yet (or it is busy): back off, 100 ms more each time, up to 1 s.
        let pause = Duration::from_millis(100 * u64::from(attempt.min(10)));
        tokio::select! {
            _ = shutdown.cancelled() => return Ok(Joined::Ended(AgentExit::Interrupted)),
            _ = tokio::time::sleep(pause) => {}
        }
    }
}

fn hostname() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|h| h.trim().to_owned())
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use nodswarm_protocol::Observation;

    use super::*;

    const ME: Me = Me {
        id: 3,
        instance: 0xabc,
        claim: 0xdef,
    };

    fn real() -> Observation {
        Observation {
            agent: 3,
            holder: 0xabc,
            tick: 7,
            t_s: 0.35,
            dt_s: 0.05,
            position: [0.7, 0.1].into(),
            picked: 0,
            picked_total: 2,
            patch: None,
            u_signal: None,
            finished: false,
        }
    }

    fn bytes(obs: &Observation) -> Vec<u8> {
        codec::encode(obs).expect("encodes")
    }

    /// Observations at `gaps` (in ms) after a start, as a pace.
    fn pace_of(gaps_ms: &[u64]) -> Pace {
        let mut pace = Pace::default();
        let mut at = Instant::now();
        pace.observed(at);
        for &g in gaps_ms {
            at += Duration::from_millis(g);
            pace.observed(at);
        }
        pace
    }

    #[test]
    fn a_slow_world_is_given_four_of_its_own_ticks_before_it_counts_as_silent() {
        let base = Duration::from_secs(1);
        // A fast world, and one whose pace is not known yet: the configured silence.
        assert_eq!(pace_of(&[10; PACE_WINDOW]).silence(base), base);
        assert_eq!(pace_of(&[]).silence(base), base);
        // A slow world's first ticks: four of them, at most the longest silence of the
        // doubling (8 s) until the pace is known.
        assert_eq!(
            pace_of(&[500, 700]).silence(base),
            Duration::from_millis(500 * u64::from(SILENCE_PACES))
        );
        assert_eq!(
            pace_of(&[5_000; PACE_WINDOW - 1]).silence(base),
            base * MAX_SILENCE_FACTOR
        );
        assert_eq!(pace_of(&[30_000]).silence(base), base * MAX_SILENCE_FACTOR);
        // A world ticking every 2 s: 8 s.
        assert_eq!(
            pace_of(&[2_000; PACE_WINDOW]).silence(base),
            Duration::from_millis(2_000 * u64::from(SILENCE_PACES))
        );
        // One long gap (a world restarted) among fast ticks does not stretch the silence.
        let mut gaps = [10; PACE_WINDOW];
        gaps[PACE_WINDOW - 1] = 30_000;
        assert_eq!(pace_of(&gaps).silence(base), base);
        // The pace follows the world: fast again after a slow spell.
        let mut gaps = vec![2_000; PACE_WINDOW];
        gaps.extend([10; PACE_WINDOW]);
        assert_eq!(pace_of(&gaps).silence(base), base);
    }

    #[test]
    fn only_the_worlds_observation_of_this_robot_for_this_process_gets_through() {
        let drops = Drops::default();
        assert_eq!(
            accept_observation(ME, &bytes(&real()), &drops),
            Some(real())
        );
        let mut nan = real();
        nan.position.x = f64::NAN;
        let mut other_robot = real();
        other_robot.agent = 4;
        let mut other_process = real();
        other_process.holder = 0xabd;
        let rejected = [
            b"garbage".to_vec(),
            vec![0; 64 * 1024],
            bytes(&nan),
            bytes(&other_robot),
            bytes(&other_process),
        ];
        for b in &rejected {
            assert_eq!(accept_observation(ME, b, &drops), None);
        }
        assert_eq!(
            drops.0.lock().expect("lock").tally(),
            "malformed_observation=2 foreign_observation=2 implausible_observation=1"
        );
    }

    #[test]
    fn the_end_of_the_run_is_taken_whoever_holds_the_robot() {
        let mut end = real();
        end.holder = 0x999;
        end.finished = true;
        let drops = Drops::default();
        assert_eq!(accept_observation(ME, &bytes(&end), &drops), Some(end));
    }
}
