//! The world's Zenoh shell: serves each live agent its observation, collects commands,
//! answers joins, tracks agents' liveliness and publishes state and events. All world
//! state lives in the `World` core; the shell only moves bytes and keeps time, and never
//! edits the core's state except through the core's own methods.
//!
//! - `inputs`: every declaration the world listens on, each feeding one bounded `Inbox`
//!   with an `Input`; callbacks only decode and `try_send`.
//! - `publish`: the publishers, and the commit-then-publish of every event.
//! - `ring`: the recent states kept for a monitor that missed some.
//! - `world_loop`: the loop state and one method per input; start, resume and the end;
//!   its `clock` part: the lockstep and realtime ticks.
//! - `lateness`: how late the realtime ticks were against their schedule.
//! - `options`: the loop's configuration and its error, imported by the others.

mod inputs;
mod lateness;
mod options;
mod publish;
mod ring;
mod world_loop;

use nodswarm_bus::Inbox;
use nodswarm_protocol::WorldState;
use tokio_util::sync::CancellationToken;
use zenoh::Session;

use nodswarm_world_core::World;
use nodswarm_world_files::Store;

pub use self::lateness::{LatenessBucket, TickLateness, ON_TIME_FRACTION};
pub use self::options::{Clock, WorldError, WorldOptions};
use self::publish::Outputs;
use self::world_loop::WorldLoop;

/// What a world that ran to its end returns.
#[derive(Debug)]
pub struct Ran {
    /// The final state.
    pub state: WorldState,
    /// With the realtime clock: how late its ticks were (since it started or resumed);
    /// `None` in lockstep.
    pub lateness: Option<TickLateness>,
}

/// Runs the world until its last tick (or `shutdown`), and returns its final state and,
/// with the realtime clock, its ticks' lateness. `store` holds the event log; `resumed`
/// says that `world` and `store` come from a checkpoint, so that the run continues
/// instead of starting.
pub async fn run(
    world: World,
    store: Store,
    resumed: bool,
    session: Session,
    opts: WorldOptions,
    shutdown: CancellationToken,
) -> Result<Ran, WorldError> {
    let n = world.robot_count();
    let (inbox, rx) = Inbox::new(opts.inbox.unwrap_or(4 * n as usize + 1024));
    // The outputs first: declaring a key per robot takes seconds at thousands of robots,
    // and the inputs end with the world's token, which tells agents to come.
    let resumed_at = resumed.then(|| world.tick());
    let out = Outputs::declare(&session, &opts.keys, n, store, resumed_at).await?;
    // Kept until the run returns, and dropped after the loop and its publishers.
    let _declared = inputs::declare(&session, &opts.keys, &inbox).await?;
    drop(inbox);
    WorldLoop::new(world, out, rx, session.clone(), opts, shutdown)
        .run(resumed)
        .await
}
