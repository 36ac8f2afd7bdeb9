//! The world's Zenoh shell: serves each live agent its observation, collects commands,
//! answers joins, tracks agents' liveliness and publishes state and events. All world
//! state lives in the `World` core; this file only moves bytes and keeps time.
//!
//! Zenoh callbacks never block: they decode and hand inputs to the main loop over one
//! bounded channel (an input that does not fit is dropped and counted).

use std::collections::BTreeSet;
use std::time::Duration;

use nalgebra::Vector2;
use nodswarm_protocol::keys::Keys;
use nodswarm_protocol::wall::{now_ms, session_token};
use nodswarm_protocol::{
    codec, Command, DropCounter, DropKind, EventKind, EventLogChunk, FaultAck, FaultReport,
    JoinReply, JoinRequest, WorldEvent, WorldState,
};
use tokio::sync::mpsc;
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;
use tracing::{debug, info, warn};
use zenoh::pubsub::Publisher;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::query::Query;
use zenoh::sample::SampleKind;
use zenoh::Session;

use crate::persist::{PersistError, Store};
use nodswarm_world_core::{CommandRejection, World};

/// How the world keeps time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Clock {
    /// Tick k waits until every live agent's command for tick k is in, or `deadline`.
    /// Observations are re-sent every `resend` to agents that have not answered.
    Lockstep {
        deadline: Duration,
        resend: Duration,
    },
    /// Fixed wall-clock ticks of `dt_s`, using each agent's latest command if it is at most
    /// `max_age_ticks` old.
    Realtime { max_age_ticks: u64 },
}

#[derive(Debug, Clone)]
pub struct WorldOptions {
    pub keys: Keys,
    pub clock: Clock,
    /// How long to wait for every robot's agent (and the monitor) before tick 0.
    pub join_timeout: Duration,
    pub wait_for_monitor: bool,
    /// Publish the state every n-th tick (and always the last).
    pub state_every: u32,
    /// After the last tick, re-send the final observation for at most this long, until
    /// every agent has left.
    pub linger: Duration,
    /// A resumed world waits this long for the agents that were live at its checkpoint to
    /// reconnect; those that do not are dead.
    pub resume_grace: Duration,
}

/// How long a finished world waits at most for a late monitor to take the final state.
const MONITOR_LINGER: Duration = Duration::from_secs(30);

/// Events per answer to an event-log query.
const LOG_CHUNK: usize = 4096;

