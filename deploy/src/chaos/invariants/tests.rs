//! The invariants on records written out by hand: one that keeps them all, and each
//! broken in turn.

use nalgebra::Vector2;
use nodswarm_monitor_core::aggregate::Gap;
use nodswarm_monitor_core::gaps::GapKind;
use nodswarm_monitor_core::summary::{DeathSummary, PatchSummary, RowGrid, WallClock};
use nodswarm_monitor_core::tables::{self, EventRow};
use nodswarm_protocol::{
    Death, DropKind, EventKind, PatchId, PatchTrash, RobotSnapshot, SafetyStats, WorldCounters,
    WorldEvent,
};

use super::faults::whole_processes;
use super::*;
use crate::chaos;

const PLAN: &str = "kill agent 1 at 1 s, restart after 0.5 s";

fn event(seq: u64, tick: u64, wall_ms: u64, kind: EventKind) -> WorldEvent {
    WorldEvent {
        seq,
        tick,
        t_s: tick as f64 * 0.05,
        wall_ms,
        kind,
    }
}

fn line(
    seq: u64,
    tick: u64,
    wall_ms: u64,
    event: &'static str,
    agent: Option<u32>,
    detail: &str,
) -> EventRow {
    EventRow {
        seq,
        tick,
        t_s: tick as f64 * 0.05,
        wall_ms,
        event,
        agent,
        detail: detail.into(),
    }
}

fn robot(id: u32, pid: u32, patch: Option<PatchId>) -> RobotSnapshot {
    RobotSnapshot {
        id,
        position: Vector2::new(0.7, 0.0),
        velocity: Vector2::zeros(),
        alive: true,
        pid: Some(pid),
        patch,
        collected: u64::from(id == 0),
        distance_m: 1.0,
        held_back_m: 0.0,
        switches: 0,
        time_in_patch_s: [1.0, 0.0],
        observations_lost: 0,
        commands_lost: 0,
    }
}

/// Two agents, three pieces of trash, agent 1 killed at 1 s and restarted 0.5 s
/// later: a run that keeps every invariant, written out by hand.
fn record() -> Record {
    let world = world_state();
    let summary = summary(world.arena);
    let piece = |x, y, patch, picked| Piece {
        x,
        y,
        patch,
        placed_t_s: 0.0,
        picked,
    };
    Record {
        summary,
        events: event_rows(),
        trash: vec![
            piece(0.6, 0.1, PatchId::One, Some((0.5, 0))),
            piece(0.7, 0.2, PatchId::One, None),
            piece(-0.8, 0.0, PatchId::Two, None),
        ],
        world,
        world_log: world_log(),
        // dt = 0.05 s: a sample a second, trajectories every 10 ticks, 2 robots.
        sample_ticks: vec![0, 20, 40],
        trajectory_rows: [0, 10, 20, 30, 40].into_iter().map(|t| (t, 2)).collect(),
    }
}

/// The world's event log of `record`.
fn world_log() -> Vec<WorldEvent> {
    let v = Vector2::new;
    let joined = |agent, pid, rejoin| EventKind::Joined { agent, pid, rejoin };
    let fault = |id, what: &str, wall_ms| EventKind::Fault {
        id,
        what: what.into(),
        agents: vec![1],
        wall_ms,
    };
    vec![
        event(
            0,
            0,
            1000,
            EventKind::TrashPlaced {
                patch: PatchId::One,
                initial: true,
                pieces: vec![v(0.6, 0.1), v(0.7, 0.2)],
            },
        ),
        event(
            1,
            0,
            1000,
            EventKind::TrashPlaced {
                patch: PatchId::Two,
                initial: true,
                pieces: vec![v(-0.8, 0.0)],
            },
        ),
        event(2, 0, 1001, joined(0, 100, false)),
        event(3, 0, 1002, joined(1, 101, false)),
        event(4, 0, 1003, EventKind::Started { agents: 2 }),
        event(
            5,
            10,
            5000,
            EventKind::Pickup {
                patch: PatchId::One,
                agent: 0,
                pieces: vec![v(0.6, 0.1)],
            },
        ),
        event(
            6,
            20,
            10_030,
            fault(1, "kill agent 1 at t = 1.00 s", 10_000),
        ),
        event(7, 20, 10_004, EventKind::Died { agent: 1 }),
        event(8, 20, 10_540, fault(2, "restart agent 1", 10_520)),
        event(9, 20, 10_560, joined(1, 102, true)),
        event(10, 40, 20_000, EventKind::Finished),
    ]
}

