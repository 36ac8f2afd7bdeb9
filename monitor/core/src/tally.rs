//! What the world's confirmed event log says about its states: the trash placed and
//! picked up per patch up to each tick, the highest robot id it names, and the tick of its
//! end. It is fed only the events the log has confirmed (`EventFeed::verified`), in seq
//! order, so a forged event never moves it; what it says is therefore true of every real
//! state, if not always all that is true (the log may not have been asked lately).
//!
//! The world logs its events in tick order (a restarted world continues from its newest
//! checkpoint, never from an earlier tick). A state at tick T is the world after T
//! completed ticks: it holds every trash event logged at ticks before T, and of those
//! logged at tick T at most the placements (a world restarted between a tick's start and
//! its step publishes the state again with them), never the pickups.

use nodswarm_protocol::{EventKind, PatchId, WorldEvent};
use serde::{Deserialize, Serialize};

/// Trash per patch, as the log counts it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct LoggedTrash {
    pub initial: [u64; 2],
    pub added: [u64; 2],
    pub collected: [u64; 2],
}

impl LoggedTrash {
    fn on_event(&mut self, kind: &EventKind) {
        match kind {
            EventKind::TrashPlaced {
                patch,
                initial,
                pieces,
            } => {
                let slot = if *initial {
                    &mut self.initial
                } else {
                    &mut self.added
                };
                add(&mut slot[patch.index()], pieces.len());
            }
            EventKind::Pickup { patch, pieces, .. } => {
                add(&mut self.collected[patch.index()], pieces.len());
            }
            _ => {}
        }
    }
}

fn add(n: &mut u64, pieces: usize) {
    *n = n.saturating_add(pieces as u64);
}

/// What a state at one tick must hold according to the log (per patch, by index).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Bounds {
    /// The initial placement, once the log's start is confirmed.
    pub initial: Option<[u64; 2]>,
    pub added_min: [u64; 2],
    pub added_max: Option<[u64; 2]>,
    pub collected_min: [u64; 2],
    pub collected_max: Option<[u64; 2]>,
    /// Robot ids the log names are below the state's robot count.
    pub robots_min: u32,
}

impl Bounds {
    /// Whether `patch`'s trash fits.
    pub fn admit(&self, patch: PatchId, initial: u64, added: u64, collected: u64) -> bool {
        let i = patch.index();
        self.initial.is_none_or(|v| v[i] == initial)
            && added >= self.added_min[i]
            && self.added_max.is_none_or(|v| added <= v[i])
            && collected >= self.collected_min[i]
            && self.collected_max.is_none_or(|v| collected <= v[i])
    }
}

#[derive(Debug, Default, Clone, Serialize, Deserialize)]
pub struct LogTally {
    /// Every confirmed event.
    through_last: LoggedTrash,
    /// The confirmed events of ticks before `last_tick`.
    before_last: LoggedTrash,
    /// The tick of the newest confirmed event.
    last_tick: Option<u64>,
    /// The initial placement is logged before `Started`: seen that, the initial trash is
    /// known.
    started: bool,
    /// The tick of the confirmed `Finished` event.
    finished_tick: Option<u64>,
    /// The tick of the confirmed `Interrupted` event, unless a `Resumed` one followed it
    /// (a world resumed from the interrupted one's state folder goes on).
    #[serde(default)]
    interrupted_tick: Option<u64>,
    /// One more than the highest robot id a confirmed event names.
    robots_min: u32,
}

impl LogTally {
    /// Follows one confirmed event, in seq order.
    pub fn on_event(&mut self, e: &WorldEvent) {
        if self.last_tick.is_none_or(|t| e.tick > t) {
            self.before_last = self.through_last;
            self.last_tick = Some(e.tick);
        } else if self.last_tick.is_some_and(|t| e.tick < t) {
            // Not from a real world (its ticks never go back); kept out of the bounds'
            // exact side all the same.
            self.before_last.on_event(&e.kind);
        }
        self.through_last.on_event(&e.kind);
        match &e.kind {
            EventKind::Started { .. } => self.started = true,
            EventKind::Finished => self.finished_tick = Some(e.tick),
            EventKind::Interrupted => self.interrupted_tick = Some(e.tick),
            EventKind::Resumed { .. } => self.interrupted_tick = None,
            _ => {}
        }
        if let Some(id) = agent_of(&e.kind) {
            self.robots_min = self.robots_min.max(id.saturating_add(1));
        }
    }

