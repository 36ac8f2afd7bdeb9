//! `totals-match-world`: each total of `summary.json` equals the world's final checkpoint.

use std::collections::BTreeMap;

use nodswarm_monitor_core::Summary;
use nodswarm_protocol::{DropKind, PatchId, WorldState};

use super::{Record, Violations};

/// A total as the summary and the world's checkpoint give it.
type Pair = (&'static str, String, String);

pub(super) fn totals_match_world(r: &Record, v: &mut Violations) {
    let (s, w) = (&r.summary, &r.world);
    let mut pairs = counts(s, w);
    pairs.extend(patches(s, w, v));
    pairs.push(dropped(s, w));
    times_match(s, w, v);
    for (name, monitor, world) in pairs {
        if monitor != world {
            v.push(
                "totals-match-world",
                format!("{name}: summary.json {monitor}, the world's checkpoint {world}"),
            );
        }
    }
}

/// The run's counts: its end, its robots, its trash, its deaths and rejoins.
fn counts(s: &Summary, w: &WorldState) -> Vec<Pair> {
    let c = w.counters;
    let sum = |f: fn(&nodswarm_protocol::PatchTrash) -> u64| w.patches.iter().map(f).sum::<u64>();
    vec![
        ("finished", s.finished.to_string(), w.finished.to_string()),
        ("ticks", s.ticks.to_string(), w.tick.to_string()),
        ("agents", s.agents.to_string(), w.robots.len().to_string()),
        (
            "agents_alive",
            s.agents_alive.to_string(),
            w.robots.iter().filter(|r| r.alive).count().to_string(),
        ),
        (
            "switches_total",
            s.switches_total.to_string(),
            w.robots.iter().map(|r| r.switches).sum::<u64>().to_string(),
        ),
        (
            "trash_initial_total",
            s.trash_initial_total.to_string(),
            sum(|p| p.initial).to_string(),
        ),
        (
            "trash_added_total",
            s.trash_added_total.to_string(),
            sum(|p| p.added).to_string(),
        ),
        (
            "trash_collected_total",
            s.trash_collected_total.to_string(),
            sum(|p| p.collected).to_string(),
        ),
        (
            "trash_remaining_total",
            s.trash_remaining_total.to_string(),
            sum(|p| p.remaining).to_string(),
        ),
        (
            "deaths",
            format!("{:?}", s.deaths.iter().map(|d| d.agent).collect::<Vec<_>>()),
            format!("{:?}", w.deaths.iter().map(|d| d.agent).collect::<Vec<_>>()),
        ),
        ("rejoins", s.rejoins.to_string(), c.rejoins.to_string()),
        (
            "missed_commands",
            s.missed_commands.to_string(),
            c.missed_commands.to_string(),
        ),
    ]
}

/// Each patch's trash; a patch the world does not have is a violation.
fn patches(s: &Summary, w: &WorldState, v: &mut Violations) -> Vec<Pair> {
    let mut pairs = Vec::new();
    for p in &s.patches {
        let Some(id) = PatchId::from_number(p.id) else {
            v.push(
                "totals-match-world",
                format!("summary.json has a patch {}", p.id),
            );
            continue;
        };
        let t = w.patches[id.index()];
        pairs.push((
            "patches",
            format!("{:?}", [p.initial, p.added, p.collected, p.remaining]),
            format!("{:?}", [t.initial, t.added, t.collected, t.remaining]),
        ));
    }
    pairs
}

fn dropped(s: &Summary, w: &WorldState) -> Pair {
    let c = w.counters;
    // The world's kinds of `dropped` are the world's counters; the monitor's own kinds
    // (its rejections) are not in the world's checkpoint.
    let dropped: BTreeMap<String, Option<u64>> = DropKind::WORLD
        .into_iter()
        .map(|k| (k.summary_key().to_owned(), Some(c.drops(k))))
        .collect();
    let summary_world: BTreeMap<String, Option<u64>> = DropKind::WORLD
        .into_iter()
        .map(|k| {
            let key = k.summary_key().to_owned();
            let n = s.dropped.get(&key).copied();
            (key, n)
        })
        .collect();
    (
        "dropped",
        format!("{summary_world:?}"),
        format!("{dropped:?}"),
    )
}

/// The end's time and each death's.
fn times_match(s: &Summary, w: &WorldState, v: &mut Violations) {
    // Times are compared to a nanosecond: summary.json is read back with serde_json's
    // default float parsing, which can miss the written value by one unit in the last
    // place.
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * a.abs().max(1.0);
    let times = std::iter::once((s.sim_time_s, w.t_s))
        .chain(s.deaths.iter().zip(&w.deaths).map(|(a, b)| (a.t_s, b.t_s)));
    for (monitor, world) in times {
        if !close(monitor, world) {
            v.push(
                "totals-match-world",
                format!("a time: summary.json {monitor} s, the world's checkpoint {world} s"),
            );
        }
    }
}
