//! `nodswarm run --chaos`: faults injected by the launcher itself, and what the swarm does
//! about them, read back from `summary.json`, `events.csv` and the world's own state.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::OnceLock;
use std::time::Duration;

use crate::harness::*;

const LIMIT: Duration = Duration::from_secs(300);

type Row = BTreeMap<String, String>;

fn events(out: &Path) -> Vec<Row> {
    csv_rows(&out.join("events.csv"))
}

fn wall_ms(r: &Row) -> i64 {
    r["wall_ms"].parse().expect("wall_ms is a number")
}

/// The first row with `event` (for `agent`, if given) whose detail starts with `detail`.
fn find<'a>(rows: &'a [Row], event: &str, agent: Option<u32>, detail: &str) -> Option<&'a Row> {
    rows.iter().find(|r| {
        r["event"] == event
            && agent.is_none_or(|a| r["agent"] == a.to_string())
            && r["detail"].starts_with(detail)
    })
}

/// The simulated times at which faults whose detail starts with `what` were done (the
/// launcher writes "kill world at t = 8.05 s": the state it acted on may be a tick late).
fn fault_times(rows: &[Row], what: &str) -> Vec<f64> {
    let prefix = format!("{what} at t = ");
    rows.iter()
        .filter(|r| r["event"] == "fault" && r["detail"].starts_with(&prefix))
        .map(|r| {
            r["detail"][prefix.len()..]
                .trim_end_matches(" s")
                .parse()
                .expect("a time in the fault detail")
        })
        .collect()
}

#[test]
fn a_lockstep_run_with_two_world_kills_ends_exactly_as_the_run_without_them() {
    let plain = tempfile::tempdir().expect("tempdir");
    let chaos = tempfile::tempdir().expect("tempdir");
    // No agent hangs here: a starved agent declared dead, or a tick that skips one, would
    // make the two runs differ for a reason this test is not about.
    let mut args = vec!["--agents", "8", "--duration", "40", "--seed", "5"];
    args.extend(PATIENT);
    let r = run_swarm(&args, plain.path(), LIMIT);
    assert!(r.status.success(), "plain run failed: {}", r.stderr);
    let mut with_kills = args.clone();
    with_kills.extend([
        "--chaos",
        "kill world at 8s, restart after 1s; kill world at 25s, restart after 1s",
    ]);
    let r = run_swarm(&with_kills, chaos.path(), LIMIT);
    assert!(r.status.success(), "chaos run failed: {}", r.stderr);

    let rows = events(chaos.path());
    let resumed: Vec<_> = rows.iter().filter(|r| r["event"] == "resumed").collect();
    assert_eq!(resumed.len(), 2, "two restarts: {resumed:?}");
    assert_resumes_follow_their_kills(&rows);
    let kills = fault_times(&rows, "kill world");
    assert_eq!(kills.len(), 2, "kills: {kills:?}");
    for (t, at) in kills.iter().zip([8.0, 25.0]) {
        assert!(
            *t >= at && *t < at + 1.0,
            "the kill due at {at} s came at {t} s"
        );
    }
    let s = summary(chaos.path());
    assert_eq!(s["finished"], true);
    assert_trash_conserved(&s);
    // Nobody died or rejoined: the agents held still and waited for the world.
    assert_eq!(u(&s, "rejoins"), 0);
    assert_eq!(s["deaths"].as_array().expect("deaths").len(), 0);
    assert_eq!(
        comparable(s),
        comparable(summary(plain.path())),
        "the world kills changed the outcome"
    );
}

