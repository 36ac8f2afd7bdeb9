//! The world's loop: its state in one struct (`WorldLoop`) and one method per input, like
//! a server's handler applying one command at a time; the wait before tick 0 (`start`),
//! after a restart (`resume`), and after the last tick (`finish`); the ticks themselves
//! are its part `clock`, which drives the clock's own type (`TickClock`). It changes the
//! world only through the core's methods, and publishes only through `Outputs`.

mod clock;
mod stall;

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::time::Duration;

use nodswarm_bus::{InboxReceiver, Lost};
use nodswarm_protocol::wall::session_token;
use nodswarm_protocol::{
    codec, Command, DropCounter, DropKind, EventKind, EventLogChunk, FaultAck, FaultReport,
    JoinReply, JoinRequest, WorldState,
};
use nodswarm_world_core::{Claimant, CommandRejection, JoinRefusal, World};
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;
use tracing::{debug, info, warn};
use zenoh::query::Query;
use zenoh::Session;

use self::clock::TickClock;
use super::inputs::Input;
use super::options::{WorldError, WorldOptions};
use super::publish::Outputs;
use super::Ran;

/// How long a finished world waits at most for a late monitor to take the final state.
const MONITOR_LINGER: Duration = Duration::from_secs(30);

/// Events per answer to an event-log query.
const LOG_CHUNK: usize = 4096;

/// At most this many inputs are handled before the joins among them are committed.
const JOIN_BATCH: usize = 1024;

/// How long the world waits for the answer when it re-reads the agents' liveliness.
const PRESENCE_QUERY_TIMEOUT: Duration = Duration::from_secs(2);

/// How long a world stopped by a signal waits at most for the monitor to take its last
/// state and event log and leave.
const INTERRUPT_LINGER: Duration = Duration::from_secs(10);

/// The world, what it writes to, what it reads from, and what the loop knows beyond the
/// world: liveliness, drops, the clock.
pub(super) struct WorldLoop {
    pub(super) world: World,
    pub(super) out: Outputs,
    pub(super) rx: InboxReceiver<Input>,
    /// What the inbox's lanes had dropped when the loop last looked.
    lost_seen: Lost,
    /// For re-reading the agents' liveliness tokens when a presence input was lost.
    session: Session,
    pub(super) opts: WorldOptions,
    pub(super) shutdown: CancellationToken,
    pub(super) monitor_alive: bool,
    monitor_tokens: u32,
    /// The agent processes whose liveliness token is present, per robot id: a robot's
    /// agent is dead when its holder's instance leaves this set.
    tokens: HashMap<u32, BTreeSet<u64>>,
    drops: DropCounter,
    /// The lockstep or realtime clock, with the commands it collects.
    clock: TickClock,
    /// The world's own stalls (SIGSTOP, starvation), measured by its clock.
    stalls: stall::StallWatch,
    /// Agents whose token went just after a stall of the world's own, and until when
    /// their token may come back before they count as dead (`stall`).
    suspects: BTreeMap<u32, Instant>,
}

/// What a bounded wait for one input ended with.
pub(super) enum Waited {
    Handled,
    TimedOut,
    /// Every declaration is gone.
    Closed,
}

impl WorldLoop {
    pub(super) fn new(
        world: World,
        out: Outputs,
        rx: InboxReceiver<Input>,
        session: Session,
        opts: WorldOptions,
        shutdown: CancellationToken,
    ) -> Self {
        let clock = TickClock::new(
            opts.clock,
            world.robot_count() as usize,
            opts.wait_for_monitor,
            world.scenario().dt_s,
        );
        Self {
            world,
            out,
            rx,
            lost_seen: Lost::default(),
            session,
            opts,
            shutdown,
            monitor_alive: false,
            monitor_tokens: 0,
            tokens: HashMap::new(),
            drops: DropCounter::default(),
            clock,
            stalls: stall::StallWatch::start(),
            suspects: BTreeMap::new(),
        }
    }

