//! Starting agent processes no faster than the world's router takes them in: at most
//! `--launch-window` processes are started and not yet on the bus at any time. A process
//! is on the bus once the launcher's observer session has seen the liveliness token of
//! every agent it hosts; the next one starts when a place in the window frees.
//!
//! Without it, thousands of processes started at once each open a session, and Zenoh's
//! router spends O(N) on every session it accepts (its session's admin space lists every
//! open transport on each new link): at 5 000 processes the router stalled past the
//! agents' leases, sessions expired and agents rejoined. A window bounds the sessions
//! being accepted at once, whatever N.

use std::collections::{HashSet, VecDeque};
use std::ops::Range;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{anyhow, Context, Result};
use nodswarm_protocol::keys::Keys;
use tokio::sync::watch;
use tokio_util::sync::CancellationToken;
use tracing::warn;
use zenoh::pubsub::Subscriber;
use zenoh::sample::SampleKind;

/// How long the start waits for a new token before it starts the next process anyway:
/// a world that lets no session in (a wrong address, a refused credential) is then
/// reported by its join timeout, not by a launcher stuck at its first window.
const STALL: Duration = Duration::from_secs(20);

/// What a run stopped by SIGINT, SIGTERM or SIGHUP while it starts reports, naming the
/// signal (exit code 128 + its number).
pub(super) fn stopped_by_signal() -> anyhow::Error {
    crate::roles::interrupted("stopped every process")
}

/// The robots whose agent has put its liveliness token on the bus since the start.
#[derive(Clone)]
struct Seen {
    ids: Arc<Mutex<HashSet<u32>>>,
    /// The number of robots in `ids`, to wait on.
    count: watch::Sender<usize>,
}

impl Seen {
    fn new() -> Self {
        Self {
            ids: Arc::new(Mutex::new(HashSet::new())),
            count: watch::Sender::new(0),
        }
    }

    /// Robot `id`'s agent put its token.
    fn note(&self, id: u32) {
        let mut ids = self.ids.lock().expect("arrivals lock");
        if ids.insert(id) {
            self.count.send_replace(ids.len());
        }
    }

    fn all(&self, ids: &Range<u32>) -> bool {
        let seen = self.ids.lock().expect("arrivals lock");
        ids.clone().all(|id| seen.contains(&id))
    }

    /// Subscribes to the agents' tokens on `session` and notes each robot seen.
    async fn watch(&self, session: &zenoh::Session, keys: &Keys) -> Result<Subscriber<()>> {
        let seen = self.clone();
        let keys = keys.clone();
        session
            .liveliness()
            .declare_subscriber(keys.alive_agents_all())
            .callback(move |sample| {
                if sample.kind() != SampleKind::Put {
                    return;
                }
                if let Some((id, _)) = keys.agent_token_of(sample.key_expr().as_str()) {
                    seen.note(id);
                }
            })
            .await
            .map_err(|e| anyhow!("{e}"))
            .context("subscribing to the agents' liveliness tokens")
    }
}

/// Admits agent processes into a window of `window` (0: no window, all at once).
pub(super) struct Pacer {
    window: usize,
    /// How long without a new token before the next process starts anyway (`STALL`).
    stall: Duration,
    seen: Option<Seen>,
    _tokens: Option<Subscriber<()>>,
    /// Processes started whose agents are not all on the bus yet, in start order.
    starting: VecDeque<Range<u32>>,
}

impl Pacer {
    pub async fn new(window: usize, session: &zenoh::Session, keys: &Keys) -> Result<Self> {
        if window == 0 {
            return Ok(Self::with(0, STALL, None, None));
        }
        let seen = Seen::new();
        let tokens = seen.watch(session, keys).await?;
        Ok(Self::with(window, STALL, Some(seen), Some(tokens)))
    }

    fn with(
        window: usize,
        stall: Duration,
        seen: Option<Seen>,
        tokens: Option<Subscriber<()>>,
    ) -> Self {
        Self {
            window,
            stall,
            seen,
            _tokens: tokens,
            starting: VecDeque::new(),
        }
    }