/// `events.csv` of `record`, as the monitor writes the world's log.
fn event_rows() -> Vec<EventRow> {
    vec![
        line(0, 0, 1000, "trash-initial", None, "2 in patch 1"),
        line(1, 0, 1000, "trash-initial", None, "1 in patch 2"),
        line(2, 0, 1001, "joined", Some(0), "pid 100"),
        line(3, 0, 1002, "joined", Some(1), "pid 101"),
        line(4, 0, 1003, "started", None, "2 agents"),
        line(5, 10, 5000, "pickup", Some(0), "1 in patch 1"),
        line(
            6,
            20,
            10_000,
            "fault",
            Some(1),
            "kill agent 1 at t = 1.00 s",
        ),
        line(7, 20, 10_004, "died", Some(1), ""),
        line(8, 20, 10_520, "fault", Some(1), "restart agent 1"),
        line(9, 20, 10_560, "rejoined", Some(1), "pid 102"),
        line(10, 40, 20_000, "finished", None, ""),
    ]
}

/// The world's final checkpoint of `record`.
fn world_state() -> WorldState {
    let patches = [
        PatchTrash {
            initial: 2,
            added: 0,
            collected: 1,
            remaining: 1,
        },
        PatchTrash {
            initial: 1,
            added: 0,
            collected: 0,
            remaining: 1,
        },
    ];
    WorldState {
        run_id: 1,
        tick: 40,
        t_s: 2.0,
        ticks_total: 40,
        dt_s: 0.05,
        finished: true,
        arena: nodswarm_protocol::ArenaGeometry {
            half_width_m: 1.5,
            half_height_m: 1.0,
            patches: nodswarm_protocol::PatchGeometry {
                inner_x_m: 0.5,
                outer_x_m: 1.0,
                half_height_m: 0.75,
            },
        },
        patches,
        robots: vec![robot(0, 100, Some(PatchId::One)), robot(1, 102, None)],
        deaths: vec![Death {
            agent: 1,
            t_s: 1.0,
            tick: 20,
        }],
        counters: WorldCounters {
            rejoins: 1,
            ..Default::default()
        },
        safety: SafetyStats::default(),
    }
}

/// `summary.json` of `record`, on the world's `arena`.
fn summary(arena: nodswarm_protocol::ArenaGeometry) -> Summary {
    Summary {
        finished: true,
        interrupted_at_tick: None,
        sim_time_s: 2.0,
        ticks: 40,
        agents: 2,
        agents_alive: 2,
        agent_pids: vec![Some(100), Some(102)],
        switches_total: 0,
        trash_initial_total: 3,
        trash_added_total: 0,
        trash_collected_total: 1,
        trash_remaining_total: 2,
        patches: vec![
            PatchSummary {
                id: 1,
                agents_at_end: 1,
                initial: 2,
                added: 0,
                collected: 1,
                remaining: 1,
            },
            PatchSummary {
                id: 2,
                agents_at_end: 0,
                initial: 1,
                added: 0,
                collected: 0,
                remaining: 1,
            },
        ],
        deaths: vec![DeathSummary { agent: 1, t_s: 1.0 }],
        missed_commands: 0,
        rejoins: 1,
        observations_lost_total: 0,
        commands_lost_total: 0,
        min_pair_distance_m: None,
        safety_violations: 0,
        infeasible_solves: 0,
        // The monitor's own rejections sit beside the world's counts.
        dropped: DropKind::WORLD
            .into_iter()
            .map(|k| (k.summary_key().to_owned(), 0))
            .chain([("inconsistent_state".to_owned(), 2)])
            .collect(),
        monitor_gaps: Vec::new(),
        monitor_recovered: Vec::new(),
        row_grid: Some(RowGrid {
            sample_every_s: 1.0,
            trajectory_every_ticks: 10,
        }),
        arena,
        wall: WallClock::default(),
    }
}

