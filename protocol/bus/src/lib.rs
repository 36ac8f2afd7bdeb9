//! The one way a process takes input from Zenoh: every subscriber, liveliness subscriber and
//! queryable of a role feeds its `Inbox`, through a callback that only turns the sample or
//! query into the role's input type and `try_send`s it. A callback runs on Zenoh's threads
//! and must never block; an input that does not fit is dropped and counted, never waited
//! for.
//!
//! The inbox has three lanes, each bounded, read in priority order by `InboxReceiver::recv`:
//! liveliness changes (presence), queries (requests), then subscriptions (data). A flood
//! of data (forged commands, say) fills only its own lane and can never push out a death or
//! a join; a flood of queries cannot push out a death either. What a lane sheds is counted
//! per lane (`Lost`), so that the role can count it and repair it (the world re-reads the
//! liveliness tokens when its presence lane lost anything; clients retry their queries).
//! Latest-value streams (an agent's observations, the launcher's view of the state) use
//! their own channels and do not come through here.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use tokio::sync::mpsc;
use tokio::sync::mpsc::error::TryRecvError;
use zenoh::pubsub::Subscriber;
use zenoh::query::{Query, Queryable};
use zenoh::sample::Sample;
use zenoh::Session;

/// A Zenoh declaration that failed, with what the role was declaring.
#[derive(Debug)]
pub struct DeclareError {
    pub what: &'static str,
    pub source: zenoh::Error,
}

impl std::fmt::Display for DeclareError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "zenoh failed to {}: {}", self.what, self.source)
    }
}

impl std::error::Error for DeclareError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        Some(self.source.as_ref())
    }
}

/// The sending side of a role's input lanes, handed to each declaration.
#[derive(Debug)]
pub struct Inbox<I> {
    presence: Lane<I>,
    requests: Lane<I>,
    data: Lane<I>,
    /// Every lane's losses together.
    total: Arc<AtomicU64>,
}

/// One bounded lane and its count of inputs it had no room for.
#[derive(Debug)]
struct Lane<I> {
    tx: mpsc::Sender<I>,
    lost: Arc<AtomicU64>,
}

impl<I> Clone for Lane<I> {
    fn clone(&self) -> Self {
        Self {
            tx: self.tx.clone(),
            lost: self.lost.clone(),
        }
    }
}

impl<I> Clone for Inbox<I> {
    fn clone(&self) -> Self {
        Self {
            presence: self.presence.clone(),
            requests: self.requests.clone(),
            data: self.data.clone(),
            total: self.total.clone(),
        }
    }
}

/// Inputs each lane dropped so far because it was full.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Lost {
    pub presence: u64,
    pub requests: u64,
    pub data: u64,
}

/// The receiving side: the role's loop reads its inputs here, most urgent lane first.
#[derive(Debug)]
pub struct InboxReceiver<I> {
    presence: mpsc::Receiver<I>,
    requests: mpsc::Receiver<I>,
    data: mpsc::Receiver<I>,
    lost: [Arc<AtomicU64>; 3],
}

impl<I> InboxReceiver<I> {
    /// The next input: a presence change if one waits, else a request, else data. `None`
    /// once every clone of the inbox (and so every declaration) is gone and the lanes are
    /// empty. Cancel-safe, like `mpsc::Receiver::recv`.
    pub async fn recv(&mut self) -> Option<I> {
        tokio::select! {
            biased;
            Some(input) = self.presence.recv() => Some(input),
            Some(input) = self.requests.recv() => Some(input),
            Some(input) = self.data.recv() => Some(input),
            else => None,
        }
    }

    /// The next input if one is waiting, in the same order as `recv`.
    pub fn try_recv(&mut self) -> Result<I, TryRecvError> {
        let mut closed = 0;
        for lane in [&mut self.presence, &mut self.requests, &mut self.data] {
            match lane.try_recv() {
                Ok(input) => return Ok(input),
                Err(TryRecvError::Disconnected) => closed += 1,
                Err(TryRecvError::Empty) => {}
            }
        }
        Err(if closed == 3 {
            TryRecvError::Disconnected
        } else {
            TryRecvError::Empty
        })
    }

    /// What each lane dropped so far.
    pub fn lost(&self) -> Lost {
        let [p, r, d] = &self.lost;
        Lost {
            presence: p.load(Ordering::Relaxed),
            requests: r.load(Ordering::Relaxed),
            data: d.load(Ordering::Relaxed),
        }
    }
}

