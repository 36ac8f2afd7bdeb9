//! Many agents in one process (`run --agents-per-process K`, `agent --ids A..B`): the
//! lockstep run equals `sim` whatever the split, and a killed process is a fault of every
//! agent it hosts while the other processes' agents go on.

use std::collections::BTreeSet;
use std::path::Path;
use std::time::Duration;

use crate::harness::*;

const LIMIT: Duration = Duration::from_secs(240);

/// The pid of each robot's process, from `summary.json`.
fn pids(s: &serde_json::Value) -> Vec<u64> {
    s["agent_pids"]
        .as_array()
        .expect("agent_pids")
        .iter()
        .map(|p| p.as_u64().expect("every robot had an agent"))
        .collect()
}

#[test]
fn six_agents_in_processes_of_four_and_two_equal_the_one_process_reference() {
    let scenario = scenario("empty-start.toml");
    let scenario = scenario.to_str().expect("utf-8");
    let args = [
        "--scenario",
        scenario,
        "--agents",
        "6",
        "--duration",
        "30",
        "--seed",
        "5",
    ];
    let run_dir = tempfile::tempdir().expect("tempdir");
    // `sim` has no bus to lose an agent on or miss a tick: neither may `run`.
    let mut run_args = args.to_vec();
    run_args.extend(["--agents-per-process", "4"]);
    run_args.extend(PATIENT);
    let r = run_swarm(&run_args, run_dir.path(), LIMIT);
    assert!(r.status.success(), "run failed: {}\n{}", r.stdout, r.stderr);
    let sim_dir = tempfile::tempdir().expect("tempdir");
    let mut cmd = nodswarm();
    cmd.arg("sim").args(args).arg("--out").arg(sim_dir.path());
    let child = spawn_logged(cmd, sim_dir.path(), "sim");
    let s = finish(child, sim_dir.path(), "sim", LIMIT);
    assert!(s.status.success(), "sim failed: {}", s.stderr);

    let run_summary = summary(run_dir.path());
    // Two processes drove the six robots: 0 to 3 in one, 4 and 5 in the other.
    let p = pids(&run_summary);
    assert_eq!(p.len(), 6);
    assert!(p[..4].iter().all(|&x| x == p[0]), "{p:?}");
    assert!(p[4..].iter().all(|&x| x == p[4]), "{p:?}");
    assert_ne!(p[0], p[4], "{p:?}");
    for log in ["agents-0..4.log", "agents-4..6.log"] {
        assert!(run_dir.path().join("logs").join(log).exists(), "no {log}");
    }
    assert_eq!(
        comparable(run_summary),
        comparable(summary(sim_dir.path())),
        "summaries differ"
    );
    let read = |d: &Path, f: &str| std::fs::read_to_string(d.join(f)).expect(f);
    let (rt, st) = (
        read(run_dir.path(), "trajectories.csv"),
        read(sim_dir.path(), "trajectories.csv"),
    );
    assert_eq!(rt.lines().count(), 1 + 6 * (600 / 5 + 1));
    assert!(rt == st, "trajectories differ");
    // The world's columns of the time series too (the z-sign counts follow telemetry,
    // which the bus does not order against the world's next state).
    let world_columns = |d: &Path| {
        csv_rows(&d.join("timeseries.csv"))
            .into_iter()
            .map(|mut r| {
                r.remove("z_positive");
                r.remove("z_negative");
                r
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(world_columns(run_dir.path()), world_columns(sim_dir.path()));
}

#[test]
fn killing_a_process_of_three_agents_kills_all_three_and_its_restart_brings_them_back() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path();
    let mut args = vec![
        "--agents",
        "6",
        "--agents-per-process",
        "3",
        // Long enough (in wall time too) that the restart is due well before the end.
        "--duration",
        "120",
        "--seed",
        "3",
        "--chaos",
        "kill agent 1 at 5s, restart after 0.3s",
    ];
    // No agent but the victims may die: a death by starvation would change the counts.
    args.extend(PATIENT);
    let r = run_swarm(&args, out, LIMIT);
    assert!(r.status.success(), "run failed: {}\n{}", r.stdout, r.stderr);
    let s = summary(out);
    assert_eq!(s["finished"], true);
    assert_trash_conserved(&s);
    // Agents 0, 1 and 2 shared the killed process: each died once and rejoined once; the
    // other process's agents lived on.
    let dead: BTreeSet<u64> = s["deaths"]
        .as_array()
        .expect("deaths")
        .iter()
        .map(|d| d["agent"].as_u64().expect("agent"))
        .collect();
    assert_eq!(dead, BTreeSet::from([0, 1, 2]), "deaths: {}", s["deaths"]);
    assert_eq!(s["deaths"].as_array().expect("deaths").len(), 3);
    assert!(
        s["deaths"]
            .as_array()
            .expect("deaths")
            .iter()
            .all(|d| d["t_s"].as_f64().expect("t_s") >= 5.0),
        "a death before the kill: {}",
        s["deaths"]
    );
    assert_eq!(u(&s, "rejoins"), 3);
    assert_eq!(u(&s, "agents_alive"), 6);
    let rows = csv_rows(&out.join("events.csv"));
    let fault = rows
        .iter()
        .find(|r| r["event"] == "fault" && r["detail"].starts_with("kill agent 1"))
        .expect("the kill on record");
    assert!(
        fault["detail"].contains("its process; agents 0..3") && fault["detail"].contains("[0 1 2]"),
        "{fault:?}"
    );
    assert!(
        rows.iter()
            .any(|r| r["event"] == "fault" && r["detail"].starts_with("restart agents 0..3")),
        "the restart not on record"
    );
    let rejoined: BTreeSet<&str> = rows
        .iter()
        .filter(|r| r["event"] == "rejoined")
        .map(|r| r["agent"].as_str())
        .collect();
    assert_eq!(rejoined, BTreeSet::from(["0", "1", "2"]));
    // The restarted process is a new one, hosting the same three robots.
    let p = pids(&s);
    assert!(p[..3].iter().all(|&x| x == p[0]), "{p:?}");
    assert!(p[3..].iter().all(|&x| x == p[3]), "{p:?}");
    assert_ne!(p[0], p[3], "{p:?}");
}

#[test]
fn one_process_of_three_agents_drives_a_world_of_two_and_fails_for_the_third_alone() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path();
    let run = format!("multi-hand-{}", std::process::id());
    let (lease, deadline) = (&PATIENT[..2], &PATIENT[2..]);
    let mut world_args = vec!["--agents", "2", "--duration", "5", "--wait-monitor"];
    world_args.extend(deadline);
    let ByHand {
        mut world,
        endpoint,
        monitor,
        agents: _,
    } = start_by_hand(out, &run, &world_args, true, 0, lease);
    // Robots 0 and 1 exist, robot 2 does not: its join is refused for good, and that
    // ends neither of the other two.
    let mut host = role(&["agent", "--ids", "0..3"], "--connect", &endpoint, &run);
    host.args(lease);
    let host = spawn_logged(host, out, "agents");
    let status = wait_bounded(&mut world, Duration::from_secs(180), "world");
    assert!(status.success(), "world failed");
    let m = finish(monitor.expect("a monitor"), out, "monitor", LIMIT);
    assert!(m.status.success(), "monitor failed: {}", m.stderr);
    let h = finish(host, out, "agents", Duration::from_secs(60));
    // Refused by the world, and nothing else failed: bad input, exit code 2.
    assert_eq!(h.status.code(), Some(2), "{}", h.stderr);
    assert!(
        h.stderr.contains("agent 2: the world refused the join"),
        "{}",
        h.stderr
    );
    for id in [0, 1] {
        let done = format!("agent={id} exit=Finished");
        assert!(h.stderr.contains(&done), "no `{done}`: {}", h.stderr);
    }
    let s = summary(out);
    assert_eq!(s["finished"], true);
    assert_eq!(u(&s, "agents_alive"), 2);
    assert_eq!(s["deaths"].as_array().expect("deaths").len(), 0);
    assert_eq!(u(&s, "missed_commands"), 0);
    let p = pids(&s);
    assert_eq!(p.len(), 2);
    assert_eq!(p[0], p[1], "both robots in the one process: {p:?}");
}

#[test]
fn a_hung_process_of_two_agents_loses_both_after_the_lease_and_both_come_back() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path();
    // The hang is told by the lease alone: 6 s, twice the default, so that on a loaded
    // 2-core machine no process but the stopped one (whose agents run niced) goes
    // unheard that long. The process stays stopped for 15 s, two and a half leases, so
    // both its agents are declared dead well before it goes on. In real time, so that
    // the run is still going when it does (a lockstep run of two agents would race
    // through any fixed number of ticks meanwhile): the cont comes about 20 s into a
    // 40 s run, which leaves its agents 20 s to rejoin.
    let r = run_swarm(
        &[
            "--agents",
            "4",
            "--agents-per-process",
            "2",
            "--realtime",
            "--duration",
            "40",
            "--lease-ms",
            "6000",
            "--chaos",
            "stop agent 3 at 5s, cont after 15s",
        ],
        out,
        LIMIT,
    );
    assert!(r.status.success(), "run failed: {}\n{}", r.stdout, r.stderr);
    let s = summary(out);
    assert_eq!(s["finished"], true);
    assert_trash_conserved(&s);
    let rows = csv_rows(&out.join("events.csv"));
    let of = |event: &str| -> BTreeSet<String> {
        rows.iter()
            .filter(|r| r["event"] == event)
            .map(|r| r["agent"].clone())
            .collect()
    };
    let log = || {
        rows.iter()
            .filter(|r| r["event"] != "pickup")
            .map(|r| format!("{r:?}\n"))
            .collect::<String>()
    };
    assert_eq!(
        of("died"),
        BTreeSet::from(["2".into(), "3".into()]),
        "{}",
        log()
    );
    assert_eq!(
        of("rejoined"),
        BTreeSet::from(["2".into(), "3".into()]),
        "{}",
        log()
    );
    assert!(
        rows.iter().any(|r| r["event"] == "fault"
            && r["detail"].starts_with("stop agent 3 (its process; agents 2..4)")),
        "the stop not on record"
    );
    assert!(
        rows.iter()
            .any(|r| r["event"] == "fault" && r["detail"].starts_with("cont agents 2..4")),
        "the cont not on record"
    );
    // Both die of the lease: not sooner than half of it after the stop (a death at once
    // would be a lost connection, not a hang told by its lease) and before the cont.
    let wall = |event: &str, prefix: &str| -> u64 {
        rows.iter()
            .find(|r| r["event"] == event && r["detail"].starts_with(prefix))
            .and_then(|r| r["wall_ms"].parse().ok())
            .unwrap_or_else(|| panic!("no {event} `{prefix}` with a wall time"))
    };
    let (stop_ms, cont_ms) = (
        wall("fault", "stop agent 3"),
        wall("fault", "cont agents 2..4"),
    );
    for id in ["2", "3"] {
        let died_ms: u64 = rows
            .iter()
            .find(|r| r["event"] == "died" && r["agent"] == id)
            .and_then(|r| r["wall_ms"].parse().ok())
            .expect("a death with a wall time");
        assert!(
            died_ms >= stop_ms + 3000 && died_ms < cont_ms,
            "agent {id} died at {died_ms} ms, the stop at {stop_ms} ms and the cont at \
             {cont_ms} ms: not told by a 6 s lease\n{}",
            log()
        );
    }
}