#[test]
fn the_full_chaos_plan_runs_to_the_end_with_every_fault_and_consequence_on_record() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path();
    // Every agent's lease, long enough that on a loaded machine no agent but the hung one
    // is declared dead (the counts below are exact). The hung agent stays stopped for
    // half a lease more than the lease, so its death comes before its SIGCONT.
    let lease_ms: i64 = 10_000;
    let hung_ms = lease_ms * 3 / 2;
    let plan = format!(
        "kill world at 8s, restart after 1s; kill agent 3 at 30s, restart after 2s; \
         stop agent 5 at 50s, cont after {}s; kill monitor at 70s, restart after 1s; \
         kill 20% agents at 80s",
        hung_ms / 1000
    );
    let r = run_swarm(
        &[
            "--agents",
            "10",
            "--duration",
            "400",
            "--lease-ms",
            &lease_ms.to_string(),
            "--agent-state",
            "--chaos",
            &plan,
        ],
        out,
        LIMIT,
    );
    assert!(r.status.success(), "run failed: {}\n{}", r.stdout, r.stderr);
    let s = summary(out);
    assert_eq!(s["finished"], true);
    assert_eq!(u(&s, "ticks"), 8000);
    assert_trash_conserved(&s);
    let rows = events(out);

    // The world restart.
    let kills = fault_times(&rows, "kill world");
    assert!(
        kills.len() == 1 && kills[0] >= 8.0 && kills[0] < 9.0,
        "kills: {kills:?}"
    );
    assert!(
        find(&rows, "resumed", None, "").is_some(),
        "no resume event"
    );

    // A killed agent: noticed by its closed connection, not by its lease, restarted,
    // rejoined, resumed its opinion from its own saved state. A detection by the lease
    // comes at least 3/4 of a lease after the kill (the last keep-alive is at most a
    // quarter lease old); the bound is a third of that, slack for a loaded machine.
    let kill3 = find(&rows, "fault", Some(3), "kill agent 3").expect("kill agent 3 logged");
    let died3 = find(&rows, "died", Some(3), "").expect("agent 3's death noticed");
    let detect = wall_ms(died3) - wall_ms(kill3);
    assert!(
        (0..lease_ms / 4).contains(&detect),
        "agent 3's death noticed {detect} ms after the kill (lease {lease_ms} ms)"
    );
    let restart3 = find(&rows, "fault", Some(3), "restart agent 3").expect("restart logged");
    let rejoin3 = find(&rows, "rejoined", Some(3), "").expect("agent 3 rejoined");
    assert!(wall_ms(rejoin3) >= wall_ms(restart3));
    let log3 = std::fs::read_to_string(out.join("logs/agent-3.log")).expect("agent 3 log");
    assert!(
        log3.contains("resumed from its saved state"),
        "restarted agent 3 did not resume its state"
    );

    // A hung agent: its connection stays open, so only its lease can tell; dead after
    // about its lease (not before half of it), before its SIGCONT, back after it.
    let stop5 = find(&rows, "fault", Some(5), "stop agent 5").expect("stop logged");
    let died5 = rows
        .iter()
        .find(|r| r["event"] == "died" && r["agent"] == "5" && wall_ms(r) >= wall_ms(stop5))
        .expect("hung agent 5 declared dead");
    let detect = wall_ms(died5) - wall_ms(stop5);
    assert!(
        detect >= lease_ms / 2 && detect < hung_ms,
        "hung agent 5 declared dead {detect} ms after SIGSTOP (lease {lease_ms} ms, \
         SIGCONT after {hung_ms} ms)"
    );
    let cont5 = find(&rows, "fault", Some(5), "cont agent 5").expect("cont logged");
    assert!(
        rows.iter()
            .any(|r| r["event"] == "rejoined" && r["agent"] == "5" && wall_ms(r) >= wall_ms(cont5)),
        "agent 5 did not rejoin after SIGCONT"
    );
    assert!(
        u(&s["dropped"], "wrong_session") <= 2,
        "stale commands: {}",
        s["dropped"]
    );

    // The monitor restart: one gap, around 70 s, and totals that agree with the world's.
    let gaps = s["monitor_gaps"].as_array().expect("monitor_gaps");
    assert_eq!(gaps.len(), 1, "gaps: {gaps:?}");
    let (from, to) = (
        gaps[0]["from_t_s"].as_f64().expect("from"),
        gaps[0]["to_t_s"].as_f64().expect("to"),
    );
    let t_kill = fault_times(&rows, "kill monitor")[0];
    assert!(
        from <= t_kill + 1e-9 && to >= t_kill - 1e-9,
        "gap {from}..{to} not around the kill at {t_kill} s"
    );
    // After the kill the lockstep world waits for the monitor: the gap ends within a few
    // ticks of it (a world that went on would add the restart's wall time, about 1 s,
    // at hundreds of ticks per second). Before the kill it reaches back to the last
    // snapshot, taken every 200 ms of wall time (longer while saving is slow): on a
    // loaded machine that is seconds of simulated time, and a resume without the snapshot
    // would reach back to the start.
    assert!(
        to - t_kill < 2.0,
        "the run went on {:.2} s without the monitor",
        to - t_kill
    );
    assert!(
        t_kill - from < 30.0,
        "the resumed monitor lost {:.2} s before the kill: not from its last snapshot",
        t_kill - from
    );
    let (world, _) = nodswarm_world_files::Store::resume(&out.join("world-state"), false)
        .expect("the world's final checkpoint");
    let w = world.snapshot();
    assert!(w.finished);
    let collected: u64 = w.patches.iter().map(|p| p.collected).sum();
    assert_eq!(u(&s, "trash_collected_total"), collected);
    assert_eq!(
        u(&s, "switches_total"),
        w.robots.iter().map(|r| r.switches).sum::<u64>()
    );
    assert_eq!(
        s["deaths"].as_array().expect("deaths").len(),
        w.deaths.len()
    );
    // Every pickup reached trash.csv, including those while the monitor was down (it
    // caught up from the world's event log).
    let picked = csv_rows(&out.join("trash.csv"))
        .iter()
        .filter(|r| !r["picked_t_s"].is_empty())
        .count() as u64;
    assert_eq!(picked, collected, "trash.csv misses pickups");
    // Events are complete and in order: seq 0, 1, 2, ... without a hole or a repeat.
    for (i, r) in rows.iter().enumerate() {
        assert_eq!(r["seq"], i.to_string(), "events.csv row {i}");
    }
    // The streamed tables across the monitor's restart: the resumed monitor cut them back
    // to its snapshot, so no row is written twice and they stay in order.
    let key =
        |r: &BTreeMap<String, String>, c: &str| -> u64 { r[c].parse().expect("an integer column") };
    let traj: Vec<(u64, u64)> = csv_rows(&out.join("trajectories.csv"))
        .iter()
        .map(|r| (key(r, "tick"), key(r, "agent")))
        .collect();
    assert!(!traj.is_empty());
    assert!(
        traj.windows(2).all(|w| w[0] < w[1]),
        "trajectories.csv repeats or reorders rows"
    );
    let ticks: Vec<u64> = csv_rows(&out.join("timeseries.csv"))
        .iter()
        .map(|r| key(r, "tick"))
        .collect();
    assert!(
        ticks.windows(2).all(|w| w[0] < w[1]),
        "timeseries.csv repeats or reorders rows"
    );

    // 20 % of 10 agents: two more deaths at 80 s.
    let kill20 = find(&rows, "fault", None, "kill 20% agents").expect("mass kill logged");
    let after: Vec<_> = rows
        .iter()
        .filter(|r| r["event"] == "died" && wall_ms(r) >= wall_ms(kill20))
        .collect();
    assert_eq!(after.len(), 2, "deaths after the mass kill: {after:?}");
    assert_eq!(u(&s, "agents_alive"), 8);
}