    /// Waits until a process may start; `Err` if the launcher was interrupted meanwhile.
    pub async fn admit(&mut self, interrupted: &CancellationToken) -> Result<()> {
        let Some(seen) = &self.seen else {
            return Ok(());
        };
        let mut count = seen.count.subscribe();
        loop {
            self.starting.retain(|ids| !seen.all(ids));
            if self.starting.len() < self.window {
                return Ok(());
            }
            tokio::select! {
                _ = interrupted.cancelled() => return Err(stopped_by_signal()),
                changed = tokio::time::timeout(self.stall, count.changed()) => match changed {
                    Ok(Ok(())) => {}
                    // No token for a while: start the next one anyway (the world's join
                    // timeout reports agents that never join).
                    Ok(Err(_)) | Err(_) => {
                        warn!(
                            starting = self.starting.len(),
                            "no agent came on the bus for {} s; starting the next anyway",
                            self.stall.as_secs()
                        );
                        self.starting.pop_front();
                    }
                },
            }
        }
    }

    /// Notes that the process hosting `ids` was started.
    pub fn started(&mut self, ids: Range<u32>) {
        if self.seen.is_some() {
            self.starting.push_back(ids);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicBool, Ordering};

    /// Longer than any test waits: no test here reaches it unless it means to.
    const NEVER: Duration = Duration::from_secs(600);

    /// A window of 2 processes of 2 agents each: the third process starts once every agent
    /// of the first is on the bus, not when only one of them is, nor when one of the second.
    #[tokio::test]
    async fn a_process_starts_once_a_place_in_the_window_frees() {
        let seen = Seen::new();
        let mut pacer = Pacer::with(2, NEVER, Some(seen.clone()), None);
        let go = CancellationToken::new();
        for ids in [0..2, 2..4] {
            pacer.admit(&go).await.expect("room in the window");
            pacer.started(ids);
        }
        let last_came = Arc::new(AtomicBool::new(false));
        let arrive = tokio::spawn({
            let (seen, last_came) = (seen.clone(), last_came.clone());
            async move {
                for id in [0, 3] {
                    tokio::time::sleep(Duration::from_millis(20)).await;
                    seen.note(id);
                }
                tokio::time::sleep(Duration::from_millis(20)).await;
                last_came.store(true, Ordering::SeqCst);
                seen.note(1);
            }
        });
        pacer.admit(&go).await.expect("admitted");
        assert!(
            last_came.load(Ordering::SeqCst),
            "admitted before robot 1's token, the last of process 0..2"
        );
        assert_eq!(pacer.starting.iter().collect::<Vec<_>>(), vec![&(2..4)]);
        arrive.await.expect("arrivals");
    }

    /// A world that lets no agent in does not hold the start forever: with no new token
    /// for the stall the next process starts, and the oldest one leaves the window.
    #[tokio::test]
    async fn a_start_with_no_token_goes_on_after_a_stall() {
        let mut pacer = Pacer::with(1, Duration::from_millis(50), Some(Seen::new()), None);
        let go = CancellationToken::new();
        pacer.admit(&go).await.expect("room in the window");
        pacer.started(0..1);
        pacer.admit(&go).await.expect("admitted after a stall");
        assert!(pacer.starting.is_empty());
    }

    #[tokio::test]
    async fn an_interrupted_start_stops_waiting() {
        let mut pacer = Pacer::with(1, NEVER, Some(Seen::new()), None);
        let go = CancellationToken::new();
        pacer.admit(&go).await.expect("room in the window");
        pacer.started(0..1);
        go.cancel();
        let e = pacer.admit(&go).await.expect_err("interrupted");
        assert_eq!(e.to_string(), stopped_by_signal().to_string());
    }

    #[tokio::test]
    async fn no_window_admits_everything_at_once() {
        let mut pacer = Pacer::with(0, NEVER, None, None);
        let go = CancellationToken::new();
        for id in 0..1000 {
            pacer.admit(&go).await.expect("no window");
            pacer.started(id..id + 1);
        }
        assert!(pacer.starting.is_empty());
    }

    /// A token seen twice (an agent whose session reconnected) counts once.
    #[test]
    fn a_robot_seen_again_counts_once() {
        let seen = Seen::new();
        let count = seen.count.subscribe();
        for id in [4, 4, 5, 4] {
            seen.note(id);
        }
        assert_eq!(*count.borrow(), 2);
        assert!(seen.all(&(4..6)));
        assert!(!seen.all(&(4..7)));
    }
}