#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    #[error("zenoh failed to {what}: {source}")]
    Zenoh {
        what: &'static str,
        source: zenoh::Error,
    },
    #[error("encoding a {0} failed")]
    Encode(#[from] codec::CodecError),
    #[error("interrupted before the run finished")]
    Interrupted,
    #[error("persisting the world's state failed: {0}")]
    Persist(#[from] PersistError),
}

fn zenoh_err(what: &'static str) -> impl FnOnce(zenoh::Error) -> WorldError {
    move |source| WorldError::Zenoh { what, source }
}

enum Input {
    Command(Command),
    BadCommand(DropKind),
    Join(Query),
    StateQuery(Query),
    LogQuery(Query),
    Fault(Query),
    AgentToken { id: u32, alive: bool },
    MonitorToken { alive: bool },
}

/// Bus handles the main loop writes to, and the store every event goes through first.
struct Outputs {
    keys: Keys,
    state: Publisher<'static>,
    events: Publisher<'static>,
    observations: Vec<Publisher<'static>>,
    latest_state: Vec<u8>,
    store: Store,
}

impl Outputs {
    async fn observe(&self, world: &World, id: u32) -> Result<(), WorldError> {
        if let Some(obs) = world.observation(id) {
            let bytes = codec::encode(&obs)?;
            self.observations[id as usize]
                .put(bytes)
                .await
                .map_err(zenoh_err("publish an observation"))?;
        }
        Ok(())
    }

    /// Commits the world as it is now with `events` (the events emitted since the last
    /// commit), then publishes the events: nothing is published that a resumed world
    /// would not know.
    async fn commit(
        &mut self,
        world: &World,
        mut events: Vec<WorldEvent>,
    ) -> Result<(), WorldError> {
        let wall_ms = now_ms();
        for e in &mut events {
            e.wall_ms = wall_ms;
        }
        self.store.commit(world, &events)?;
        for e in events {
            if !matches!(
                e.kind,
                EventKind::Pickup { .. } | EventKind::TrashPlaced { .. }
            ) {
                info!(seq = e.seq, tick = e.tick, event = ?e.kind, "world event");
            }
            self.events
                .put(codec::encode(&e)?)
                .await
                .map_err(zenoh_err("publish an event"))?;
        }
        Ok(())
    }

    async fn state(&mut self, state: &WorldState) -> Result<(), WorldError> {
        self.latest_state = codec::encode(state)?;
        self.state
            .put(self.latest_state.clone())
            .await
            .map_err(zenoh_err("publish the state"))
    }
}

/// Runs the world until its last tick (or `shutdown`), and returns its final state.
/// `store` holds the event log; `resumed` says that `world` and `store` come from a
/// checkpoint, so that the run continues instead of starting.
pub async fn run(
    mut world: World,
    store: Store,
    resumed: bool,
    session: Session,
    opts: WorldOptions,
    shutdown: CancellationToken,
) -> Result<WorldState, WorldError> {
    let keys = opts.keys.clone();
    let n = world.robot_count();
    let capacity = 4 * n as usize + 1024;
    let (tx, mut rx) = mpsc::channel::<Input>(capacity);

    let _token = session
        .liveliness()
        .declare_token(keys.alive_world())
        .await
        .map_err(zenoh_err("declare the world's liveliness token"))?;

    let cmd_tx = tx.clone();
    let _commands = session
        .declare_subscriber(keys.commands_all())
        .callback(move |sample| {
            let input = match codec::decode::<Command>(&sample.payload().to_bytes()) {
                Ok(cmd) => Input::Command(cmd),
                Err(_) => Input::BadCommand(DropKind::Malformed),
            };
            // A full channel means the loop is far behind; dropping is the bounded choice.
            let _ = cmd_tx.try_send(input);
        })
        .await
        .map_err(zenoh_err("subscribe to commands"))?;

    let tok_tx = tx.clone();
    let tok_keys = keys.clone();
    let _agent_tokens = session
        .liveliness()
        .declare_subscriber(keys.alive_agents_all())
        .history(true)
        .callback(move |sample| {
            if let Some(id) = tok_keys.agent_id_of(sample.key_expr().as_str()) {
                let alive = sample.kind() == SampleKind::Put;
                let _ = tok_tx.try_send(Input::AgentToken { id, alive });
            }
        })
        .await
        .map_err(zenoh_err("subscribe to agents' liveliness"))?;

    let mon_tx = tx.clone();
    let _monitor_token = session
        .liveliness()
        .declare_subscriber(keys.alive_monitor())
        .history(true)
        .callback(move |sample| {
            let alive = sample.kind() == SampleKind::Put;
            let _ = mon_tx.try_send(Input::MonitorToken { alive });
        })
        .await
        .map_err(zenoh_err("subscribe to the monitor's liveliness"))?;

    let routes: [(String, QueryInput, &'static str); 4] = [
        (keys.join_all(), Input::Join, "declare the join queryable"),
        (
            keys.world_state(),
            Input::StateQuery,
            "declare the state queryable",
        ),
        (
            keys.world_event_log(),
            Input::LogQuery,
            "declare the event-log queryable",
        ),
        (
            keys.world_fault(),
            Input::Fault,
            "declare the fault queryable",
        ),
    ];
    // Kept alive until the run returns.
    let mut queryables = Vec::with_capacity(routes.len());
    for (key, wrap, what) in routes {
        queryables.push(queryable(&session, key, &tx, wrap, what).await?);
    }
    drop(tx);

    let mut observations = Vec::with_capacity(n as usize);
    for id in 0..n {
        observations.push(
            session
                .declare_publisher(keys.observation(id))
                .congestion_control(CongestionControl::Block)
                .priority(Priority::InteractiveHigh)
                .express(true)
                .await
                .map_err(zenoh_err("declare an observation publisher"))?,
        );
    }
    let mut out = Outputs {
        state: session
            .declare_publisher(keys.world_state())
            // Block: the monitor's trajectories need every snapshot; a slow monitor slows
            // the world rather than losing rows.
            .congestion_control(CongestionControl::Block)
            .await
            .map_err(zenoh_err("declare the state publisher"))?,
        events: session
            .declare_publisher(keys.world_events())
            .congestion_control(CongestionControl::Block)
            .await
            .map_err(zenoh_err("declare the event publisher"))?,
        keys: keys.clone(),
        observations,
        latest_state: Vec::new(),
        store,
    };
    let mut loop_state = LoopState {
        latest: vec![None; n as usize],
        max_age_ticks: match opts.clock {
            Clock::Lockstep { .. } => 0,
            Clock::Realtime { max_age_ticks } => max_age_ticks,
        },
        ..LoopState::default()
    };

    if resumed {
        resume(
            &mut world,
            &mut out,
            &mut loop_state,
            &mut rx,
            &opts,
            &shutdown,
        )
        .await?;
    } else {
        start(
            &mut world,
            &mut out,
            &mut loop_state,
            &mut rx,
            &opts,
            &shutdown,
        )
        .await?;
    }

    let dt = Duration::from_secs_f64(world.scenario().dt_s);
    let mut next_tick_at = Instant::now();
    while !world.is_finished() {
        if matches!(opts.clock, Clock::Lockstep { .. })
            && opts.wait_for_monitor
            && !loop_state.monitor_alive
        {
            // In lockstep the monitor is a participant: without it the time series would
            // lose rows, so the world waits for it to come back (a restarted monitor).
            warn!(tick = world.tick(), "the monitor is gone: waiting for it");
            let give_up_at = Instant::now() + opts.join_timeout;
            while !loop_state.monitor_alive {
                tokio::select! {
                    _ = shutdown.cancelled() => return Err(WorldError::Interrupted),
                    _ = tokio::time::sleep_until(give_up_at) => {
                        warn!(tick = world.tick(), "no monitor within the join timeout: going on without it");
                        break;
                    }
                    input = rx.recv() => {
                        let Some(input) = input else { break };
                        handle(&mut world, &mut out, &mut loop_state, input, None).await?;
                    }
                }
            }
            if loop_state.monitor_alive {
                info!(tick = world.tick(), "the monitor is back");
            }
        }
        let begin = world.begin_tick();
        if !begin.is_empty() {
            out.commit(&world, begin).await?;
        }
        let mut commands: Vec<Option<Vector2<f64>>> = vec![None; n as usize];
        match opts.clock {
            Clock::Lockstep { deadline, resend } => {
                let mut pending: BTreeSet<u32> = world.live_agents().collect();
                for &id in &pending {
                    out.observe(&world, id).await?;
                }
                let deadline_at = Instant::now() + deadline;
                let mut resend_at = Instant::now() + resend;
                while !pending.is_empty() {
                    tokio::select! {
                        biased;
                        _ = shutdown.cancelled() => return Err(WorldError::Interrupted),
                        input = rx.recv() => {
                            let Some(input) = input else { break };
                            let slot = Slot { commands: &mut commands, pending: &mut pending };
                            handle(&mut world, &mut out, &mut loop_state, input, Some(slot)).await?;
                        }
                        _ = tokio::time::sleep_until(resend_at.min(deadline_at)) => {
                            if Instant::now() >= deadline_at {
                                let missed = pending.len() as u64;
                                world.count_missed_commands(missed);
                                warn!(tick = world.tick(), missed, agents = ?pending, "command deadline passed");
                                break;
                            }
                            for &id in &pending {
                                out.observe(&world, id).await?;
                            }
                            resend_at += resend;
                        }
                    }
                }
            }
            Clock::Realtime { max_age_ticks } => {
                for id in world.live_agents().collect::<Vec<_>>() {
                    out.observe(&world, id).await?;
                }
                next_tick_at += dt;
                let tick_end = next_tick_at;
                loop {
                    tokio::select! {
                        biased;
                        _ = shutdown.cancelled() => return Err(WorldError::Interrupted),
                        _ = tokio::time::sleep_until(tick_end) => break,
                        input = rx.recv() => {
                            let Some(input) = input else { break };
                            handle(&mut world, &mut out, &mut loop_state, input, None).await?;
                        }
                    }
                }
                let k = world.tick();
                for (id, latest) in loop_state.latest.iter().enumerate() {
                    if let Some((tick, v)) = latest {
                        if k.saturating_sub(*tick) <= max_age_ticks && world.is_alive(id as u32) {
                            commands[id] = Some(*v);
                        }
                    }
                }
                let live = world.live_agents().count() as u64;
                let fresh = commands.iter().filter(|c| c.is_some()).count() as u64;
                world.count_missed_commands(live.saturating_sub(fresh));
            }
        }
        let events = world.end_tick(&commands);
        // The checkpoint of the completed tick, with its events.
        out.commit(&world, events).await?;
        if world.tick() % u64::from(opts.state_every) == 0 || world.is_finished() {
            out.state(&world.snapshot()).await?;
        }
    }

    // The end: the final state, a finish event, then the final observation.
    let final_state = world.snapshot();
    out.state(&final_state).await?;
    if !out.store.has_finished() {
        let finished = world.event(EventKind::Finished);
        out.commit(&world, vec![finished]).await?;
    }
    info!(ticks = final_state.tick, "run finished");
    // Tell every agent to stop, again and again until its token is gone (an agent leaves
    // when told) or the linger time is up: one lost or overwritten observation must not
    // leave an agent waiting for a world that has ended.
    // The monitor leaves once it has the final state; one that is late (hung, restarting)
    // may still ask for the state and the event log, so wait for it too, longer.
    let linger_until = Instant::now() + opts.linger;
    let monitor_until = Instant::now() + opts.linger.max(MONITOR_LINGER);
    let mut staying: BTreeSet<u32> = world.live_agents().collect();
    let mut resend = tokio::time::interval(Duration::from_millis(100));
    loop {
        let now = Instant::now();
        let agents_done = staying.is_empty() || now >= linger_until;
        let monitor_done =
            !opts.wait_for_monitor || !loop_state.monitor_alive || now >= monitor_until;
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
            _ = shutdown.cancelled() => break,
            _ = resend.tick() => {
                for &id in &staying {
                    out.observe(&world, id).await?;
                }
            }
            input = rx.recv() => {
                match input {
                    None => break,
                    // Agents leave once told the run is over: not deaths.
                    Some(Input::AgentToken { id, alive: false }) => { staying.remove(&id); }
                    Some(Input::AgentToken { .. }) => {}
                    Some(input) => handle(&mut world, &mut out, &mut loop_state, input, None).await?,
                }
            }
        }
    }
    // A last moment for the final messages to flush before the session closes.
    tokio::time::sleep(Duration::from_millis(100)).await;
    Ok(final_state)
}

/// How a query enters the main loop.
type QueryInput = fn(Query) -> Input;

/// A queryable on `key` whose queries go to the main loop as `wrap(query)`.
async fn queryable(
    session: &Session,
    key: String,
    tx: &mpsc::Sender<Input>,
    wrap: QueryInput,
    what: &'static str,
) -> Result<zenoh::query::Queryable<()>, WorldError> {
    let tx = tx.clone();
    session
        .declare_queryable(key)
        .callback(move |query| {
            let _ = tx.try_send(wrap(query));
        })
        .await
        .map_err(zenoh_err(what))
}

/// Before tick 0: waits for every robot's agent (and the monitor), so that a run does not
/// depend on how fast processes start; then logs the initial trash and the start.
async fn start(
    world: &mut World,
    out: &mut Outputs,
    st: &mut LoopState,
    rx: &mut mpsc::Receiver<Input>,
    opts: &WorldOptions,
    shutdown: &CancellationToken,
) -> Result<(), WorldError> {
    let n = world.robot_count();
    let start_by = Instant::now() + opts.join_timeout;
    info!(robots = n, "waiting for agents to join");
    loop {
        let joined = world.live_agents().count() as u32;
        if joined == n && (st.monitor_alive || !opts.wait_for_monitor) {
            break;
        }
        tokio::select! {
            _ = shutdown.cancelled() => return Err(WorldError::Interrupted),
            _ = tokio::time::sleep_until(start_by) => {
                warn!(joined, robots = n, monitor = st.monitor_alive,
                    "join timeout: starting with the agents present");
                break;
            }
            input = rx.recv() => {
                let Some(input) = input else { break };
                handle(world, out, st, input, None).await?;
            }
        }
    }
    let started = world.live_agents().count() as u32;
    let mut events = world.initial_trash_events();
    events.push(world.event(EventKind::Started { agents: started }));
    out.commit(world, events).await?;
    // The state at t = 0, everyone joined: the first row of every time series.
    out.state(&world.snapshot()).await?;
    info!(
        agents = started,
        ticks = world.snapshot().ticks_total,
        "run started"
    );
    Ok(())
}

/// A restarted world: waits for the agents that were live at the checkpoint to reconnect
/// (their Zenoh clients do so by themselves) and for the monitor, marks the missing ones
/// dead after `resume_grace`, and logs the resume.
async fn resume(
    world: &mut World,
    out: &mut Outputs,
    st: &mut LoopState,
    rx: &mut mpsc::Receiver<Input>,
    opts: &WorldOptions,
    shutdown: &CancellationToken,
) -> Result<(), WorldError> {
    if world.is_finished() {
        // Killed while lingering after the end: nothing to resume, only the final state
        // to serve again (the agents have left).
        out.state(&world.snapshot()).await?;
        info!(tick = world.tick(), "restarted after the end");
        return Ok(());
    }
    let expected: BTreeSet<u32> = world.live_agents().collect();
    info!(
        tick = world.tick(),
        agents = expected.len(),
        "resuming: waiting for the live agents to reconnect"
    );
    let give_up_at = Instant::now() + opts.resume_grace;
    loop {
        let back = expected
            .iter()
            .all(|id| st.tokens.get(id).copied().unwrap_or(0) > 0);
        if back && (st.monitor_alive || !opts.wait_for_monitor) {
            break;
        }
        tokio::select! {
            _ = shutdown.cancelled() => return Err(WorldError::Interrupted),
            _ = tokio::time::sleep_until(give_up_at) => break,
            input = rx.recv() => {
                let Some(input) = input else { break };
                handle(world, out, st, input, None).await?;
            }
        }
    }
    let mut events = Vec::new();
    for id in expected {
        if st.tokens.get(&id).copied().unwrap_or(0) == 0 {
            warn!(agent = id, "did not reconnect after the restart: dead");
            events.extend(world.mark_dead(id));
        }
    }
    events.push(world.event(EventKind::Resumed {
        ticks: world.tick(),
    }));
    out.commit(world, events).await?;
    out.state(&world.snapshot()).await?;
    info!(tick = world.tick(), "resumed");
    Ok(())
}

/// Where an accepted command goes during a lockstep tick.
struct Slot<'a> {
    commands: &'a mut Vec<Option<Vector2<f64>>>,
    pending: &'a mut BTreeSet<u32>,
}

