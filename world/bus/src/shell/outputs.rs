//! What the world writes: observations, the state and the events, and the store every
//! event goes through first. An event is committed (event log, then checkpoint) before it
//! is published, so nothing is published that a resumed world would not know. Nothing here
//! changes the world.

use nodswarm_protocol::keys::Keys;
use nodswarm_protocol::wall::now_ms;
use nodswarm_protocol::{codec, EventKind, WorldEvent, WorldState};
use nodswarm_world_core::World;
use tracing::info;
use zenoh::pubsub::Publisher;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::Session;

use super::options::{zenoh_err, WorldError};
use crate::persist::Store;

/// Bus handles the world's loop writes to, and the store every event goes through first.
pub(super) struct Outputs {
    pub(super) keys: Keys,
    state: Publisher<'static>,
    events: Publisher<'static>,
    observations: Vec<Publisher<'static>>,
    /// The last state published, the answer to a state query.
    pub(super) latest_state: Vec<u8>,
    pub(super) store: Store,
}

impl Outputs {
    /// Declares one observation publisher per robot, then the state and event publishers.
    pub(super) async fn declare(
        session: &Session,
        keys: &Keys,
        robots: u32,
        store: Store,
    ) -> Result<Self, WorldError> {
        let mut observations = Vec::with_capacity(robots as usize);
        for id in 0..robots {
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
            observations,
            latest_state: Vec::new(),
            store,
        })
    }

    /// Sends robot `id` what it senses now, if its agent is live.
    pub(super) async fn observe(&self, world: &World, id: u32) -> Result<(), WorldError> {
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
    pub(super) async fn commit(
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

    /// Publishes `state` and keeps it for state queries.
    pub(super) async fn state(&mut self, state: &WorldState) -> Result<(), WorldError> {
        self.latest_state = codec::encode(state)?;
        self.state
            .put(self.latest_state.clone())
            .await
            .map_err(zenoh_err("publish the state"))
    }
}
