//! What the world writes: observations, the state and the events, and the store every
//! event goes through first. An event is committed (event log, then checkpoint) before it
//! is published, so nothing is published that a resumed world would not know. Nothing here
//! changes the world.
//!
//! Joins are committed in bursts: a join's event waits in `deferred` and its answer in
//! `answers` until the next commit (the loop flushes once the inputs already waiting are
//! handled), so a launch storm of N joins writes a few checkpoints, not N, and no agent
//! holds a grant the log does not back.

use nodswarm_protocol::keys::Keys;
use nodswarm_protocol::wall::now_ms;
use nodswarm_protocol::{codec, EventKind, WorldEvent, WorldState};
use nodswarm_world_core::World;
use tracing::{info, warn};
use zenoh::key_expr::KeyExpr;
use zenoh::pubsub::Publisher;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::query::Query;
use zenoh::Session;

use super::options::{zenoh_err, WorldError};
use super::ring::StateRing;
use nodswarm_world_files::Store;

/// Bus handles the world's loop writes to, and the store every event goes through first.
pub(super) struct Outputs {
    pub(super) keys: Keys,
    state: Publisher<'static>,
    events: Publisher<'static>,
    session: Session,
    /// Each robot's observation key, declared once (the wire carries a number, not the
    /// string). Not a publisher each: a publisher announces an interest in matching
    /// subscribers, and the router checks every subscriber declared later against every
    /// such interest, which made a world of 10 000 robots take minutes to declare and a
    /// launch storm's every join cost the router O(N).
    observations: Vec<KeyExpr<'static>>,
    /// Each robot's command and telemetry keys, declared here only to be routed fast
    /// (never put on): see `declare`.
    _routed: Vec<KeyExpr<'static>>,
    /// Events emitted but not committed yet (joins), committed before any later one.
    deferred: Vec<WorldEvent>,
    /// Join queries and their encoded answers, sent after the next commit.
    answers: Vec<(Query, Vec<u8>)>,
    /// The last state published, the answer to a state query.
    pub(super) latest_state: Vec<u8>,
    /// The recent states, for a monitor that missed some (`Keys::world_state_ring`).
    pub(super) ring: StateRing,
    pub(super) store: Store,
}

impl Outputs {
    /// Declares each robot's observation key, then the state and event publishers.
    pub(super) async fn declare(
        session: &Session,
        keys: &Keys,
        robots: u32,
        store: Store,
        resumed_at: Option<u64>,
    ) -> Result<Self, WorldError> {
        let ring = match store.dir() {
            Some(dir) => {
                StateRing::open(dir, resumed_at, store.is_durable()).map_err(|source| {
                    WorldError::Ring {
                        path: dir.to_owned(),
                        source,
                    }
                })?
            }
            None => StateRing::in_memory(),
        };
        let mut observations = Vec::with_capacity(robots as usize);
        for id in 0..robots {
            observations.push(
                session
                    .declare_keyexpr(keys.observation(id))
                    .await
                    .map_err(zenoh_err("declare an observation key"))?,
            );
        }
        // The agents' command and telemetry keys, declared on the router's own session so
        // that the router holds a resource for each. An agent is a client, and a key a
        // client declares (`declare_keyexpr`) gives the router none: Zenoh 1.10 then routes
        // every put on it afresh, walking the key tree, with no cached route. At 10 000
        // agents that walk took half the world's CPU, and the world ran 1.3 ticks/s.
        let mut routed = Vec::with_capacity(2 * robots as usize);
        for id in 0..robots {
            for key in [keys.command(id), keys.telemetry(id)] {
                routed.push(
                    session
                        .declare_keyexpr(key)
                        .await
                        .map_err(zenoh_err("declare an agent's key"))?,
                );
            }
        }
        Ok(Self {
            state: session
                .declare_publisher(keys.world_state())
                // Block: the monitor's trajectories need every snapshot; a slow monitor
                // slows the world rather than losing rows.
                .congestion_control(CongestionControl::Block)
                .await
                .map_err(zenoh_err("declare the state publisher"))?,
            events: session
                .declare_publisher(keys.world_events())
                .congestion_control(CongestionControl::Block)
                .await
                .map_err(zenoh_err("declare the event publisher"))?,
            keys: keys.clone(),
            session: session.clone(),
            observations,
            _routed: routed,
            deferred: Vec::new(),
            answers: Vec::new(),
            latest_state: Vec::new(),
            ring,
            store,
        })
    }