    /// Whether the log's end is confirmed.
    pub fn is_finished(&self) -> bool {
        self.finished_tick.is_some()
    }

    /// The tick at which the confirmed log says the world was stopped by a signal, if it
    /// was (and was not resumed since).
    pub fn interrupted_at(&self) -> Option<u64> {
        self.interrupted_tick
    }

    /// Whether the log's end is confirmed at `tick`.
    pub fn finished_at(&self, tick: u64) -> bool {
        self.finished_tick == Some(tick)
    }

    /// What a state at `tick` must hold. Exact where the log is complete: everything
    /// before a confirmed event at `tick`, and everything at the confirmed end.
    pub fn bounds(&self, tick: u64) -> Bounds {
        let mut b = Bounds {
            initial: self.started.then_some(self.through_last.initial),
            robots_min: self.robots_min,
            ..Bounds::default()
        };
        if self.finished_at(tick) {
            // Nothing is placed or picked up at the end's tick.
            let all = self.through_last;
            b.added_min = all.added;
            b.added_max = Some(all.added);
            b.collected_min = all.collected;
            b.collected_max = Some(all.collected);
            return b;
        }
        match self.last_tick {
            Some(last) if last < tick => {
                b.added_min = self.through_last.added;
                b.collected_min = self.through_last.collected;
            }
            Some(last) if last == tick => {
                // Every event before `tick` is confirmed; of this tick's, the state holds
                // no pickup and maybe some placements.
                b.added_min = self.before_last.added;
                b.collected_min = self.before_last.collected;
                b.collected_max = Some(self.before_last.collected);
            }
            // The log is ahead of the state (or empty): nothing cheap to say.
            _ => {}
        }
        b
    }
}

/// The robot an event names, if any.
fn agent_of(kind: &EventKind) -> Option<u32> {
    match kind {
        EventKind::Joined { agent, .. }
        | EventKind::Died { agent }
        | EventKind::Pickup { agent, .. }
        | EventKind::Signal { agent, .. } => Some(*agent),
        EventKind::Started { agents } => agents.checked_sub(1),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector2;

    fn at(tick: u64, kind: EventKind) -> WorldEvent {
        WorldEvent {
            seq: 0,
            tick,
            t_s: 0.0,
            wall_ms: 0,
            kind,
        }
    }

    fn pieces(n: usize) -> Vec<Vector2<f64>> {
        vec![Vector2::new(0.5, 0.0); n]
    }

    #[test]
    fn bounds_are_exact_where_the_log_is_complete_and_lower_bounds_elsewhere() {
        let mut t = LogTally::default();
        for e in [
            at(
                0,
                EventKind::TrashPlaced {
                    patch: PatchId::One,
                    initial: true,
                    pieces: pieces(5),
                },
            ),
            at(0, EventKind::Started { agents: 3 }),
            at(
                2,
                EventKind::Pickup {
                    agent: 1,
                    patch: PatchId::One,
                    pieces: pieces(2),
                },
            ),
        ] {
            t.on_event(&e);
        }
        let b = t.bounds(3);
        assert_eq!(b.initial, Some([5, 0]));
        assert_eq!(b.robots_min, 3);
        assert_eq!((b.collected_min, b.collected_max), ([2, 0], None));
        t.on_event(&at(
            4,
            EventKind::TrashPlaced {
                patch: PatchId::One,
                initial: false,
                pieces: pieces(3),
            },
        ));
        // The log is ahead of a state of tick 3: nothing cheap to say but the start.
        assert_eq!(t.bounds(3).collected_min, [0, 0]);
        // At tick 4 the pickup of tick 2 is in, and the placement of tick 4 may be.
        let b = t.bounds(4);
        assert_eq!(b.collected_max, Some([2, 0]));
        assert!(b.admit(PatchId::One, 5, 0, 2));
        assert!(b.admit(PatchId::One, 5, 3, 2));
        assert!(!b.admit(PatchId::One, 5, 0, 3));
        assert!(!b.admit(PatchId::One, 4, 0, 2));
        let b = t.bounds(9);
        assert!(
            !b.admit(PatchId::One, 5, 0, 2),
            "the placement of tick 4 is in"
        );
        t.on_event(&at(9, EventKind::Finished));
        let b = t.bounds(9);
        assert!(b.admit(PatchId::One, 5, 3, 2));
        assert!(!b.admit(PatchId::One, 5, 3, 3));
        assert!(!b.admit(PatchId::One, 5, 4, 2));
    }
}