    /// Starts or resumes, runs every tick, then ends the run: see `shell::run`. Stopped
    /// by a signal first, it stands at its tick and says so (`interrupted`).
    pub(super) async fn run(mut self, resumed: bool) -> Result<Ran, WorldError> {
        let ticked = self.run_ticks(resumed).await;
        // Every tick is over: what comes after (the linger) is no tick of the clock's.
        let lateness = self.clock.take_lateness();
        let state = match ticked {
            Ok(()) => self.finish().await,
            Err(WorldError::Interrupted) => self.interrupted().await,
            Err(e) => Err(e),
        }?;
        Ok(Ran { state, lateness })
    }

    /// The start or the resume, and every tick.
    async fn run_ticks(&mut self, resumed: bool) -> Result<(), WorldError> {
        if resumed {
            self.resume().await?;
        } else {
            self.start().await?;
        }
        self.clock.start_ticks();
        while !self.world.is_finished() {
            // A tick with no live agent waits for nothing, so nothing in it looks at the
            // stop: without this a world whose agents are all gone ignored SIGINT and
            // SIGTERM until it had stepped every tick left.
            if self.shutdown.is_cancelled() {
                return Err(WorldError::Interrupted);
            }
            self.wait_for_monitor().await?;
            self.tick().await?;
        }
        Ok(())
    }

    /// Handles the next input, or gives up at `until` or on shutdown.
    pub(super) async fn wait_until(&mut self, until: Instant) -> Result<Waited, WorldError> {
        tokio::select! {
            _ = self.shutdown.cancelled() => Err(WorldError::Interrupted),
            _ = tokio::time::sleep_until(until) => Ok(Waited::TimedOut),
            input = self.rx.recv() => match input {
                None => Ok(Waited::Closed),
                Some(input) => {
                    self.on_input(input).await?;
                    Ok(Waited::Handled)
                }
            },
        }
    }

    /// Before tick 0: waits for every robot's agent (and the monitor), so that a run does
    /// not depend on how fast processes start; then logs the initial trash and the start.
    /// The join timeout counts from the last join: thousands of processes starting take
    /// longer than any fixed bound, and the world waits as long as agents keep coming.
    async fn start(&mut self) -> Result<(), WorldError> {
        let n = self.world.robot_count();
        let mut start_by = Instant::now() + self.opts.join_timeout;
        let mut progress = 0;
        info!(robots = n, "waiting for agents to join");
        loop {
            let joined = self.world.live_agents().count() as u32;
            if joined == n && (self.monitor_alive || !self.opts.wait_for_monitor) {
                break;
            }
            if joined > progress {
                progress = joined;
                start_by = Instant::now() + self.opts.join_timeout;
            }
            match self.wait_until(start_by).await? {
                Waited::Handled => {}
                Waited::Closed => break,
                Waited::TimedOut => {
                    warn!(
                        joined,
                        robots = n,
                        monitor = self.monitor_alive,
                        "join timeout: starting with the agents present"
                    );
                    // The monitor had the same time: the ticks do not wait for it again.
                    if !self.monitor_alive {
                        self.clock.waive_monitor();
                    }
                    break;
                }
            }
        }
        let started = self.world.live_agents().count() as u32;
        let mut events = self.world.initial_trash_events();
        events.push(self.world.event(EventKind::Started { agents: started }));
        self.out.commit(&self.world, events).await?;
        // The state at t = 0, everyone joined: the first row of every time series.
        self.out.state(&self.world.snapshot()).await?;
        info!(
            agents = started,
            ticks = self.world.snapshot().ticks_total,
            "run started"
        );
        Ok(())
    }