impl<I: Send + 'static> Inbox<I> {
    /// Three lanes of `capacity` inputs each: the inbox for the declarations, the receiver
    /// for the role's loop.
    pub fn new(capacity: usize) -> (Self, InboxReceiver<I>) {
        let lane = || {
            let (tx, rx) = mpsc::channel(capacity);
            let lost = Arc::new(AtomicU64::new(0));
            (Lane { tx, lost }, rx)
        };
        let (presence, presence_rx) = lane();
        let (requests, requests_rx) = lane();
        let (data, data_rx) = lane();
        let lost = [
            presence.lost.clone(),
            requests.lost.clone(),
            data.lost.clone(),
        ];
        let inbox = Self {
            presence,
            requests,
            data,
            total: Arc::new(AtomicU64::new(0)),
        };
        let rx = InboxReceiver {
            presence: presence_rx,
            requests: requests_rx,
            data: data_rx,
            lost,
        };
        (inbox, rx)
    }

    /// Inputs dropped so far, every lane together.
    pub fn lost(&self) -> u64 {
        self.total.load(Ordering::Relaxed)
    }

    /// A counter of every lane's lost inputs, readable after the inbox is dropped.
    pub fn lost_counter(&self) -> Arc<AtomicU64> {
        self.total.clone()
    }

    fn offer(&self, lane: &Lane<I>, input: I) {
        if lane.tx.try_send(input).is_err() {
            lane.lost.fetch_add(1, Ordering::Relaxed);
            self.total.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// The callback of a subscriber: the sample's input, if any, offered to a lane.
    fn feed(
        &self,
        lane: fn(&Self) -> &Lane<I>,
        to_input: impl Fn(Sample) -> Option<I> + Send + Sync + 'static,
    ) -> impl Fn(Sample) + Send + Sync + 'static {
        let inbox = self.clone();
        move |sample| {
            if let Some(input) = to_input(sample) {
                inbox.offer(lane(&inbox), input);
            }
        }
    }

    /// Subscribes to `key`; each sample becomes `to_input(sample)` (`None`: ignored), on
    /// the data lane.
    pub async fn subscribe(
        &self,
        session: &Session,
        key: String,
        what: &'static str,
        to_input: impl Fn(Sample) -> Option<I> + Send + Sync + 'static,
    ) -> Result<Subscriber<()>, DeclareError> {
        session
            .declare_subscriber(key)
            .callback(self.feed(|i| &i.data, to_input))
            .await
            .map_err(|source| DeclareError { what, source })
    }

    /// Subscribes to the liveliness tokens under `key`, those already present included;
    /// each change becomes `to_input(sample)` (`None`: ignored), on the presence lane.
    pub async fn watch_liveliness(
        &self,
        session: &Session,
        key: String,
        what: &'static str,
        to_input: impl Fn(Sample) -> Option<I> + Send + Sync + 'static,
    ) -> Result<Subscriber<()>, DeclareError> {
        session
            .liveliness()
            .declare_subscriber(key)
            .history(true)
            .callback(self.feed(|i| &i.presence, to_input))
            .await
            .map_err(|source| DeclareError { what, source })
    }

    /// Serves `key`: each query becomes `to_input(query)`, on the requests lane, answered
    /// by the role's loop.
    pub async fn serve(
        &self,
        session: &Session,
        key: String,
        what: &'static str,
        to_input: impl Fn(Query) -> I + Send + Sync + 'static,
    ) -> Result<Queryable<()>, DeclareError> {
        let inbox = self.clone();
        session
            .declare_queryable(key)
            .callback(move |query| inbox.offer(&inbox.requests, to_input(query)))
            .await
            .map_err(|source| DeclareError { what, source })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_lane_drops_and_counts_instead_of_blocking() {
        let (inbox, mut rx) = Inbox::<u32>::new(2);
        for i in 0..5 {
            inbox.offer(&inbox.data, i);
        }
        assert_eq!(inbox.lost(), 3);
        assert_eq!(
            rx.lost(),
            Lost {
                presence: 0,
                requests: 0,
                data: 3
            }
        );
        assert_eq!(rx.try_recv().ok(), Some(0));
        assert_eq!(rx.try_recv().ok(), Some(1));
        assert!(matches!(rx.try_recv(), Err(TryRecvError::Empty)));
    }

    #[tokio::test]
    async fn a_data_flood_never_pushes_out_presence_or_requests_and_they_come_first() {
        let (inbox, mut rx) = Inbox::<&str>::new(4);
        for _ in 0..100 {
            inbox.offer(&inbox.data, "garbage");
        }
        inbox.offer(&inbox.requests, "join");
        inbox.offer(&inbox.presence, "agent 3 gone");
        assert_eq!(rx.lost().data, 96);
        assert_eq!(rx.recv().await, Some("agent 3 gone"));
        assert_eq!(rx.recv().await, Some("join"));
        assert_eq!(rx.recv().await, Some("garbage"));
        drop(inbox);
        for _ in 0..3 {
            assert_eq!(rx.recv().await, Some("garbage"));
        }
        assert_eq!(rx.recv().await, None, "every lane closed and empty");
        assert!(matches!(rx.try_recv(), Err(TryRecvError::Disconnected)));
    }
}