    /// Sends each robot of `ids` (in id order) what it senses now, if its agent is live.
    ///
    /// An agent process may host many robots (consecutive ids), all reached through one
    /// Zenoh session: their observations are batched, and only the last one for each
    /// process is `express`, which sends the batch at once. Express on every one (one TCP
    /// write and one wake-up of the sending thread each) made the world's thread wait for
    /// room in the sending queue for most of a tick at 10 000 robots in ten processes. A
    /// process is told apart by the pid its agents joined with; pids that collide across
    /// hosts only cost the batching delay (about a millisecond), never a message.
    pub(super) async fn observe_all(
        &self,
        world: &World,
        ids: impl IntoIterator<Item = u32>,
    ) -> Result<(), WorldError> {
        let mut ids = ids.into_iter().peekable();
        while let Some(id) = ids.next() {
            let last_of_process = ids
                .peek()
                .is_none_or(|&next| world.pid_of(next) != world.pid_of(id));
            self.observe(world, id, last_of_process).await?;
        }
        Ok(())
    }

    /// Tells the agents of `ids` that the run is over (`World::over_observation`): a world
    /// stopped by a signal before its end.
    pub(super) async fn tell_over(
        &self,
        world: &World,
        ids: impl IntoIterator<Item = u32>,
    ) -> Result<(), WorldError> {
        for id in ids {
            self.put_observation(id, world.over_observation(id), true)
                .await?;
        }
        Ok(())
    }

    async fn observe(&self, world: &World, id: u32, express: bool) -> Result<(), WorldError> {
        self.put_observation(id, world.observation(id), express)
            .await
    }

    async fn put_observation(
        &self,
        id: u32,
        obs: Option<nodswarm_protocol::Observation>,
        express: bool,
    ) -> Result<(), WorldError> {
        if let Some(obs) = obs {
            let bytes = codec::encode(&obs)?;
            self.session
                .put(&self.observations[id as usize], bytes)
                .congestion_control(CongestionControl::Block)
                .priority(Priority::InteractiveHigh)
                .express(express)
                .await
                .map_err(zenoh_err("publish an observation"))?;
        }
        Ok(())
    }

    /// Commits the world as it is now with the deferred events and then `events` (the
    /// events emitted since the last commit), then publishes the events and sends the
    /// answers waiting for a commit: nothing is published that a resumed world would not
    /// know.
    pub(super) async fn commit(
        &mut self,
        world: &World,
        events: Vec<WorldEvent>,
    ) -> Result<(), WorldError> {
        let mut all = std::mem::take(&mut self.deferred);
        all.extend(events);
        let wall_ms = now_ms();
        for e in &mut all {
            e.wall_ms = wall_ms;
        }
        // The states published so far reach the disk before the checkpoint that follows
        // them (with `durable`; `ring`).
        self.ring.sync();
        self.store.commit(world, &all)?;
        for e in all {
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
        self.send_answers().await;
        Ok(())
    }

    /// Keeps `event` for the next commit.
    pub(super) fn defer(&mut self, event: WorldEvent) {
        self.deferred.push(event);
    }

    /// Keeps the answer to a join query until the next commit.
    pub(super) fn answer_after_commit(&mut self, query: Query, answer: Vec<u8>) {
        self.answers.push((query, answer));
    }

    /// Whether events or answers wait for a commit.
    pub(super) fn has_deferred(&self) -> bool {
        !self.deferred.is_empty() || !self.answers.is_empty()
    }

    /// Commits the deferred events, if any, and sends the answers waiting for them.
    pub(super) async fn flush(&mut self, world: &World) -> Result<(), WorldError> {
        if self.deferred.is_empty() {
            self.send_answers().await;
            Ok(())
        } else {
            self.commit(world, Vec::new()).await
        }
    }

    async fn send_answers(&mut self) {
        for (query, answer) in self.answers.drain(..) {
            if let Err(e) = query.reply(query.key_expr().clone(), answer).await {
                warn!("could not answer a join query: {e}");
            }
        }
    }

    /// Publishes `state` and keeps it for state queries and in the ring.
    pub(super) async fn state(&mut self, state: &WorldState) -> Result<(), WorldError> {
        self.latest_state = codec::encode(state)?;
        self.ring.push(state, &self.latest_state);
        self.state
            .put(self.latest_state.clone())
            .await
            .map_err(zenoh_err("publish the state"))
    }
}