    /// A restarted world: waits for the agents that were live at the checkpoint to
    /// reconnect (their Zenoh clients do so by themselves) and for the monitor, marks the
    /// missing ones dead after `resume_grace`, and logs the resume.
    async fn resume(&mut self) -> Result<(), WorldError> {
        if self.world.is_finished() {
            // Killed while lingering after the end: nothing to resume, only the final
            // state to serve again (the agents have left).
            self.out.state(&self.world.snapshot()).await?;
            info!(tick = self.world.tick(), "restarted after the end");
            return Ok(());
        }
        let expected: BTreeSet<u32> = self.world.live_agents().collect();
        info!(
            tick = self.world.tick(),
            agents = expected.len(),
            "resuming: waiting for the live agents to reconnect"
        );
        let give_up_at = Instant::now() + self.opts.resume_grace;
        loop {
            let back = expected.iter().all(|id| self.holder_live(*id));
            let reported = self
                .opts
                .await_fault_report
                .is_none_or(|id| self.out.store.fault_seq(id).is_some());
            if back && reported && (self.monitor_alive || !self.opts.wait_for_monitor) {
                break;
            }
            match self.wait_until(give_up_at).await? {
                Waited::Handled => {}
                Waited::Closed | Waited::TimedOut => break,
            }
        }
        let mut events = Vec::new();
        for id in expected {
            if !self.holder_live(id) {
                warn!(agent = id, "did not reconnect after the restart: dead");
                events.extend(self.world.mark_dead(id));
            }
        }
        events.push(self.world.event(EventKind::Resumed {
            ticks: self.world.tick(),
        }));
        self.out.commit(&self.world, events).await?;
        self.out.state(&self.world.snapshot()).await?;
        info!(tick = self.world.tick(), "resumed");
        Ok(())
    }

    /// Stopped by a signal before the last tick: the world stands at the last tick it
    /// completed (a tick in progress is dropped, as a kill would drop it), logs one
    /// `Interrupted` event at it and publishes its state, and from then on changes
    /// nothing: no tick, no death (agents stopped after it are not dead of anything the
    /// run did), no join (answered "the run is over"), no fault report. It tells every
    /// live agent that the run is over, as at the end, until it has left (at most the
    /// linger time), and serves its state and event log until the monitor has taken them
    /// and left (at most `INTERRUPT_LINGER`); then it ends with `WorldError::Interrupted`.
    async fn interrupted(mut self) -> Result<WorldState, WorldError> {
        if self.world.is_finished() {
            return self.finish().await;
        }
        self.clock.abandon_tick();
        let tick = self.world.tick();
        let event = self.world.event(EventKind::Interrupted);
        self.out.commit(&self.world, vec![event]).await?;
        self.out.state(&self.world.snapshot()).await?;
        warn!(tick, "interrupted: the world stands at this tick");
        let linger_until = Instant::now() + self.opts.linger;
        let monitor_until = Instant::now() + INTERRUPT_LINGER;
        let mut staying: BTreeSet<u32> = self.world.live_agents().collect();
        let mut resend = tokio::time::interval(Duration::from_millis(100));
        loop {
            let now = Instant::now();
            let agents_done = staying.is_empty() || now >= linger_until;
            let monitor_done = !self.monitor_alive || now >= monitor_until;
            if agents_done && monitor_done {
                break;
            }
            let until = match (agents_done, monitor_done) {
                (true, _) => monitor_until,
                (false, true) => linger_until,
                (false, false) => linger_until.min(monitor_until),
            };
            tokio::select! {
                _ = tokio::time::sleep_until(until) => {}
                _ = resend.tick(), if !agents_done => {
                    self.out.tell_over(&self.world, staying.iter().copied()).await?;
                }
                input = self.rx.recv() => match input {
                    None => break,
                    Some(Input::AgentToken { id, instance, alive }) => {
                        self.note_token(id, instance, alive);
                        if !self.holder_live(id) {
                            staying.remove(&id);
                        }
                    }
                    Some(Input::MonitorToken { alive }) => self.on_monitor_token(alive),
                    Some(Input::StateQuery(query)) => self.on_state_query(query).await,
                    // A monitor that stalled before the stop still takes its missed ticks.
                    Some(Input::StateRingQuery(query)) => self.on_state_ring_query(query).await?,
                    Some(Input::LogQuery(query)) => self.on_log_query(query).await?,
                    Some(Input::Join(query)) => {
                        let bytes = codec::encode(&JoinReply::Over)?;
                        if let Err(e) = query.reply(query.key_expr().clone(), bytes).await {
                            warn!("could not answer a join: {e}");
                        }
                    }
                    // Unanswered: the launcher gives up on it, and the log stays closed.
                    Some(Input::Fault(_) | Input::Command(_) | Input::BadCommand(_)) => {}
                },
            }
        }
        if self.monitor_alive {
            warn!("the monitor did not leave within {INTERRUPT_LINGER:?} of the stop");
        }
        // A last moment for the final messages to flush before the session closes.
        tokio::time::sleep(Duration::from_millis(100)).await;
        info!(tick, "interrupted: stopped");
        Err(WorldError::Interrupted)
    }

