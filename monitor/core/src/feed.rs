//! The event feed (`events.csv`): the world's events in seq order, each once, checked
//! against the world's committed log. Events come two ways: published on the bus (anyone
//! on an unsecured bus can publish there) and fetched from the world's log by query (the
//! authority). A published event is taken at once, in seq order, but only provisionally:
//! the feed remembers how far its events have been confirmed by the log (`verified`). A
//! published event that contradicts what the feed holds, or lies far beyond the log, is
//! forged and dropped; a log event that differs from one taken provisionally replaces it.
//! An event later than the next expected waits until the hole before it is filled;
//! fetching from the log is the shell's job, this only says what is wanted.

use std::collections::{BTreeMap, BTreeSet};

use nodswarm_protocol::WorldEvent;
use serde::{Deserialize, Serialize};

/// How far past both the next seq and the log's last known length a published event may
/// lie: a real world publishes in seq order, so one further ahead is forged (and were it
/// real, the log would bring it again). Also bounds what waits past a hole.
pub const SEQ_WINDOW: u64 = 1 << 16;

/// An event waiting past a hole, and whether it came from the log.
#[derive(Debug, Clone)]
struct Pending {
    event: WorldEvent,
    logged: bool,
}

/// What offering one event changed, for the aggregate to follow.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Change {
    /// Events from this index on were taken by this offer.
    pub taken_from: usize,
    /// Events from this seq up to `EventFeed::verified` were confirmed by this offer.
    pub verified_from: u64,
    /// A provisionally taken event was replaced by the log's: everything derived from the
    /// events must be derived again.
    pub corrected: bool,
    /// Published events found forged.
    pub forged: u64,
}

#[derive(Debug, Default, Clone, Serialize, Deserialize)]
pub struct EventFeed {
    events: Vec<WorldEvent>,
    /// The seq of the next event expected.
    next_seq: u64,
    /// `events[..verified]` are the log's own (fetched, or compared with it).
    #[serde(default)]
    verified: u64,
    /// The longest the world's log was said to be.
    #[serde(default)]
    log_len: u64,
    /// Events past a hole. Not saved: a restarted monitor asks the log from `verified`
    /// anyway.
    #[serde(skip)]
    pending: BTreeMap<u64, Pending>,
    /// Seqs of taken, unconfirmed events a published one contradicted: one of the two is
    /// forged, and was counted then; the log will say which.
    #[serde(skip)]
    disputed: BTreeSet<u64>,
}

impl EventFeed {
    /// Takes a published event in any order. A duplicate is ignored; one that contradicts
    /// a taken or waiting event, or lies beyond `SEQ_WINDOW`, is counted as forged and
    /// dropped (a contradicted waiting event is dropped too: the log will bring the real
    /// one); the rest are taken in seq order. Every key left in `pending` is above
    /// `next_seq`: only such events are kept, and `next_seq` moves only through the
    /// consecutive ones taken out.
    pub fn offer(&mut self, e: WorldEvent) -> Change {
        let mut change = self.change();
        if e.seq < self.next_seq {
            if self.taken(e.seq).is_some_and(|t| *t != e) {
                change.forged += 1;
                if e.seq >= self.verified {
                    self.disputed.insert(e.seq);
                }
            }
        } else if e.seq >= self.horizon() {
            change.forged += 1;
        } else {
            match self.pending.get(&e.seq) {
                Some(p) if p.event != e => {
                    change.forged += 1;
                    if !p.logged {
                        self.pending.remove(&e.seq);
                    }
                }
                Some(_) => {}
                None => {
                    self.pending.insert(
                        e.seq,
                        Pending {
                            event: e,
                            logged: false,
                        },
                    );
                }
            }
            self.take_consecutive();
        }
        change
    }

    /// Takes an event of the world's log, which is the authority: it confirms or replaces
    /// the taken event of its seq (a replaced one was forged, and is counted unless a
    /// contradiction counted it already), or is taken like a published one. Log events
    /// come in seq order from `verified` on (`wanted_from`).
    pub fn offer_logged(&mut self, e: WorldEvent) -> Change {
        let mut change = self.change();
        let seq = e.seq;
        if seq < self.next_seq {
            let disputed = self.disputed.remove(&seq);
            if let Some(taken) = self.taken_mut(seq) {
                if *taken != e {
                    *taken = e;
                    change.corrected = true;
                    if !disputed {
                        change.forged += 1;
                    }
                }
            }
            if seq == self.verified {
                self.verified += 1;
            }
        } else {
            if self
                .pending
                .get(&seq)
                .is_some_and(|p| !p.logged && p.event != e)
            {
                change.forged += 1;
            }
            self.pending.insert(
                seq,
                Pending {
                    event: e,
                    logged: true,
                },
            );
            self.take_consecutive();
        }
        change
    }

    /// The world said its log holds `len` events.
    pub fn note_log_len(&mut self, len: u64) {
        self.log_len = self.log_len.max(len);
    }

    /// The seq of the next event needed.
    pub fn next_seq(&self) -> u64 {
        self.next_seq
    }

    /// The seq from which the log should be fetched: the first event not yet confirmed.
    pub fn wanted_from(&self) -> u64 {
        self.verified
    }

    /// How many leading events the log has confirmed.
    pub fn verified(&self) -> u64 {
        self.verified
    }

