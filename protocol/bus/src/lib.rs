//! The one way a process takes input from Zenoh: every subscriber, liveliness subscriber and
//! queryable of a role feeds the same bounded channel (`Inbox`), through a callback that
//! only turns the sample or query into the role's input type and `try_send`s it. A callback
//! runs on Zenoh's threads and must never block; an input that does not fit is dropped and
//! counted (`Inbox::lost`), never waited for. Latest-value streams (an agent's
//! observations, the launcher's view of the state) use ring channels instead and do not
//! come through here.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use tokio::sync::mpsc;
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

/// The sending side of a role's input channel, handed to each declaration.
#[derive(Debug)]
pub struct Inbox<I> {
    tx: mpsc::Sender<I>,
    lost: Arc<AtomicU64>,
}

impl<I> Clone for Inbox<I> {
    fn clone(&self) -> Self {
        Self {
            tx: self.tx.clone(),
            lost: self.lost.clone(),
        }
    }
}

impl<I: Send + 'static> Inbox<I> {
    /// A channel of `capacity` inputs: the inbox for the declarations, the receiver for
    /// the role's loop. The receiver ends when every clone of the inbox (and so every
    /// declaration holding one) is gone.
    pub fn new(capacity: usize) -> (Self, mpsc::Receiver<I>) {
        let (tx, rx) = mpsc::channel(capacity);
        let lost = Arc::new(AtomicU64::new(0));
        (Self { tx, lost }, rx)
    }

    /// Inputs dropped so far because the channel was full.
    pub fn lost(&self) -> u64 {
        self.lost.load(Ordering::Relaxed)
    }

    /// A counter of the inputs lost, readable after the inbox is dropped.
    pub fn lost_counter(&self) -> Arc<AtomicU64> {
        self.lost.clone()
    }

    fn offer(&self, input: I) {
        if self.tx.try_send(input).is_err() {
            self.lost.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// The callback of a subscriber: the sample's input, if any, offered to the channel.
    fn feed(
        &self,
        to_input: impl Fn(Sample) -> Option<I> + Send + Sync + 'static,
    ) -> impl Fn(Sample) + Send + Sync + 'static {
        let inbox = self.clone();
        move |sample| {
            if let Some(input) = to_input(sample) {
                inbox.offer(input);
            }
        }
    }

    /// Subscribes to `key`; each sample becomes `to_input(sample)` (`None`: ignored).
    pub async fn subscribe(
        &self,
        session: &Session,
        key: String,
        what: &'static str,
        to_input: impl Fn(Sample) -> Option<I> + Send + Sync + 'static,
    ) -> Result<Subscriber<()>, DeclareError> {
        session
            .declare_subscriber(key)
            .callback(self.feed(to_input))
            .await
            .map_err(|source| DeclareError { what, source })
    }

    /// Subscribes to the liveliness tokens under `key`, those already present included;
    /// each change becomes `to_input(sample)` (`None`: ignored).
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
            .callback(self.feed(to_input))
            .await
            .map_err(|source| DeclareError { what, source })
    }

    /// Serves `key`: each query becomes `to_input(query)`, answered by the role's loop.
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
            .callback(move |query| inbox.offer(to_input(query)))
            .await
            .map_err(|source| DeclareError { what, source })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_inbox_drops_and_counts_instead_of_blocking() {
        let (inbox, mut rx) = Inbox::<u32>::new(2);
        for i in 0..5 {
            inbox.offer(i);
        }
        assert_eq!(inbox.lost(), 3);
        assert_eq!(rx.try_recv().ok(), Some(0));
        assert_eq!(rx.try_recv().ok(), Some(1));
        assert!(rx.try_recv().is_err());
    }
}