    /// After the last tick: the final state, a finish event, then the final observation,
    /// until the agents and a late monitor have left.
    async fn finish(mut self) -> Result<WorldState, WorldError> {
        let final_state = self.world.snapshot();
        self.out.state(&final_state).await?;
        if !self.out.store.has_finished() {
            let finished = self.world.event(EventKind::Finished);
            self.out.commit(&self.world, vec![finished]).await?;
        }
        info!(ticks = final_state.tick, "run finished");
        // Tell every agent to stop, again and again until its token is gone (an agent
        // leaves when told) or the linger time is up: one lost or overwritten observation
        // must not leave an agent waiting for a world that has ended.
        // The monitor leaves once it has the final state; one that is late (hung,
        // restarting) may still ask for the state and the event log, so wait for it too,
        // longer.
        let linger_until = Instant::now() + self.opts.linger;
        let monitor_until = Instant::now() + self.opts.linger.max(MONITOR_LINGER);
        let mut staying: BTreeSet<u32> = self.world.live_agents().collect();
        let mut resend = tokio::time::interval(Duration::from_millis(100));
        loop {
            let now = Instant::now();
            let agents_done = staying.is_empty() || now >= linger_until;
            let monitor_done =
                !self.opts.wait_for_monitor || !self.monitor_alive || now >= monitor_until;
            if agents_done && monitor_done {
                break;
            }
            let until = if agents_done {
                monitor_until
            } else {
                linger_until
            };
            tokio::select! {
                _ = tokio::time::sleep_until(until) => {}
                _ = self.shutdown.cancelled() => break,
                _ = resend.tick() => {
                    self.out.observe_all(&self.world, staying.iter().copied()).await?;
                }
                input = self.rx.recv() => {
                    match input {
                        None => break,
                        // Agents leave once told the run is over: not deaths.
                        Some(Input::AgentToken { id, instance, alive }) => {
                            self.note_token(id, instance, alive);
                            if !self.holder_live(id) {
                                staying.remove(&id);
                            }
                        }
                        Some(input) => self.on_input(input).await?,
                    }
                }
            }
        }
        // A last moment for the final messages to flush before the session closes.
        tokio::time::sleep(Duration::from_millis(100)).await;
        Ok(final_state)
    }

    /// Handles `input`; if it left a join uncommitted, handles the inputs already waiting
    /// too (at most `JOIN_BATCH` in all), then commits the joins among them at once and
    /// answers them: a burst of joins costs one checkpoint, not one each.
    pub(super) async fn on_input(&mut self, input: Input) -> Result<(), WorldError> {
        self.dispatch(input).await?;
        let mut handled = 1;
        while self.out.has_deferred() && handled < JOIN_BATCH {
            let Ok(next) = self.rx.try_recv() else {
                break;
            };
            self.dispatch(next).await?;
            handled += 1;
        }
        self.out.flush(&self.world).await
    }

    /// Dispatches one input to its method.
    async fn dispatch(&mut self, input: Input) -> Result<(), WorldError> {
        self.account_lost_inputs().await?;
        match input {
            Input::Command(cmd) => self.on_command(cmd),
            Input::BadCommand(kind) => {
                let detail = match kind {
                    DropKind::WrongKey => "a command on another robot's key",
                    _ => "undecodable command",
                };
                self.drop_input(kind, detail);
            }
            Input::AgentToken {
                id,
                instance,
                alive,
            } => self.on_agent_token(id, instance, alive).await?,
            Input::MonitorToken { alive } => self.on_monitor_token(alive),
            Input::Join(query) => self.on_join(query).await?,
            Input::StateQuery(query) => self.on_state_query(query).await,
            Input::StateRingQuery(query) => self.on_state_ring_query(query).await?,
            Input::LogQuery(query) => self.on_log_query(query).await?,
            Input::Fault(query) => self.on_fault(query).await?,
        }
        Ok(())
    }