#[test]
fn a_grid_tick_without_its_rows_breaks_rows_complete_unless_a_lost_gap_holds_it() {
    let mut r = record();
    r.sample_ticks = vec![0, 40];
    r.trajectory_rows.insert(30, 1);
    let rows = |r: &Record| {
        let mut v = Violations::default();
        super::rows::rows_complete(r, &mut v);
        v.0
    };
    let found = rows(&r);
    assert_eq!(found.len(), 1, "{found:?}");
    assert!(
        found[0].detail.contains("timeseries.csv tick 20")
            && found[0].detail.contains("trajectories.csv tick 30")
            && found[0].detail.starts_with("2 grid ticks"),
        "{found:?}"
    );
    // A `down` gap does not excuse missing rows (the ring should have given them back),
    // a `lost` one does.
    r.summary.monitor_gaps = vec![Gap {
        from_t_s: 0.95,
        to_t_s: 1.6,
        kind: GapKind::Down,
    }];
    assert_eq!(rows(&r).len(), 1);
    r.summary.monitor_gaps[0].kind = GapKind::Lost;
    assert!(rows(&r).is_empty(), "{:?}", rows(&r));
    // Rows twice are broken too.
    r.trajectory_rows.insert(10, 4);
    r.sample_ticks = vec![0, 20, 20, 40];
    let found = rows(&r);
    assert_eq!(found.len(), 2, "{found:?}");
}

fn violations(r: &Record, plan: &str) -> Vec<&'static str> {
    let faults = chaos::parse(plan).expect("plan");
    let found = check(
        r,
        &Expect {
            faults: &faults,
            lease_ms: 1000,
            agents_per_process: 1,
            without_faults: None,
        },
    );
    found.iter().map(|v| v.invariant).collect()
}

#[test]
fn a_run_that_keeps_every_invariant_breaks_none() {
    let r = record();
    let faults = chaos::parse(PLAN).expect("plan");
    let found = check(
        &r,
        &Expect {
            faults: &faults,
            lease_ms: 1000,
            agents_per_process: 1,
            without_faults: Some(&r.summary),
        },
    );
    assert_eq!(found, vec![]);
}

#[test]
fn a_restarted_agent_killed_again_before_it_joined_owes_no_rejoin_and_no_death() {
    // Agent 1 is killed, restarted, and killed again before its new process joined
    // (a loaded machine started it more slowly than the run reached the next fault):
    // that process had no session, so it neither rejoins nor dies.
    let mut r = record();
    let second = |wall_ms| EventKind::Fault {
        id: 3,
        what: "kill agent 1 at t = 1.50 s".into(),
        agents: vec![1],
        wall_ms,
    };
    r.world_log.truncate(9);
    r.world_log.push(event(9, 30, 10_560, second(10_550)));
    r.world_log.push(event(10, 40, 20_000, EventKind::Finished));
    r.events.truncate(9);
    r.events.push(line(
        9,
        30,
        10_550,
        "fault",
        Some(1),
        "kill agent 1 at t = 1.50 s",
    ));
    r.events.push(line(10, 40, 20_000, "finished", None, ""));
    let faults = chaos::parse("kill agent 1 at 1 s, restart after 0.5 s; kill agent 1 at 1.5 s")
        .expect("plan");
    let found = check(
        &r,
        &Expect {
            faults: &faults,
            lease_ms: 1000,
            agents_per_process: 1,
            without_faults: None,
        },
    );
    assert!(
        !found
            .iter()
            .any(|v| v.invariant == "consequences-on-record" && v.detail.contains("agent 1")),
        "{found:?}"
    );
}

