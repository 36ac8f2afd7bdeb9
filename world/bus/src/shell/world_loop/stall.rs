//! The world's own stalls, measured by its clock (a part of `WorldLoop`, split from its
//! file). A world that stood still (SIGSTOP, a starved machine) for longer than an agent's
//! lease finds, as it wakes, that its router expired the agent's link: the router's lease
//! check runs before it has read the keep-alives the agent sent meanwhile, so the agent's
//! token goes although the agent was alive all along, and its client reconnects and
//! declares the token again at once. An agent must not be declared dead for the world's
//! own silence: a token that goes while the world is stalled, or within `STALL_BLAME`
//! after, makes the agent a suspect, not dead; it is dead only if its token is not back
//! `STALL_GRACE` later (an agent that really died during the stall never comes back).
//! Nothing here touches the world's state except through the loop's methods.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use tokio::time::Instant;
use tracing::{info, warn};

use super::WorldLoop;
use crate::shell::options::WorldError;

/// How often the watch looks at the clock.
const BEAT: Duration = Duration::from_millis(50);

/// A gap between two beats longer than this is a stall of the world's own. Shorter
/// pauses are a loaded machine's ordinary delays, and expire no lease of 250 ms or more.
const STALL_MIN: Duration = Duration::from_millis(250);

/// How long after a stall a lost token is taken for the stall's doing: the router expires
/// the links as it wakes, at once. Under the 3 s after a world fault within which the
/// chaos checker does not time a death (`deploy/src/chaos/invariants/deaths.rs`).
const STALL_BLAME: Duration = Duration::from_secs(2);

/// How long a suspect's token has to come back: an agent's client reconnects within a
/// second of its link's loss (`connect/retry`); 5 s leaves room for a loaded machine.
pub(super) const STALL_GRACE: Duration = Duration::from_secs(5);

/// The beats, in milliseconds since `origin`, shared with the task that makes them.
struct Beats {
    origin: Instant,
    last_beat_ms: AtomicU64,
    /// When the last stall ended (the first beat after it), or `u64::MAX` if none did.
    stall_end_ms: AtomicU64,
}

impl Beats {
    fn ms(&self, at: Instant) -> u64 {
        u64::try_from(at.saturating_duration_since(self.origin).as_millis()).unwrap_or(u64::MAX)
    }
}

/// A task that notes the time every `BEAT`: a gap between two notes is a stall.
pub(super) struct StallWatch {
    beats: Arc<Beats>,
    task: tokio::task::JoinHandle<()>,
}

impl StallWatch {
    pub(super) fn start() -> Self {
        let beats = Arc::new(Beats {
            origin: Instant::now(),
            last_beat_ms: AtomicU64::new(0),
            stall_end_ms: AtomicU64::new(u64::MAX),
        });
        let b = beats.clone();
        let task = tokio::spawn(async move {
            let mut every = tokio::time::interval(BEAT);
            every.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            loop {
                every.tick().await;
                let now = b.ms(Instant::now());
                let last = b.last_beat_ms.swap(now, Ordering::Relaxed);
                let gap = now.saturating_sub(last);
                if gap > STALL_MIN.as_millis() as u64 {
                    b.stall_end_ms.store(now, Ordering::Relaxed);
                    warn!(stalled_ms = gap, "the world stood still");
                }
            }
        });
        Self { beats, task }
    }

    /// Whether the world is stalled now (the watch has not beaten since longer than a
    /// stall: the world just woke), or a stall ended less than `STALL_BLAME` ago.
    pub(super) fn recent(&self, now: Instant) -> bool {
        let now = self.beats.ms(now);
        let last = self.beats.last_beat_ms.load(Ordering::Relaxed);
        let end = self.beats.stall_end_ms.load(Ordering::Relaxed);
        now.saturating_sub(last) > STALL_MIN.as_millis() as u64
            || (end != u64::MAX && now.saturating_sub(end) < STALL_BLAME.as_millis() as u64)
    }
}

impl Drop for StallWatch {
    fn drop(&mut self) {
        self.task.abort();
    }
}

impl WorldLoop {
    /// Robot `id`'s holder's token is gone: the agent is dead, unless the world itself
    /// stalled just before, when it gets `STALL_GRACE` to come back.
    pub(super) async fn on_holder_gone(&mut self, id: u32) -> Result<(), WorldError> {
        let now = Instant::now();
        if self.suspects.contains_key(&id) || !self.world.is_alive(id) {
            return Ok(());
        }
        if self.stalls.recent(now) {
            info!(
                agent = id,
                grace_s = STALL_GRACE.as_secs_f64(),
                "its token went just after the world's own stall: waiting for it to come back"
            );
            self.suspects.insert(id, now + STALL_GRACE);
            return Ok(());
        }
        self.on_agent_gone(id).await
    }

    /// Robot `id`'s holder's token is back: a suspect is cleared.
    pub(super) fn on_holder_back(&mut self, id: u32) {
        if self.suspects.remove(&id).is_some() {
            info!(
                agent = id,
                "its token is back after the world's stall: alive"
            );
        }
    }

    /// The suspects whose grace has passed without their token coming back are dead.
    pub(super) async fn judge_suspects(&mut self) -> Result<(), WorldError> {
        if self.suspects.is_empty() {
            return Ok(());
        }
        let now = Instant::now();
        let due: Vec<u32> = self
            .suspects
            .iter()
            .filter(|(_, until)| **until <= now)
            .map(|(id, _)| *id)
            .collect();
        for id in due {
            self.suspects.remove(&id);
            if self.world.is_alive(id) && !self.holder_live(id) {
                warn!(
                    agent = id,
                    "its token did not come back after the world's stall: dead"
                );
                self.on_agent_gone(id).await?;
            }
        }
        Ok(())
    }

    /// When the earliest suspect's grace ends, if there is one.
    pub(super) fn next_judgement(&self) -> Option<Instant> {
        self.suspects.values().min().copied()
    }
}
