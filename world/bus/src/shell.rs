//! The world's Zenoh shell: serves each live agent its observation, collects commands,
//! answers joins, tracks agents' liveliness and publishes state and events. All world
//! state lives in the `World` core; the shell only moves bytes and keeps time, and never
//! edits the core's state except through the core's own methods.
//!
//! - `inputs`: every declaration the world listens on, each feeding one bounded `Inbox`
//!   with an `Input`; callbacks only decode and `try_send`.
//! - `outputs`: the publishers, and the commit-then-publish of every event.
//! - `world_loop`: the loop state and one method per input; start, resume and the end.
//! - `clock`: the lockstep and realtime ticks.

mod clock;
mod inputs;
mod outputs;
mod world_loop;

use std::time::Duration;

use nodswarm_bus::{DeclareError, Inbox};
use nodswarm_protocol::keys::Keys;
use nodswarm_protocol::{codec, WorldState};
use tokio_util::sync::CancellationToken;
use zenoh::Session;

use crate::persist::{PersistError, Store};
use nodswarm_world_core::World;

pub use self::clock::Clock;
use self::outputs::Outputs;
use self::world_loop::WorldLoop;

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

impl From<DeclareError> for WorldError {
    fn from(e: DeclareError) -> Self {
        WorldError::Zenoh {
            what: e.what,
            source: e.source,
        }
    }
}

fn zenoh_err(what: &'static str) -> impl FnOnce(zenoh::Error) -> WorldError {
    move |source| WorldError::Zenoh { what, source }
}

/// Runs the world until its last tick (or `shutdown`), and returns its final state.
/// `store` holds the event log; `resumed` says that `world` and `store` come from a
/// checkpoint, so that the run continues instead of starting.
pub async fn run(
    world: World,
    store: Store,
    resumed: bool,
    session: Session,
    opts: WorldOptions,
    shutdown: CancellationToken,
) -> Result<WorldState, WorldError> {
    let n = world.robot_count();
    let (inbox, rx) = Inbox::new(4 * n as usize + 1024);
    // Kept until the run returns, and dropped after the loop and its publishers.
    let _declared = inputs::declare(&session, &opts.keys, &inbox).await?;
    let lost = inbox.lost_counter();
    drop(inbox);
    let out = Outputs::declare(&session, &opts.keys, n, store).await?;
    WorldLoop::new(world, out, rx, lost, opts, shutdown)
        .run(resumed)
        .await
}