#[test]
fn a_hole_or_a_repeat_in_the_event_seqs_is_flagged() {
    let mut r = record();
    r.events.remove(5);
    let found = violations(&r, PLAN);
    assert!(found.contains(&"event-seqs"), "{found:?}");
    assert!(found.contains(&"events-match-world-log"), "{found:?}");
    let mut r = record();
    let again = r.events[5].clone();
    r.events.insert(6, again);
    assert!(violations(&r, PLAN).contains(&"event-seqs"));
}

#[test]
fn trash_that_is_not_conserved_is_flagged() {
    let mut r = record();
    r.summary.patches[1].remaining = 0;
    r.summary.trash_remaining_total = 1;
    assert!(violations(&r, PLAN).contains(&"trash-conserved"));
    let mut r = record();
    r.world.patches[0].added = 5;
    let found = violations(&r, PLAN);
    assert!(found.contains(&"trash-conserved"), "{found:?}");
    assert!(found.contains(&"trash-ledger"), "{found:?}");
}

#[test]
fn totals_that_differ_from_the_world_s_checkpoint_are_flagged() {
    // Balanced, but not what the world counted.
    let mut r = record();
    r.summary.trash_collected_total = 2;
    r.summary.trash_remaining_total = 1;
    r.summary.patches[0].collected = 2;
    r.summary.patches[0].remaining = 0;
    let found = violations(&r, PLAN);
    assert!(
        !found.is_empty() && found.iter().all(|v| *v == "totals-match-world"),
        "{found:?}"
    );
    let mut r = record();
    r.summary.switches_total = 3;
    r.summary.deaths.clear();
    let found = violations(&r, PLAN);
    assert!(found.contains(&"totals-match-world"), "{found:?}");
    assert!(found.contains(&"consequences-on-record"), "{found:?}");
}

#[test]
fn a_fault_or_a_recovery_missing_from_the_record_is_flagged() {
    let r = record();
    let found = violations(
        &r,
        &format!("{PLAN}; kill monitor at 1.5 s, restart after 1 s"),
    );
    assert!(found.contains(&"faults-on-record"), "{found:?}");
    // The restart on record came 0.52 s after the kill: too early for this plan.
    let found = violations(&r, "kill agent 1 at 1 s, restart after 2 s");
    assert!(found.contains(&"recoveries-on-record"), "{found:?}");
    // A death nobody caused.
    let found = violations(&r, "kill agent 0 at 1 s, restart after 0.5 s");
    assert!(found.contains(&"faults-on-record"), "{found:?}");
    assert!(found.contains(&"consequences-on-record"), "{found:?}");
}

#[test]
fn a_world_only_plan_must_end_as_the_run_without_faults() {
    let mut r = record();
    let reference = r.summary.clone();
    r.summary.switches_total = 1;
    let faults = chaos::parse("kill world at 1 s, restart after 1 s").expect("plan");
    let found = check(
        &r,
        &Expect {
            faults: &faults,
            lease_ms: 1000,
            agents_per_process: 1,
            without_faults: Some(&reference),
        },
    );
    assert!(
        found.iter().any(|v| v.invariant == "same-as-without-faults"
            && v.detail.starts_with("switches_total: 1 against 0")),
        "{found:?}"
    );
}

/// States a resumed world publishes again are dropped by the monitor as stale: the
/// monitor's kinds of `dropped` may differ, the world's may not.
#[test]
fn a_world_only_plan_may_differ_in_the_monitors_drops_only() {
    let mut r = record();
    let reference = r.summary.clone();
    let faults = chaos::parse("kill world at 1 s, restart after 1 s").expect("plan");
    let expect = Expect {
        faults: &faults,
        lease_ms: 1000,
        agents_per_process: 1,
        without_faults: Some(&reference),
    };
    r.summary.dropped.insert("stale_state".into(), 9);
    let found = check(&r, &expect);
    assert!(
        !found
            .iter()
            .any(|v| v.invariant == "same-as-without-faults"),
        "{found:?}"
    );
    r.summary.dropped.insert("stale_tick".into(), 1);
    let found = check(&r, &expect);
    assert!(
        found
            .iter()
            .any(|v| v.invariant == "same-as-without-faults" && v.detail.contains("stale_tick")),
        "{found:?}"
    );
}