    /// A command: kept as the robot's latest, and, during a lockstep tick, as its command
    /// for this tick; a refused one is dropped and counted.
    fn on_command(&mut self, cmd: Command) {
        let max_age_ticks = self.clock.max_age_ticks();
        let tick = self.world.tick();
        let check = match self.world.check_command(&cmd) {
            Err(CommandRejection::StaleTick) if tick - cmd.tick <= max_age_ticks => Ok(()),
            Err(CommandRejection::StaleTick) if self.clock.is_repeat(&cmd) => {
                // The same command again, for a tick that ended with it: a slow agent
                // answering an observation the world re-sent while the first answer was
                // on its way. Nothing bad came in, so nothing is dropped or counted.
                debug!(
                    agent = cmd.agent,
                    tick = cmd.tick,
                    "a repeated command for a finished tick"
                );
                return;
            }
            other => other,
        };
        match check {
            // `check_command` accepted it, so its robot exists: the slots do too.
            Ok(()) => self.clock.accept(&cmd, tick),
            // Future ticks cannot come from an honest agent; duplicates of the current tick
            // after a resend are harmless and accepted above.
            Err(rejection) => {
                let kind = match rejection {
                    CommandRejection::UnknownAgent => DropKind::UnknownAgent,
                    CommandRejection::WrongSession => DropKind::WrongSession,
                    CommandRejection::StaleTick | CommandRejection::FutureTick => {
                        DropKind::StaleTick
                    }
                    CommandRejection::NonFinite => DropKind::NonFinite,
                };
                let detail = format!("agent {} tick {}", cmd.agent, cmd.tick);
                self.drop_input(kind, &detail);
            }
        }
    }

    /// An agent process's liveliness token came or went. A robot's agent is dead when the
    /// token of the process holding it goes; the tokens of other processes for the same
    /// robot (a restarted agent not joined yet, a refused intruder) change nothing.
    async fn on_agent_token(
        &mut self,
        id: u32,
        instance: u64,
        alive: bool,
    ) -> Result<(), WorldError> {
        self.note_token(id, instance, alive);
        if self.world.holder(id) == Some(instance) {
            if alive {
                self.on_holder_back(id);
            } else {
                self.on_holder_gone(id).await?;
            }
        }
        Ok(())
    }

    /// Records a liveliness change, without acting on it.
    fn note_token(&mut self, id: u32, instance: u64, alive: bool) {
        let live = self.tokens.entry(id).or_default();
        if alive {
            live.insert(instance);
        } else {
            live.remove(&instance);
        }
    }

    /// Robot `id`'s agent is gone: its robot stops, it owes no command, and the death is
    /// committed.
    async fn on_agent_gone(&mut self, id: u32) -> Result<(), WorldError> {
        if let Some(event) = self.world.mark_dead(id) {
            info!(
                agent = id,
                tick = self.world.tick(),
                "its agent is gone: the robot stops"
            );
            self.clock.agent_gone(id);
            self.out.commit(&self.world, vec![event]).await?;
        }
        Ok(())
    }

    /// Re-reads every agent's liveliness token from the bus and makes it the world's view:
    /// the repair for a presence change the inbox had no room for. A robot whose holder has no token is dead. An answer
    /// that did not complete in time changes nothing: a death is never inferred from a
    /// slow reply.
    pub(super) async fn reread_presence(&mut self) -> Result<(), WorldError> {
        let read =
            super::inputs::agent_tokens(&self.session, &self.out.keys, PRESENCE_QUERY_TIMEOUT)
                .await;
        let tokens = match read {
            Ok(Some(tokens)) => tokens,
            Ok(None) => {
                warn!("the liveliness query timed out: keeping the world's view");
                return Ok(());
            }
            Err(e) => {
                warn!("could not re-read the agents' liveliness: {e}");
                return Ok(());
            }
        };
        self.tokens = tokens;
        let back: Vec<u32> = self
            .suspects
            .keys()
            .copied()
            .filter(|id| self.holder_live(*id))
            .collect();
        for id in back {
            self.on_holder_back(id);
        }
        let gone: Vec<u32> = self
            .world
            .live_agents()
            .filter(|id| !self.holder_live(*id))
            .collect();
        for id in gone {
            warn!(agent = id, "its token is gone (the news was lost)");
            self.on_holder_gone(id).await?;
        }
        Ok(())
    }

