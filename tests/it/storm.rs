//! A launch storm: a few hundred single-agent processes started at once (no start window)
//! all join, none is declared dead and none rejoins, however long the world takes to answer
//! them all.

use std::time::Duration;

use crate::harness::*;

/// Three hundred processes starting beside other tests on two cores take minutes.
const LIMIT: Duration = Duration::from_secs(600);

const AGENTS: u64 = 300;

#[test]
fn three_hundred_agent_processes_started_at_once_all_join_and_none_dies_or_rejoins() {
    let out = tempfile::tempdir().expect("tempdir");
    let agents = AGENTS.to_string();
    let r = run_swarm(
        &[
            "--agents",
            &agents,
            "--duration",
            "1",
            // Generous: the storm is the subject, not a tick's deadline on a loaded machine.
            "--deadline-ms",
            "10000",
            "--join-timeout-s",
            "500",
            // All at once: no start window (`run` paces starts by default).
            "--launch-window",
            "0",
            // What this test is about is the start: a join lost or timed out, a session
            // refused, a world that answers before its keys are declared (each of which
            // shows as a missing agent, a death before tick 0 or a rejoin). A lease that a
            // niced agent process starved behind 300 others and a parallel build could
            // outlast is not: ten seconds, more than three times the default.
            "--lease-ms",
            "10000",
        ],
        out.path(),
        LIMIT,
    );
    assert!(r.status.success(), "run failed: {}\n{}", r.stdout, r.stderr);
    let s = summary(out.path());
    assert_eq!(s["finished"], true, "{s}");
    assert_eq!(u(&s, "agents"), AGENTS, "{s}");
    assert_eq!(
        u(&s, "agents_alive"),
        AGENTS,
        "every agent alive at the end: {s}"
    );
    assert_eq!(
        s["deaths"].as_array().map(Vec::len),
        Some(0),
        "no death: {s}"
    );
    assert_eq!(u(&s, "rejoins"), 0, "no rejoin: {s}");
    let pids = s["agent_pids"].as_array().expect("agent_pids");
    assert_eq!(pids.len() as u64, AGENTS);
    assert!(
        pids.iter().all(|p| p.as_u64().is_some()),
        "a robot had no agent: {s}"
    );
    // Exactly one join per robot, all before tick 0.
    let events = csv_rows(&out.path().join("events.csv"));
    let joins: Vec<_> = events.iter().filter(|e| e["event"] == "joined").collect();
    assert_eq!(joins.len() as u64, AGENTS, "one join per robot");
    assert!(
        joins.iter().all(|e| e["tick"] == "0"),
        "every join before tick 0"
    );
    let started = events
        .iter()
        .find(|e| e["event"] == "started")
        .expect("a started event");
    assert_eq!(started["detail"], format!("{AGENTS} agents"), "{started:?}");
}