/// Four agents, two per process: agent 1 killed at 1 s (its process, agents 0 and 1,
/// dies and comes back 0.5 s later), agent 2 hung at 1.5 s for 3 s, past a 1 s lease
/// (agents 2 and 3 die after the lease and rejoin after the cont).
const SHARED_PLAN: &str =
    "kill agent 1 at 1 s, restart after 0.5 s; stop agent 2 at 1.5 s, cont after 3 s";

/// The run of `SHARED_PLAN`, its event log first changed by `edit`; everything else
/// (seqs, `events.csv`, deaths and rejoins of the checkpoint and the summary) follows
/// from the log, as in a real run.
fn shared_record(edit: impl FnOnce(&mut Vec<WorldEvent>)) -> Record {
    let mut r = record();
    let mut log = shared_log(&r.world_log);
    edit(&mut log);
    for (seq, e) in log.iter_mut().enumerate() {
        e.seq = seq as u64;
    }
    let deaths: Vec<Death> = log
        .iter()
        .filter_map(|e| match e.kind {
            EventKind::Died { agent } => Some(Death {
                agent,
                t_s: e.t_s,
                tick: e.tick,
            }),
            _ => None,
        })
        .collect();
    let rejoins = log
        .iter()
        .filter(|e| matches!(e.kind, EventKind::Joined { rejoin: true, .. }))
        .count() as u64;
    r.events = log.iter().map(EventRow::new).collect();
    r.world_log = log;
    r.world.robots = vec![
        robot(0, 102, Some(PatchId::One)),
        robot(1, 102, None),
        robot(2, 101, None),
        robot(3, 101, None),
    ];
    r.world.deaths = deaths.clone();
    r.world.counters.rejoins = rejoins;
    r.summary.agents = 4;
    r.summary.agents_alive = 4;
    for rows in r.trajectory_rows.values_mut() {
        *rows = 4;
    }
    r.summary.agent_pids = vec![Some(102), Some(102), Some(101), Some(101)];
    r.summary.deaths = deaths
        .iter()
        .map(|d| DeathSummary {
            agent: d.agent,
            t_s: d.t_s,
        })
        .collect();
    r.summary.rejoins = rejoins;
    r
}

/// The world's log of `SHARED_PLAN`, from `record`'s log `record_log` (its trash and its
/// pickup), before its seqs are set.
fn shared_log(record_log: &[WorldEvent]) -> Vec<WorldEvent> {
    let fault = |id, what: &str, agents: Vec<u32>, wall_ms| EventKind::Fault {
        id,
        what: what.into(),
        agents,
        wall_ms,
    };
    let joined = |agent, pid, rejoin| EventKind::Joined { agent, pid, rejoin };
    let mut log = record_log[..2].to_vec();
    log.extend([
        event(0, 0, 1001, joined(0, 100, false)),
        event(0, 0, 1001, joined(1, 100, false)),
        event(0, 0, 1002, joined(2, 101, false)),
        event(0, 0, 1002, joined(3, 101, false)),
        event(0, 0, 1003, EventKind::Started { agents: 4 }),
        record_log[5].clone(),
        event(
            0,
            20,
            10_030,
            fault(
                1,
                "kill agent 1 (its process, agents 0..2) at t = 1.00 s",
                vec![0, 1],
                10_000,
            ),
        ),
        event(0, 20, 10_004, EventKind::Died { agent: 0 }),
        event(0, 20, 10_005, EventKind::Died { agent: 1 }),
        event(
            0,
            20,
            10_540,
            fault(2, "restart agents 0..2", vec![0, 1], 10_520),
        ),
        event(0, 20, 10_560, joined(0, 102, true)),
        event(0, 20, 10_561, joined(1, 102, true)),
        event(
            0,
            30,
            12_010,
            fault(
                3,
                "stop agent 2 (its process, agents 2..4) at t = 1.50 s",
                vec![2, 3],
                12_000,
            ),
        ),
        event(0, 30, 12_900, EventKind::Died { agent: 2 }),
        event(0, 30, 12_901, EventKind::Died { agent: 3 }),
        event(
            0,
            30,
            15_010,
            fault(4, "cont agents 2..4", vec![2, 3], 15_000),
        ),
        event(0, 30, 15_100, joined(2, 101, true)),
        event(0, 30, 15_101, joined(3, 101, true)),
        event(0, 40, 30_000, EventKind::Finished),
    ]);
    log
}

