//! What the world's loop is configured with (`WorldOptions`, `Clock`) and how it fails
//! (`WorldError`): plain data, imported by every other part of the shell and importing
//! none of them.

use std::time::Duration;

use nodswarm_bus::DeclareError;
use nodswarm_protocol::codec;
use nodswarm_protocol::keys::Keys;

use nodswarm_world_files::PersistError;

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
    /// A resumed world logs `resumed` only once the fault report with this id is logged
    /// (or after `resume_grace`): the launcher's report of the restart, sent after that of
    /// the kill, so that the cause comes before the consequence in the log.
    pub await_fault_report: Option<u64>,
    /// Inputs each lane of the inbox holds (default: 4 per robot + 1024).
    pub inbox: Option<usize>,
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
    #[error("cannot open the ring of recent states in {path}: {source}")]
    Ring {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
}

impl From<DeclareError> for WorldError {
    fn from(e: DeclareError) -> Self {
        WorldError::Zenoh {
            what: e.what,
            source: e.source,
        }
    }
}

pub(super) fn zenoh_err(what: &'static str) -> impl FnOnce(zenoh::Error) -> WorldError {
    move |source| WorldError::Zenoh { what, source }
}
