//! `finished`, `event-seqs` and `events-match-world-log`: the run ended, and `events.csv`
//! is the world's event log, every row once and in order.

use nodswarm_monitor_core::tables::EventRow;

use super::{Record, Violations};

pub(super) fn finished(r: &Record, v: &mut Violations) {
    let logged = r.events.iter().any(|e| e.event == "finished");
    if !(r.summary.finished && r.world.finished && logged) {
        // A run stopped by a signal did not end well either, and says where it stood.
        let stopped = r
            .events
            .iter()
            .find(|e| e.event == "interrupted")
            .map_or(String::new(), |e| {
                format!(" (a signal stopped the world at tick {})", e.tick)
            });
        v.push(
            "finished",
            format!(
                "summary.json finished {}, the world's checkpoint finished {}, a finished \
                 event in events.csv {logged}{stopped}",
                r.summary.finished, r.world.finished
            ),
        );
    }
}

pub(super) fn event_seqs(r: &Record, v: &mut Violations) {
    for (i, e) in r.events.iter().enumerate() {
        if e.seq != i as u64 {
            let what = if e.seq < i as u64 {
                "a repeat"
            } else {
                "a hole"
            };
            v.push(
                "event-seqs",
                format!("row {i} of events.csv has seq {}: {what}", e.seq),
            );
            return;
        }
    }
}

pub(super) fn events_match_world_log(r: &Record, v: &mut Violations) {
    if r.events.len() != r.world_log.len() {
        v.push(
            "events-match-world-log",
            format!(
                "events.csv has {} rows, the world's log {} events",
                r.events.len(),
                r.world_log.len()
            ),
        );
    }
    for (i, (row, e)) in r.events.iter().zip(&r.world_log).enumerate() {
        let logged = EventRow::new(e);
        if *row != logged {
            v.push(
                "events-match-world-log",
                format!("row {i} of events.csv is {row:?}, the world logged {logged:?}"),
            );
            return;
        }
    }
}