#[test]
fn a_hung_world_and_a_hung_monitor_continue_and_the_run_ends_complete() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path();
    // No agent hangs: a patient lease and deadline, so that none is lost on a loaded
    // machine while the world catches up after its SIGCONT.
    let mut args = vec![
        "--agents",
        "6",
        "--duration",
        "30",
        "--chaos",
        "stop world at 5s, cont after 2s; stop monitor at 10s, cont after 2s",
    ];
    args.extend(PATIENT);
    let r = run_swarm(&args, out, LIMIT);
    assert!(r.status.success(), "run failed: {}\n{}", r.stdout, r.stderr);
    let s = summary(out);
    // The monitor, hung while the world finished, still took the final state.
    assert_eq!(s["finished"], true);
    assert_eq!(u(&s, "ticks"), 600);
    assert_trash_conserved(&s);
    let rows = events(out);
    for what in ["stop world", "cont world", "stop monitor", "cont monitor"] {
        assert!(
            find(&rows, "fault", None, what).is_some(),
            "no fault row for {what}"
        );
    }
    assert!(find(&rows, "finished", None, "").is_some());
    let (world, _) = nodswarm_world_files::Store::resume(&out.join("world-state"), false)
        .expect("the world's final checkpoint");
    let w = world.snapshot();
    let collected: u64 = w.patches.iter().map(|p| p.collected).sum();
    assert_eq!(u(&s, "trash_collected_total"), collected);
}