#[derive(Default)]
struct LoopState {
    monitor_alive: bool,
    monitor_tokens: u32,
    /// Live liveliness tokens per agent id.
    tokens: std::collections::HashMap<u32, u32>,
    drops: DropCounter,
    /// Each robot's latest accepted command and its tick (the realtime clock uses them).
    latest: Vec<Option<(u64, Vector2<f64>)>>,
    /// How many ticks old a command may be and still be accepted (0 in lockstep).
    max_age_ticks: u64,
}

impl LoopState {
    fn drop_input(&mut self, world: &mut World, kind: DropKind, detail: &str) {
        world.count_drop(kind);
        if self.drops.record(kind) {
            warn!(
                %kind,
                detail, "dropped input (logged once per kind, counted always)"
            );
        } else {
            debug!(%kind, detail, "dropped input");
        }
    }
}

async fn handle(
    world: &mut World,
    out: &mut Outputs,
    st: &mut LoopState,
    input: Input,
    slot: Option<Slot<'_>>,
) -> Result<(), WorldError> {
    match input {
        Input::Command(cmd) => {
            let check = match world.check_command(&cmd) {
                Err(CommandRejection::StaleTick) if world.tick() - cmd.tick <= st.max_age_ticks => {
                    Ok(())
                }
                other => other,
            };
            match check {
                Ok(()) => {
                    st.latest[cmd.agent as usize] = Some((cmd.tick, cmd.velocity));
                    if let Some(slot) = slot {
                        if cmd.tick == world.tick() {
                            slot.commands[cmd.agent as usize] = Some(cmd.velocity);
                            slot.pending.remove(&cmd.agent);
                        }
                    }
                }
                // Future ticks cannot come from an honest agent; duplicates of the current
                // tick after a resend are harmless and accepted above.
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
                    st.drop_input(world, kind, &detail);
                }
            }
        }
        Input::BadCommand(kind) => st.drop_input(world, kind, "undecodable command"),
        Input::AgentToken { id, alive } => {
            // Tokens are counted per id: a restarted agent's new token may be seen before
            // the old process's token is gone, and only the last one leaving is a death.
            let count = st.tokens.entry(id).or_insert(0);
            if alive {
                *count += 1;
            } else {
                *count = count.saturating_sub(1);
                if *count == 0 {
                    if let Some(event) = world.mark_dead(id) {
                        if let Some(slot) = slot {
                            slot.pending.remove(&id);
                        }
                        out.commit(world, vec![event]).await?;
                    }
                }
            }
        }
        Input::MonitorToken { alive } => {
            // Counted, like agents' tokens: a restarted monitor may be seen before the old
            // one is gone.
            if alive {
                st.monitor_tokens += 1;
            } else {
                st.monitor_tokens = st.monitor_tokens.saturating_sub(1);
            }
            st.monitor_alive = st.monitor_tokens > 0;
        }
        Input::Join(query) => {
            let reply = match query.payload().map(|p| p.to_bytes()) {
                None => JoinReply::Refused {
                    reason: "join query without a JoinRequest payload".into(),
                },
                Some(bytes) => match codec::decode::<JoinRequest>(&bytes) {
                    Err(e) => {
                        st.drop_input(world, DropKind::Malformed, "undecodable join request");
                        JoinReply::Refused {
                            reason: format!("bad join request: {e}"),
                        }
                    }
                    Ok(req) => {
                        let key_id = out.keys.agent_id_of(query.key_expr().as_str());
                        if key_id != Some(req.agent) {
                            JoinReply::Refused {
                                reason: format!(
                                    "join request for agent {} on key {}",
                                    req.agent,
                                    query.key_expr()
                                ),
                            }
                        } else {
                            match world.join(req.agent, req.pid, session_token()) {
                                Ok((grant, event)) => {
                                    if let Some(event) = event {
                                        out.commit(world, vec![event]).await?;
                                    }
                                    JoinReply::Accepted(grant)
                                }
                                Err(reason) => JoinReply::Refused { reason },
                            }
                        }
                    }
                },
            };
            let bytes = codec::encode(&reply)?;
            if let Err(e) = query.reply(query.key_expr().clone(), bytes).await {
                warn!("could not answer a join query: {e}");
            }
        }
        Input::LogQuery(query) => {
            let from = query
                .parameters()
                .get("from")
                .and_then(|v| v.parse::<u64>().ok())
                .unwrap_or(0);
            let chunk = EventLogChunk {
                events: out.store.since(from, LOG_CHUNK).to_vec(),
                log_len: out.store.len(),
            };
            let bytes = codec::encode(&chunk)?;
            if let Err(e) = query.reply(query.key_expr().clone(), bytes).await {
                warn!("could not answer an event-log query: {e}");
            }
        }
        Input::Fault(query) => {
            let report = query
                .payload()
                .map(|p| codec::decode::<FaultReport>(&p.to_bytes()));
            match report {
                Some(Ok(r)) if out.store.fault_seq(r.id).is_some() => {
                    // A retry whose first ack was lost: logged already.
                    let seq = out.store.fault_seq(r.id).unwrap_or_default();
                    let bytes = codec::encode(&FaultAck { seq })?;
                    if let Err(e) = query.reply(query.key_expr().clone(), bytes).await {
                        warn!("could not answer a fault report: {e}");
                    }
                }
                Some(Ok(r)) => {
                    let what: String = r.what.chars().take(200).collect();
                    let mut agents = r.agents;
                    agents.retain(|a| *a < world.robot_count());
                    let event = world.event(EventKind::Fault {
                        id: r.id,
                        what,
                        agents,
                        wall_ms: r.wall_ms,
                    });
                    let seq = event.seq;
                    out.commit(world, vec![event]).await?;
                    let bytes = codec::encode(&FaultAck { seq })?;
                    if let Err(e) = query.reply(query.key_expr().clone(), bytes).await {
                        warn!("could not answer a fault report: {e}");
                    }
                }
                _ => st.drop_input(world, DropKind::Malformed, "undecodable fault report"),
            }
        }
        Input::StateQuery(query) => {
            if let Err(e) = query
                .reply(out.keys.world_state(), out.latest_state.clone())
                .await
            {
                warn!("could not answer a state query: {e}");
            }
        }
    }
    Ok(())
}