    /// Whether an event past a hole is waiting for the hole to be filled, or a taken
    /// event was contradicted: either way the log should be asked.
    pub fn has_hole(&self) -> bool {
        !self.pending.is_empty() || !self.disputed.is_empty()
    }

    pub fn events(&self) -> &[WorldEvent] {
        &self.events
    }

    /// A change that has changed nothing yet.
    fn change(&self) -> Change {
        Change {
            taken_from: self.events.len(),
            verified_from: self.verified,
            corrected: false,
            forged: 0,
        }
    }

    /// Seqs at and beyond this are not taken from the bus.
    fn horizon(&self) -> u64 {
        self.next_seq.max(self.log_len).saturating_add(SEQ_WINDOW)
    }

    fn taken(&self, seq: u64) -> Option<&WorldEvent> {
        usize::try_from(seq).ok().and_then(|i| self.events.get(i))
    }

    fn taken_mut(&mut self, seq: u64) -> Option<&mut WorldEvent> {
        usize::try_from(seq)
            .ok()
            .and_then(|i| self.events.get_mut(i))
    }

    /// Moves the waiting events that are now next into `events`; those from the log
    /// extend the confirmed prefix.
    fn take_consecutive(&mut self) {
        while let Some(p) = self.pending.remove(&self.next_seq) {
            if p.logged && self.verified == self.next_seq {
                self.verified += 1;
            }
            self.next_seq += 1;
            self.events.push(p.event);
        }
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

    fn forged(seq: u64) -> WorldEvent {
        WorldEvent {
            kind: EventKind::Died { agent: 0 },
            ..event(seq)
        }
    }

    #[test]
    fn events_come_out_in_seq_order_once_and_a_hole_holds_the_later_ones() {
        let mut feed = EventFeed::default();
        assert_eq!(feed.offer(event(0)).taken_from, 0);
        assert_eq!(feed.events().len(), 1);
        feed.offer(event(2));
        assert_eq!(feed.events().len(), 1);
        assert!(feed.has_hole());
        assert_eq!(feed.offer(event(0)), feed.change());
        let c = feed.offer(event(1));
        let seqs: Vec<u64> = feed.events()[c.taken_from..]
            .iter()
            .map(|e| e.seq)
            .collect();
        assert_eq!(seqs, vec![1, 2]);
        assert!(!feed.has_hole());
        assert_eq!(feed.next_seq(), 3);
        // Nothing came from the log: nothing is confirmed.
        assert_eq!(feed.wanted_from(), 0);
    }

    #[test]
    fn the_log_confirms_what_was_published_and_a_genuine_sequence_has_no_forgery() {
        let mut feed = EventFeed::default();
        for seq in 0..3 {
            assert_eq!(feed.offer(event(seq)).forged, 0);
        }
        feed.note_log_len(4);
        for seq in 0..4 {
            let c = feed.offer_logged(event(seq));
            assert_eq!((c.forged, c.corrected), (0, false));
        }
        assert_eq!((feed.verified(), feed.next_seq()), (4, 4));
        // The same events published late are duplicates.
        assert_eq!(feed.offer(event(3)).forged, 0);
    }

    #[test]
    fn a_published_event_contradicting_a_confirmed_one_is_forged() {
        let mut feed = EventFeed::default();
        feed.offer_logged(event(0));
        let c = feed.offer(forged(0));
        assert_eq!(c.forged, 1);
        assert_eq!(feed.events()[0], event(0));
        assert!(!feed.has_hole());
    }

    #[test]
    fn a_forged_event_taken_first_is_replaced_by_the_log_and_counted_once() {
        let mut feed = EventFeed::default();
        feed.offer(forged(0));
        // The real one, published: a contradiction, counted once.
        assert_eq!(feed.offer(event(0)).forged, 1);
        assert!(feed.has_hole(), "a contradiction asks the log");
        let c = feed.offer_logged(event(0));
        assert!(c.corrected);
        assert_eq!(c.forged, 0, "counted when contradicted");
        assert_eq!(feed.events()[0], event(0));
        assert!(!feed.has_hole());
        // Unseen by anyone but the log: counted when the log replaces it.
        feed.offer(forged(1));
        let c = feed.offer_logged(event(1));
        assert_eq!((c.corrected, c.forged), (true, 1));
    }

    #[test]
    fn a_seq_far_beyond_the_log_is_forged_and_not_kept() {
        let mut feed = EventFeed::default();
        feed.note_log_len(10);
        assert_eq!(feed.offer(event(10 + SEQ_WINDOW)).forged, 1);
        assert!(!feed.has_hole());
        assert_eq!(feed.offer(event(5)).forged, 0);
        assert!(feed.has_hole());
    }

    #[test]
    fn two_different_events_waiting_for_one_seq_leave_it_to_the_log() {
        let mut feed = EventFeed::default();
        feed.offer(forged(1));
        assert_eq!(feed.offer(event(1)).forged, 1);
        feed.offer_logged(event(0));
        assert_eq!(feed.next_seq(), 1, "neither waiting event is taken");
        feed.offer_logged(event(1));
        assert_eq!(feed.events(), &[event(0), event(1)]);
        assert_eq!(feed.verified(), 2);
    }
}