/// The columns of `file` in `dir` that come from the world's states alone (not from the
/// agents' telemetry), one line per row in file order.
fn world_columns(dir: &Path, file: &str) -> Vec<String> {
    let telemetry = ["z_positive", "z_negative", "z", "b", "u", "q", "s"];
    csv_rows(&dir.join(file))
        .into_iter()
        .map(|row| {
            row.into_iter()
                .filter(|(k, _)| !telemetry.contains(&k.as_str()))
                .map(|(k, v)| format!("{k}={v}"))
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect()
}

/// Every row of `timeseries.csv` and `trajectories.csv` of the run in `out` is the one
/// of the reference `sim` in `reference` (the columns the world's states give: lockstep
/// runs are the same bits), none missing, none repeated, and no monitor gap says rows
/// were lost.
fn assert_no_row_lost(out: &Path, reference: &Path) {
    for file in ["timeseries.csv", "trajectories.csv"] {
        let (got, want) = (world_columns(out, file), world_columns(reference, file));
        let first_difference = got.iter().zip(&want).position(|(g, w)| g != w);
        assert!(
            got.len() == want.len() && first_difference.is_none(),
            "{file}: {} rows against {} without the fault; first difference at row {:?}:\n  \
             got  {:?}\n  want {:?}",
            got.len(),
            want.len(),
            first_difference,
            first_difference.map(|i| &got[i]),
            first_difference.map(|i| &want[i]),
        );
    }
    let s = summary(out);
    let gaps = s["monitor_gaps"].as_array().expect("monitor_gaps");
    assert!(
        gaps.iter().all(|g| g["kind"] != "lost"),
        "rows recorded as lost: {gaps:?}"
    );
    // The bus's own copies of the states the ring gave back are not hostile input.
    assert_eq!(u(&s["dropped"], "stale_state"), 0, "{}", s["dropped"]);
}

/// The seq of every `resumed` event comes after that of the `kill world` fault before it
/// and of the `restart world` report of that restart: cause before consequence.
fn assert_resumes_follow_their_kills(rows: &[Row]) {
    let seq = |r: &Row| -> u64 { r["seq"].parse().expect("seq") };
    let resumed: Vec<u64> = rows
        .iter()
        .filter(|r| r["event"] == "resumed")
        .map(seq)
        .collect();
    let kills: Vec<u64> = rows
        .iter()
        .filter(|r| r["event"] == "fault" && r["detail"].starts_with("kill world"))
        .map(seq)
        .collect();
    let restarts: Vec<u64> = rows
        .iter()
        .filter(|r| r["event"] == "fault" && r["detail"].starts_with("restart world"))
        .map(seq)
        .collect();
    assert_eq!(resumed.len(), kills.len(), "a resume per kill: {rows:?}");
    for ((r, k), s) in resumed.iter().zip(&kills).zip(&restarts) {
        assert!(
            k < s && s < r,
            "kill (seq {k}), restart (seq {s}) and resumed (seq {r}) out of order"
        );
    }
}

const STALL_RUN: [&str; 6] = ["--agents", "6", "--duration", "40", "--seed", "3"];

/// The run of a monitor stalled while the world runs on, made once for the tests that
/// read it (in the build's folder for test files: a static is never dropped). The stall
/// starts at tick 580, before the agents' opinions change (at tick 590 with this seed),
/// and lasts long enough for the world to pass the next sample, at tick 600.
fn stalled_run() -> &'static Path {
    static RUN: OnceLock<tempfile::TempDir> = OnceLock::new();
    RUN.get_or_init(|| {
        let out = tempfile::tempdir_in(env!("CARGO_TARGET_TMPDIR")).expect("tempdir");
        let mut args = STALL_RUN.to_vec();
        args.extend(PATIENT);
        args.extend(["--chaos", "stop monitor at 29s, cont after 4s"]);
        let r = run_swarm(&args, out.path(), LIMIT);
        assert!(r.status.success(), "run failed: {}", r.stderr);
        out
    })
    .path()
}

#[test]
fn a_stalled_monitor_loses_no_row_of_the_ticks_the_world_ran_meanwhile() {
    let out = stalled_run();
    assert_eq!(summary(out)["finished"], true);
    let reference = sim(&STALL_RUN);
    assert_no_row_lost(out, reference.path());
}

/// Each agent's opinions (z) by tick, from `trajectories.csv` (rows without telemetry
/// left out).
fn opinions_by_tick(dir: &Path) -> BTreeMap<u64, Vec<(u32, f64)>> {
    let mut by_tick: BTreeMap<u64, Vec<(u32, f64)>> = BTreeMap::new();
    for r in csv_rows(&dir.join("trajectories.csv")) {
        if r["z"].is_empty() {
            continue;
        }
        let tick = r["tick"].parse().expect("tick");
        let agent = r["agent"].parse().expect("agent");
        by_tick
            .entry(tick)
            .or_default()
            .push((agent, r["z"].parse().expect("z")));
    }
    by_tick
}

/// The counts of `timeseries.csv`'s sample of `tick` as the monitor defines them: of each
/// agent's newest opinion before the tick (an agent reports the opinion of tick k - 1
/// before the world can publish the state of tick k), how many are positive and how
/// many negative: what `nodswarm sim` gives at every sample.
fn opinion_counts_before(opinions: &BTreeMap<u64, Vec<(u32, f64)>>, tick: u64) -> (u32, u32) {
    let mut newest = BTreeMap::new();
    for (agent, z) in opinions.range(..tick).flat_map(|(_, zs)| zs) {
        newest.insert(*agent, *z);
    }
    let positive = newest.values().filter(|z| **z > 0.0).count() as u32;
    let negative = newest.values().filter(|z| **z < 0.0).count() as u32;
    (positive, negative)
}

#[test]
fn a_stalled_monitor_counts_the_opinions_of_each_tick_it_took_from_the_ring() {
    let out = stalled_run();
    let rows = events(out);
    let tick_of = |what: &str| -> u64 {
        let row = find(&rows, "fault", None, what).unwrap_or_else(|| panic!("no {what} row"));
        row["tick"].parse().expect("tick")
    };
    let (stop, cont) = (tick_of("stop monitor"), tick_of("cont monitor"));
    // The ticks the monitor took from the ring (and the state after them, which made it
    // ask), if it asked for the latest state before it read the states queued meanwhile;
    // if it read them first, it took every state live, and so its counts are too.
    let recovered: Vec<(u64, u64)> = summary(out)["monitor_recovered"]
        .as_array()
        .expect("monitor_recovered")
        .iter()
        .map(|r| (u(r, "from_tick"), u(r, "to_tick") + 1))
        .collect();
    let stalled = |tick: u64| {
        (stop < tick && tick <= cont)
            || recovered
                .iter()
                .any(|&(from, to)| from <= tick && tick <= to)
    };
    let opinions = opinions_by_tick(out);
    let mut checked = Vec::new();
    for r in csv_rows(&out.join("timeseries.csv")) {
        let tick: u64 = r["tick"].parse().expect("tick");
        if !stalled(tick) {
            continue;
        }
        let got = (
            r["z_positive"].parse().expect("z_positive"),
            r["z_negative"].parse().expect("z_negative"),
        );
        let want = opinion_counts_before(&opinions, tick);
        assert_eq!(
            got, want,
            "tick {tick}, stalled from tick {stop} to {cont}, taken from the ring {recovered:?}: \
             (z > 0, z < 0)"
        );
        checked.push(want);
    }
    // Else this run proves nothing: the stall must span a change of the opinions.
    let at_stall = opinion_counts_before(&opinions, stop + 1);
    assert!(
        checked.iter().any(|c| *c != at_stall),
        "no sample of the stall from tick {stop} to {cont} counts other opinions than its \
         start's {at_stall:?}: {checked:?}"
    );
}

#[test]
fn a_stalled_monitor_loses_no_row_when_the_world_is_killed_during_the_stall() {
    let out = tempfile::tempdir().expect("tempdir");
    let mut args = STALL_RUN.to_vec();
    args.extend(PATIENT);
    // Four seconds: twice the monitor's 2 s of silence before it asks for the latest
    // state, so that the world runs on past what the link buffers (after a 2 s stall the
    // old monitor, which dropped the states it missed as stale, could lose nothing).
    args.extend([
        "--chaos",
        "stop monitor at 10s, cont after 4s; kill world at 11s, restart after 1s",
    ]);
    let r = run_swarm(&args, out.path(), LIMIT);
    assert!(r.status.success(), "run failed: {}", r.stderr);
    assert_eq!(summary(out.path())["finished"], true);
    assert_resumes_follow_their_kills(&events(out.path()));
    let reference = sim(&STALL_RUN);
    assert_no_row_lost(out.path(), reference.path());
}

#[test]
fn after_a_monitor_restart_the_wall_time_is_the_worlds_from_start_to_finish() {
    let out = tempfile::tempdir().expect("tempdir");
    let mut args = STALL_RUN.to_vec();
    args.extend(PATIENT);
    args.extend(["--chaos", "kill monitor at 30s, restart after 1s"]);
    let r = run_swarm(&args, out.path(), LIMIT);
    assert!(r.status.success(), "run failed: {}", r.stderr);
    let s = summary(out.path());
    let rows = events(out.path());
    let wall_of = |event: &str| {
        wall_ms(
            rows.iter()
                .find(|r| r["event"] == event)
                .unwrap_or_else(|| panic!("no {event} event")),
        )
    };
    let world_s = (wall_of("finished") - wall_of("started")) as f64 / 1000.0;
    let elapsed_s = s["wall"]["elapsed_s"].as_f64().expect("elapsed_s");
    assert!(
        (elapsed_s - world_s).abs() < 1e-9,
        "summary says {elapsed_s} s, the world's events {world_s} s"
    );
    // The restarted monitor saw a quarter of the run: its own clock would say less.
    let ticks = u(&s, "ticks") as f64;
    let tps = s["wall"]["ticks_per_s"].as_f64().expect("ticks_per_s");
    assert!(
        (tps * world_s - ticks).abs() < 1e-6 * ticks,
        "{tps} ticks/s over {world_s} s is not {ticks} ticks"
    );
    // The rows of the time the monitor was down came from the world's ring.
    let reference = sim(&STALL_RUN);
    for file in ["timeseries.csv", "trajectories.csv"] {
        assert_eq!(
            world_columns(out.path(), file),
            world_columns(reference.path(), file),
            "{file} differs from the run without the fault"
        );
    }
}