/// Every violation of `r` under `plan` with two agents per process and a 1 s lease.
fn shared_violations(r: &Record, plan: &str) -> Vec<Violation> {
    let faults = chaos::parse(plan).expect("plan");
    check(
        r,
        &Expect {
            faults: &faults,
            lease_ms: 1000,
            agents_per_process: 2,
            without_faults: None,
        },
    )
}

/// Whether `found` holds a violation of `invariant` whose detail contains `text`.
fn names(found: &[Violation], invariant: &str, text: &str) -> bool {
    found
        .iter()
        .any(|v| v.invariant == invariant && v.detail.contains(text))
}

#[test]
fn every_agent_of_a_killed_or_hung_process_dying_and_rejoining_breaks_nothing() {
    assert_eq!(
        shared_violations(&shared_record(|_| {}), SHARED_PLAN),
        vec![]
    );
    // `kill 2 agents` that drew agents of both processes hit them both, once each.
    let r = shared_record(|log| {
        log.truncate(7);
        let both = EventKind::Fault {
            id: 1,
            what: "kill 2 agents (their processes, agents 0..2, 2..4) at t = 1.00 s".into(),
            agents: vec![0, 1, 2, 3],
            wall_ms: 10_000,
        };
        log.push(event(0, 20, 10_030, both));
        log.extend((0..4).map(|agent| event(0, 20, 10_004, EventKind::Died { agent })));
        log.push(event(0, 40, 30_000, EventKind::Finished));
    });
    assert_eq!(shared_violations(&r, "kill 2 agents at 1 s"), vec![]);
}

#[test]
fn one_agent_of_a_killed_process_that_does_not_die_is_named() {
    // Agent 0 shared agent 1's process, yet neither died nor rejoined.
    let r = shared_record(|log| {
        log.retain(|e| {
            !matches!(
                e.kind,
                EventKind::Died { agent: 0 }
                    | EventKind::Joined {
                        agent: 0,
                        rejoin: true,
                        ..
                    }
            )
        })
    });
    let found = shared_violations(&r, SHARED_PLAN);
    assert!(!found.is_empty());
    assert!(
        found
            .iter()
            .all(|v| v.invariant == "consequences-on-record"),
        "{found:?}"
    );
    assert!(
        names(
            &found,
            "consequences-on-record",
            "`kill agent 1 at 1 s, restart after 0.5 s`: agent 0 of its process (agents \
             0..2) did not die"
        ),
        "{found:?}"
    );
    assert!(
        names(
            &found,
            "consequences-on-record",
            "agent 0 of its process (agents 0..2) did not rejoin"
        ),
        "{found:?}"
    );
}

#[test]
fn one_agent_of_a_hung_process_that_outlives_the_lease_is_named() {
    let r = shared_record(|log| log.retain(|e| !matches!(e.kind, EventKind::Died { agent: 2 })));
    let found = shared_violations(&r, SHARED_PLAN);
    assert!(
        names(
            &found,
            "consequences-on-record",
            "agent 2 of its process (agents 2..4) hung past its lease (1000 ms) was not \
             declared dead"
        ),
        "{found:?}"
    );
}

