//! The launcher's own client session on the run's bus (the operator's, with `--secure`):
//! subscribed to the world's state before any agent starts, it waits for the world's
//! liveliness token, carries the start window's subscription to the agents' tokens
//! (`pacing`), hands the watch loop the latest world state and the fault reports' queries.
//! It starts and stops no process (`swarm` does).

use anyhow::{anyhow, Context, Result};
use nodswarm_protocol::codec;
use nodswarm_protocol::keys::Keys;
use tokio::sync::watch;
use tokio::time::Instant;
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;

use super::pacing::Pacer;
use super::resources::TickClock;
use crate::config::RunConfig;
use crate::zenoh_cfg;

/// The launcher's session, subscribed to the world's state before any agent starts, so
/// that it sees the world's first state: every state's arrival is timed in Zenoh's
/// callback (`TickClock`), and the latest waits in `latest` for the watch loop, which
/// skips those it has no use for.
pub(super) struct Observer {
    pub session: zenoh::Session,
    pub keys: Keys,
    pub latest: watch::Receiver<Option<Sample>>,
    pub states: Subscriber<()>,
}

impl Observer {
    /// Opens the session on the world's `endpoint`.
    pub async fn open(cfg: &RunConfig, endpoint: &str, clock: TickClock) -> Result<Self> {
        let (keys, config) = zenoh_cfg::observer(
            endpoint,
            &cfg.run_name,
            cfg.secure
                .as_deref()
                .map(crate::secure::layout::operator_config),
        )?;
        let session = zenoh::open(config)
            .await
            .map_err(|e| anyhow!("{}", crate::zenoh_cfg::zenoh_message(&e)))
            .context("opening the launcher's Zenoh session")?;
        let (tx, latest) = watch::channel(None);
        let states = session
            .declare_subscriber(keys.world_state())
            .callback(move |sample| {
                if let Ok(tick) = codec::state_tick(&sample.payload().to_bytes()) {
                    clock.arrived(Instant::now(), tick);
                }
                tx.send_replace(Some(sample));
            })
            .await
            .map_err(|e| anyhow!("{e}"))
            .context("subscribing to the world state")?;
        Ok(Self {
            session,
            keys,
            latest,
            states,
        })
    }

    /// Waits until the world's liveliness token is on the bus, however long that takes
    /// (the caller bounds it): the world declares it once it takes joins, after a key per
    /// robot (seconds at thousands of robots). Agents started before would open their
    /// sessions while the router is busy with those declarations.
    pub async fn world_token(&self) -> Result<()> {
        let (tx, mut up) = watch::channel(false);
        let _token = self
            .session
            .liveliness()
            .declare_subscriber(self.keys.alive_world())
            .history(true)
            .callback(move |sample| {
                if sample.kind() == zenoh::sample::SampleKind::Put {
                    tx.send_replace(true);
                }
            })
            .await
            .map_err(|e| anyhow!("{e}"))
            .context("subscribing to the world's liveliness token")?;
        up.wait_for(|up| *up)
            .await
            .map_err(|_| anyhow!("the world's token subscriber closed"))?;
        Ok(())
    }

    /// The pacer of the agents' start, on this session (`--launch-window`).
    pub async fn pacer(&self, window: usize) -> Result<Pacer> {
        Pacer::new(window, &self.session, &self.keys).await
    }
}
