//! The event feed (`events.csv`): the world's events in seq order, each once. An event
//! later than the next expected waits until the hole before it is filled; fetching the
//! missing events from the world's log is the shell's job, this only says that one is
//! missing.

use std::collections::BTreeMap;

use nodswarm_protocol::WorldEvent;
use serde::{Deserialize, Serialize};

#[derive(Debug, Default, Clone, Serialize, Deserialize)]
pub struct EventFeed {
    events: Vec<WorldEvent>,
    /// The seq of the next event expected.
    next_seq: u64,
    /// Events past a hole. Not saved: a restarted monitor asks the log from `next_seq`
    /// anyway.
    #[serde(skip)]
    pending: BTreeMap<u64, WorldEvent>,
}

impl EventFeed {
    /// Takes an event in any order; returns the events that are now next in seq order
    /// (none if `e` is a duplicate or lies past a hole). Every key left in `pending` is
    /// above `next_seq`: only such events are kept, and `next_seq` moves only through
    /// the consecutive ones taken out.
    pub fn offer(&mut self, e: WorldEvent) -> Vec<&WorldEvent> {
        let from = self.events.len();
        if e.seq >= self.next_seq {
            self.pending.insert(e.seq, e);
        }
        while let Some(e) = self.pending.remove(&self.next_seq) {
            self.next_seq = e.seq + 1;
            self.events.push(e);
        }
        self.events[from..].iter().collect()
    }

    /// The seq of the next event needed.
    pub fn next_seq(&self) -> u64 {
        self.next_seq
    }

    /// Whether an event past a hole is waiting for the hole to be filled.
    pub fn has_hole(&self) -> bool {
        !self.pending.is_empty()
    }

    pub fn events(&self) -> &[WorldEvent] {
        &self.events
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nodswarm_protocol::EventKind;

    fn event(seq: u64) -> WorldEvent {
        WorldEvent {
            seq,
            tick: seq,
            t_s: 0.0,
            wall_ms: 0,
            kind: EventKind::Finished,
        }
    }

    #[test]
    fn events_come_out_in_seq_order_once_and_a_hole_holds_the_later_ones() {
        let mut feed = EventFeed::default();
        assert_eq!(feed.offer(event(0)).len(), 1);
        assert!(feed.offer(event(2)).is_empty());
        assert!(feed.has_hole());
        assert!(feed.offer(event(0)).is_empty());
        let seqs: Vec<u64> = feed.offer(event(1)).iter().map(|e| e.seq).collect();
        assert_eq!(seqs, vec![1, 2]);
        assert!(!feed.has_hole());
        assert_eq!(feed.next_seq(), 3);
    }
}