#[test]
fn deaths_at_the_wrong_time_for_their_fault_or_apart_from_their_process_are_flagged() {
    // Agent 1 dies a second after the kill (a lease's death, not a kill's), 1 s after
    // agent 0; agents 2 and 3 die 0.1 s into the hang (a kill's death, not a lease's).
    let r = shared_record(|log| {
        for e in log.iter_mut() {
            match e.kind {
                EventKind::Died { agent: 1 } => e.wall_ms = 11_000,
                EventKind::Died { agent: 2 | 3 } => e.wall_ms = 12_100,
                _ => {}
            }
        }
    });
    let found = shared_violations(&r, SHARED_PLAN);
    for text in [
        "agent 1 of its process (agents 0..2) died 1000 ms after the kill, later than half \
         its lease (500 ms)",
        "the agents of its process (agents 0..2) died 996 ms apart",
        "agent 2 of its process (agents 2..4) died 100 ms after the stop, sooner than half \
         its lease (500 ms)",
        "agent 3 of its process (agents 2..4) died 100 ms after the stop",
    ] {
        assert!(
            names(&found, "consequences-on-record", text),
            "{text}: {found:?}"
        );
    }
    // A hang shorter than half the lease kills nobody.
    let r = shared_record(|log| {
        for e in log.iter_mut() {
            if let EventKind::Fault { id: 4, wall_ms, .. } = &mut e.kind {
                *wall_ms = 12_300;
            }
            if let EventKind::Died { agent: 2 | 3 } = e.kind {
                e.wall_ms = 12_200;
            }
        }
    });
    let found = shared_violations(
        &r,
        "kill agent 1 at 1 s, restart after 0.5 s; stop agent 2 at 1.5 s, cont after 0.3 s",
    );
    assert!(
        names(
            &found,
            "consequences-on-record",
            "agent 2 of its process (agents 2..4) died (seq"
        ),
        "{found:?}"
    );
}

#[test]
fn a_fault_or_recovery_that_names_part_of_a_process_is_flagged() {
    // The kill's report names agent 1 alone, the restart brings back agent 0 alone.
    let r = shared_record(|log| {
        for e in log.iter_mut() {
            if let EventKind::Fault { id, agents, .. } = &mut e.kind {
                match id {
                    1 => *agents = vec![1],
                    2 => *agents = vec![0],
                    _ => {}
                }
            }
        }
    });
    let found = shared_violations(&r, SHARED_PLAN);
    assert!(
        names(&found, "faults-on-record", "hit agents [1]"),
        "{found:?}"
    );
    assert!(
        names(&found, "recoveries-on-record", "no `restart agents 0..2`"),
        "{found:?}"
    );
    // The run of shared processes is not one of a process per agent.
    let faults = chaos::parse(SHARED_PLAN).expect("plan");
    let found = check(
        &shared_record(|_| {}),
        &Expect {
            faults: &faults,
            lease_ms: 1000,
            agents_per_process: 1,
            without_faults: None,
        },
    );
    assert!(
        names(
            &found,
            "faults-on-record",
            "reports `kill agent 1 (its process"
        ),
        "{found:?}"
    );
}

#[test]
fn agents_make_whole_processes_only_all_of_each_once_in_order() {
    let hosts = crate::config::split_ids(5, 2);
    assert_eq!(whole_processes(&hosts, &[0, 1, 4]), Some(vec![0..2, 4..5]));
    assert_eq!(whole_processes(&hosts, &[]), Some(vec![]));
    for agents in [
        &[1][..],
        &[0],
        &[0, 1, 0, 1],
        &[2, 3, 0, 1],
        &[0, 1, 3],
        &[7],
    ] {
        assert_eq!(whole_processes(&hosts, agents), None, "{agents:?}");
    }
}

#[test]
fn events_csv_reads_back_as_written() {
    let rows = record().events;
    assert_eq!(tables::parse::<EventRow>(&tables::render(&rows)), Ok(rows));
}