    /// The monitor's liveliness token came or went. Counted, like agents' tokens: a
    /// restarted monitor may be seen before the old one is gone.
    fn on_monitor_token(&mut self, alive: bool) {
        if alive {
            self.monitor_tokens += 1;
        } else {
            self.monitor_tokens = self.monitor_tokens.saturating_sub(1);
        }
        self.monitor_alive = self.monitor_tokens > 0;
        if self.monitor_alive {
            self.clock.monitor_back();
        }
    }

    /// A join request: answered with a grant, or refused with the reason.
    async fn on_join(&mut self, query: Query) -> Result<(), WorldError> {
        let reply = match query.payload().map(|p| p.to_bytes()) {
            None => {
                self.drop_input(DropKind::Malformed, "join query without a payload");
                JoinReply::Refused {
                    reason: "join query without a JoinRequest payload".into(),
                }
            }
            Some(bytes) => match codec::decode::<JoinRequest>(&bytes) {
                Err(e) => {
                    self.drop_input(DropKind::Malformed, "undecodable join request");
                    JoinReply::Refused {
                        reason: format!("bad join request: {e}"),
                    }
                }
                Ok(req) => self.join(&query, req).await?,
            },
        };
        let bytes = codec::encode(&reply)?;
        self.out.answer_after_commit(query, bytes);
        Ok(())
    }

    /// A decoded join request on the key of its own agent joins the world, unless another
    /// live process holds the robot. Every refusal is counted.
    async fn join(&mut self, query: &Query, req: JoinRequest) -> Result<JoinReply, WorldError> {
        let key_id = self.out.keys.agent_id_of(query.key_expr().as_str());
        if key_id != Some(req.agent) {
            let reason = format!(
                "join request for agent {} on key {}",
                req.agent,
                query.key_expr()
            );
            self.drop_input(DropKind::WrongKey, &reason);
            return Ok(JoinReply::Refused { reason });
        }
        let who = Claimant {
            pid: req.pid,
            instance: req.instance,
            claim: req.claim,
        };
        let holder_live = self.holder_live(req.agent);
        Ok(
            match self
                .world
                .join(req.agent, who, session_token(), holder_live)
            {
                Ok((grant, event)) => {
                    if let Some(event) = event {
                        self.out.defer(event);
                    }
                    JoinReply::Accepted(grant)
                }
                Err(JoinRefusal::Over) => JoinReply::Over,
                Err(JoinRefusal::Held { pid }) => {
                    let detail = format!("agent {} asked by pid {}", req.agent, req.pid);
                    self.drop_input(DropKind::JoinHeld, &detail);
                    JoinReply::Held { pid }
                }
                Err(refusal @ JoinRefusal::NoSuchRobot { .. }) => {
                    let reason = format!("no robot {}: {refusal}", req.agent);
                    self.drop_input(DropKind::UnknownAgent, &reason);
                    JoinReply::Refused { reason }
                }
            },
        )
    }

    /// A state query: the last state published.
    async fn on_state_query(&mut self, query: Query) {
        if let Err(e) = query
            .reply(self.out.keys.world_state(), self.out.latest_state.clone())
            .await
        {
            warn!("could not answer a state query: {e}");
        }
    }

    /// A state-ring query: the kept states of ticks `from..to` (`to` absent: up to the
    /// newest), as much as one chunk holds.
    async fn on_state_ring_query(&mut self, query: Query) -> Result<(), WorldError> {
        let tick = |name| {
            query
                .parameters()
                .get(name)
                .and_then(|v| v.parse::<u64>().ok())
        };
        let chunk = self
            .out
            .ring
            .chunk(tick("from").unwrap_or(0), tick("to").unwrap_or(u64::MAX));
        let bytes = codec::encode(&chunk)?;
        if let Err(e) = query.reply(query.key_expr().clone(), bytes).await {
            warn!("could not answer a state-ring query: {e}");
        }
        Ok(())
    }

    /// An event-log query: up to `LOG_CHUNK` events from its `from` seq on.
    async fn on_log_query(&mut self, query: Query) -> Result<(), WorldError> {
        let from = query
            .parameters()
            .get("from")
            .and_then(|v| v.parse::<u64>().ok())
            .unwrap_or(0);
        let chunk = EventLogChunk {
            events: self.out.store.since(from, LOG_CHUNK).to_vec(),
            log_len: self.out.store.len(),
        };
        let bytes = codec::encode(&chunk)?;
        if let Err(e) = query.reply(query.key_expr().clone(), bytes).await {
            warn!("could not answer an event-log query: {e}");
        }
        Ok(())
    }

    /// A fault report from the launcher: logged as an event once, acknowledged with its
    /// seq every time it is sent.
    async fn on_fault(&mut self, query: Query) -> Result<(), WorldError> {
        let report = query
            .payload()
            .map(|p| codec::decode::<FaultReport>(&p.to_bytes()));
        let Some(Ok(r)) = report else {
            self.drop_input(DropKind::Malformed, "undecodable fault report");
            return Ok(());
        };
        let seq = match self.out.store.fault_seq(r.id) {
            // A retry whose first ack was lost: logged already.
            Some(seq) => seq,
            None => {
                let what: String = r.what.chars().take(200).collect();
                let mut agents = r.agents;
                agents.retain(|a| *a < self.world.robot_count());
                let event = self.world.event(EventKind::Fault {
                    id: r.id,
                    what,
                    agents,
                    wall_ms: r.wall_ms,
                });
                let seq = event.seq;
                self.out.commit(&self.world, vec![event]).await?;
                seq
            }
        };
        let bytes = codec::encode(&FaultAck { seq })?;
        if let Err(e) = query.reply(query.key_expr().clone(), bytes).await {
            warn!("could not answer a fault report: {e}");
        }
        Ok(())
    }

    /// Whether the process holding robot `id` has its liveliness token present.
    fn holder_live(&self, id: u32) -> bool {
        self.world
            .holder(id)
            .is_some_and(|instance| self.tokens.get(&id).is_some_and(|t| t.contains(&instance)))
    }

    /// Counts a dropped input in the world, and logs its kind the first time.
    fn drop_input(&mut self, kind: DropKind, detail: &str) {
        self.world.count_drop(kind);
        if self.drops.record(kind) {
            warn!(
                kind = kind.log_name(),
                detail, "dropped input (logged once per kind, counted always)"
            );
        } else {
            debug!(kind = kind.log_name(), detail, "dropped input");
        }
    }

    /// Counts the inputs the inbox shed since the loop last looked, and re-reads the
    /// agents' liveliness when a presence change was among them: a lost death would
    /// otherwise make every later lockstep tick wait out its deadline.
    pub(super) async fn account_lost_inputs(&mut self) -> Result<(), WorldError> {
        let lost = self.rx.lost();
        if lost == self.lost_seen {
            return Ok(());
        }
        let shed = (lost.requests + lost.data)
            .saturating_sub(self.lost_seen.requests + self.lost_seen.data);
        let presence_lost = lost.presence > self.lost_seen.presence;
        self.lost_seen = lost;
        if shed > 0 {
            self.world.count_drops(DropKind::Shed, shed);
            if self.drops.record(DropKind::Shed) {
                warn!(
                    shed,
                    "the world's inbox was full: inputs were shed (logged once, counted always)"
                );
            }
        }
        if presence_lost {
            warn!(
                lost = lost.presence,
                "liveliness changes were lost: re-reading every agent's token"
            );
            self.reread_presence().await?;
        }
        Ok(())
    }
}
